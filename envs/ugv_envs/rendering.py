"""``rgb_array`` frames of the path-tracking env: the path, the robot, its control point and the preview.

matplotlib is imported lazily (on the first frame) and draws on an off-screen Agg canvas; no window is opened. It is
an optional dependency (``pip install "sb3-dvmpc[plots]"``), needed only for frames.
"""

from __future__ import annotations

import numpy as np

from robot_common.rendering import OffscreenRenderer

# Robot as a 0.3 m x 0.2 m pointed body around the axle centre.
_BODY = np.array([[-0.15, -0.1], [0.1, -0.1], [0.2, 0.0], [0.1, 0.1], [-0.15, 0.1]])

FRAME_SIZE_PX: int = 480
"""Width and height of a frame in pixels."""


class Renderer(OffscreenRenderer):
    """Draws frames on one cached off-screen figure (not picklable: the env drops it when pickled)."""

    def __init__(self, size_px: int = FRAME_SIZE_PX) -> None:
        super().__init__((size_px, size_px), (0.1, 0.1, 0.87, 0.84))

    def draw(
        self,
        path_xy: np.ndarray,
        nominal_points: int,
        pose: np.ndarray,
        control_point: tuple[float, float],
        ref_pose: np.ndarray,
        preview_xy: np.ndarray,
        trail_xy: np.ndarray,
        title: str = "",
    ) -> np.ndarray:
        """Draw one frame and return it as ``(H, W, 3)`` uint8.

        :param path_xy: path points ``(n, 2)``; the first ``nominal_points`` are the nominal part, the rest the tail
        :param pose: robot axle pose ``(3,)``
        :param control_point: the control point P
        :param ref_pose: current reference pose ``(3,)``
        :param preview_xy: preview positions in the map frame ``(P, 2)``
        :param trail_xy: past axle positions ``(k, 2)``
        """
        c, s = np.cos(pose[2]), np.sin(pose[2])
        world = pose[:2] + _BODY @ np.array([[c, s], [-s, c]])
        if self._artists is None:
            self._create_artists()
        art = self._artists
        assert art is not None
        art["path"].set_data(path_xy[:nominal_points, 0], path_xy[:nominal_points, 1])
        art["tail"].set_data(path_xy[nominal_points - 1 :, 0], path_xy[nominal_points - 1 :, 1])
        art["start"].set_data([path_xy[0, 0]], [path_xy[0, 1]])
        art["end"].set_data([path_xy[nominal_points - 1, 0]], [path_xy[nominal_points - 1, 1]])
        trail = trail_xy if len(trail_xy) > 1 else np.empty((0, 2))
        art["trail"].set_data(trail[:, 0], trail[:, 1])
        art["preview"].set_data(preview_xy[:, 0], preview_xy[:, 1])
        art["reference"].set_data([ref_pose[0]], [ref_pose[1]])
        art["body"].set_xy(world)
        art["point"].set_data([control_point[0]], [control_point[1]])
        lo = np.minimum(path_xy.min(axis=0), pose[:2]) - 0.5
        hi = np.maximum(path_xy.max(axis=0), pose[:2]) + 0.5
        centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
        self.ax.set_xlim(centre[0] - half, centre[0] + half)
        self.ax.set_ylim(centre[1] - half, centre[1] + half)
        self.ax.set_title(title, fontsize=9)
        return self.frame()

    def _create_artists(self) -> None:
        # Artists are made once and only their data change per frame, which is much cheaper than clearing and
        # re-plotting the axes for every frame.
        from matplotlib.patches import Polygon

        ax = self.ax
        (path,) = ax.plot([], [], "-", color="0.6", lw=2, label="reference path")
        (tail,) = ax.plot([], [], ":", color="0.6", lw=1.5)
        (start,) = ax.plot([], [], "o", color="tab:green", ms=6)
        (end,) = ax.plot([], [], "o", color="tab:red", ms=6)
        (trail,) = ax.plot([], [], "-", color="tab:blue", lw=1, alpha=0.7)
        (preview,) = ax.plot([], [], ".", color="tab:orange", ms=4, label="preview")
        (reference,) = ax.plot([], [], "x", color="tab:orange", ms=8, mew=2, label="reference")
        body = Polygon(_BODY, closed=True, color="tab:blue", alpha=0.8)
        ax.add_patch(body)
        (point,) = ax.plot([], [], "o", color="k", ms=3, label="control point")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.legend(loc="upper right", fontsize=7)
        self._artists = {
            "path": path, "tail": tail, "start": start, "end": end, "trail": trail, "preview": preview,
            "reference": reference, "body": body, "point": point,
        }  # fmt: skip


"""``rgb_array`` frames of the path-tracking env: the path, the robot, its control point and the preview.

matplotlib is imported lazily (on the first frame) and draws on an off-screen Agg canvas; no window is opened.
"""

from __future__ import annotations

import numpy as np

FRAME_SIZE_PX: int = 480
"""Width and height of a frame in pixels."""


class Renderer:
    """Draws frames on one cached off-screen figure (not picklable: the env drops it when pickled)."""

    def __init__(self, size_px: int = FRAME_SIZE_PX) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        dpi = 100
        self.figure = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_axes((0.1, 0.08, 0.87, 0.86))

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
        from matplotlib.patches import Polygon

        ax = self.ax
        ax.clear()
        ax.plot(path_xy[:nominal_points, 0], path_xy[:nominal_points, 1], "-", color="0.6", lw=2, label="reference path")
        ax.plot(path_xy[nominal_points - 1 :, 0], path_xy[nominal_points - 1 :, 1], ":", color="0.6", lw=1.5)
        ax.plot(path_xy[0, 0], path_xy[0, 1], "o", color="tab:green", ms=6)
        ax.plot(path_xy[nominal_points - 1, 0], path_xy[nominal_points - 1, 1], "o", color="tab:red", ms=6)
        if len(trail_xy) > 1:
            ax.plot(trail_xy[:, 0], trail_xy[:, 1], "-", color="tab:blue", lw=1, alpha=0.7)
        ax.plot(preview_xy[:, 0], preview_xy[:, 1], ".", color="tab:orange", ms=4, label="preview")
        ax.plot(ref_pose[0], ref_pose[1], "x", color="tab:orange", ms=8, mew=2, label="reference")
        # Robot as a 0.3 m x 0.2 m pointed body around the axle centre.
        c, s = np.cos(pose[2]), np.sin(pose[2])
        body = np.array([[-0.15, -0.1], [0.1, -0.1], [0.2, 0.0], [0.1, 0.1], [-0.15, 0.1]])
        world = pose[:2] + body @ np.array([[c, s], [-s, c]])
        ax.add_patch(Polygon(world, closed=True, color="tab:blue", alpha=0.8))
        ax.plot(control_point[0], control_point[1], "o", color="k", ms=3, label="control point")
        lo = np.minimum(path_xy.min(axis=0), pose[:2]) - 0.5
        hi = np.maximum(path_xy.max(axis=0), pose[:2]) + 0.5
        centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_title(title, fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
        self.canvas.draw()
        rgba = np.asarray(self.canvas.buffer_rgba())
        return np.array(rgba[..., :3], dtype=np.uint8)

    def close(self) -> None:
        """Release the figure."""
        self.figure.clear()

"""``rgb_array`` frames of the swing-up env: the rail, the cart, the pole and the force command.

matplotlib is imported lazily (on the first frame) and draws on an off-screen Agg canvas; no window is opened. It is
an optional dependency (``pip install "sb3-dvmpc[plots]"``), needed only for frames.
"""

from __future__ import annotations

import math

import numpy as np

from robot_common.rendering import OffscreenRenderer

FRAME_SIZE_PX: tuple[int, int] = (600, 400)
"""Width and height of a frame in pixels."""
CART_SIZE: tuple[float, float] = (0.4, 0.2)
"""Drawn width and height of the cart in m."""


class Renderer(OffscreenRenderer):
    """Draws frames on one cached off-screen figure (not picklable: the env drops it when pickled)."""

    def __init__(self, size_px: tuple[int, int] = FRAME_SIZE_PX) -> None:
        super().__init__(size_px, (0.08, 0.12, 0.88, 0.8))

    def draw(self, state: np.ndarray, x_max: float, pole_length: float, action: float, title: str = "") -> np.ndarray:
        """Draw one frame and return it as ``(H, W, 3)`` uint8.

        :param state: the plant state ``[x, x_dot, theta, theta_dot]`` (``theta = 0`` upright)
        :param x_max: the rail's half-length in m
        :param pole_length: the pole's full length in m
        :param action: the normalised force command in ``[-1, 1]`` (drawn as an arrow on the cart)
        """
        if self._artists is None:
            self._create_artists(x_max, pole_length)
        art = self._artists
        assert art is not None
        x, theta = float(state[0]), float(state[2])
        w, h = CART_SIZE
        art["cart"].set_xy((x - w / 2, -h / 2))
        tip = (x + pole_length * math.sin(theta), pole_length * math.cos(theta))
        art["pole"].set_data([x, tip[0]], [0.0, tip[1]])
        art["hinge"].set_data([x], [0.0])
        art["force"].set_data([x, x + 0.5 * action], [-h, -h])
        self.ax.set_title(title, fontsize=9)
        return self.frame()

    def _create_artists(self, x_max: float, pole_length: float) -> None:
        # Artists are made once and only their data change per frame, which is much cheaper than clearing and
        # re-plotting the axes for every frame.
        from matplotlib.patches import Rectangle

        ax = self.ax
        reach = x_max + pole_length + 0.2
        ax.plot([-x_max, x_max], [0.0, 0.0], "-", color="0.5", lw=1.5)
        ax.plot([-x_max, -x_max, x_max, x_max], [-0.15, 0.15, -0.15, 0.15], "|", color="tab:red", ms=12)
        cart = Rectangle((0.0, 0.0), *CART_SIZE, color="tab:blue", alpha=0.8)
        ax.add_patch(cart)
        (pole,) = ax.plot([], [], "-", color="tab:orange", lw=4, solid_capstyle="round")
        (hinge,) = ax.plot([], [], "o", color="k", ms=4)
        (force,) = ax.plot([], [], "-", color="tab:green", lw=2)
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-pole_length - 0.3, pole_length + 0.3)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        self._artists = {"cart": cart, "pole": pole, "hinge": hinge, "force": force}


"""The off-screen figure the robots' ``rgb_array`` frames are drawn on.

matplotlib is imported lazily (on the first frame) and draws on an Agg canvas; no window is opened. It is an optional
dependency (``pip install "sb3-dvmpc[plots]"``), needed only for frames.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class OffscreenRenderer:
    """One cached off-screen figure with one axes, for a robot's renderer to draw its artists on (not picklable: an env
    drops it when pickled).

    :param size_px: width and height of a frame in pixels
    :param axes_rect: the axes' ``(left, bottom, width, height)`` in figure fractions
    """

    def __init__(self, size_px: tuple[int, int], axes_rect: tuple[float, float, float, float]) -> None:
        try:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure
        except ImportError as e:
            from gymnasium.error import DependencyNotInstalled

            raise DependencyNotInstalled(
                'render_mode="rgb_array" draws with matplotlib, which is not installed: pip install "sb3-dvmpc[plots]"'
            ) from e

        dpi = 100
        self.figure = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_axes(axes_rect)
        self._artists: dict[str, Any] | None = None

    def frame(self) -> np.ndarray:
        """The figure as drawn now, an ``(height, width, 3)`` uint8 RGB array."""
        self.canvas.draw()
        rgba = np.asarray(self.canvas.buffer_rgba())
        return np.array(rgba[..., :3], dtype=np.uint8)

    def close(self) -> None:
        """Release the figure."""
        self.figure.clear()

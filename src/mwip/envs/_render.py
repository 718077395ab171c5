"""A minimal side-view frame of the robot for the environments' ``render()``.

The interface is :func:`frame` (state, params, slope -> RGB array); the drawing is the
animation module's side view (:class:`mwip.viz.animation.SideView`), built once per robot
and size, so a frame redraws only the moving parts. Drawn with matplotlib's Agg canvas
(no pyplot, so the user's backend and figures are left alone); :func:`show` opens a
pyplot window for ``render_mode="human"``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mwip.plant.params import RobotParams

__all__ = ["frame", "show"]


def frame(
    state, params: RobotParams, slope: float, *, width: int = 480, height: int = 320,
    torque=(math.nan, math.nan), torque_limit: float = 1.5,
) -> np.ndarray:  # fmt: skip
    """Draw the robot seen from its right side in its pitch plane.

    The picture is the animation's side view (:class:`mwip.viz.animation.SideView`).

    Parameters
    ----------
    state : array_like, shape (8,)
        ``[psi, theta, alpha, psi_dot, theta_dot, alpha_dot, x, y]`` (rad, rad/s, m).
    params : RobotParams
        The plant (wheel radius ``r`` and CoM height ``l`` set the drawing, m).
    slope : float
        Ground inclination (rad), > 0 rising ahead.
    width, height : int
        Size of the image in pixels.
    torque : (2,) array_like
        Wheel torques applied over the last step (N m), drawn as the torque arrow.
    torque_limit : float
        The torque of a full arrow (N m).

    Returns
    -------
    ndarray of uint8, shape (height, width, 3)
    """
    s = np.asarray(state, dtype=np.float64)
    view = _view(params, float(slope), int(width), int(height), float(torque_limit))
    theta = float(s[1])
    view.side.update(theta, float(s[0]), float(s[2]), np.asarray(torque, dtype=float),
                     f"tilt {math.degrees(theta):+.1f} deg")  # fmt: skip
    view.canvas.restore_region(view.background)
    for artist in view.animated:
        artist.axes.draw_artist(artist)
    rgba = np.asarray(view.canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[:height, :width, :3])


class _View:
    """A figure with a side view, drawn once; frames redraw only its moving artists."""

    def __init__(self, params, slope, width, height, torque_limit):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from mwip.viz.animation import SideView

        dpi = 100
        fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        self.side = SideView(ax, params, slope, torque_limit, label_size=10)
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(fig.bbox)
        self.animated = [a for a in ax.get_children() if a.get_animated()]


_VIEWS: dict = {}


def _view(params, slope, width, height, torque_limit) -> _View:
    key = (params, slope, width, height, torque_limit)
    view = _VIEWS.get(key)
    if view is None:
        if len(_VIEWS) >= 8:  # a few robots at a time (a vector env's, a random draw's)
            _VIEWS.pop(next(iter(_VIEWS)))
        view = _VIEWS[key] = _View(params, slope, width, height, torque_limit)
    return view


class _Window:
    """A pyplot window showing frames (``render_mode="human"``)."""

    def __init__(self) -> None:
        # matplotlib is imported on the first frame (it is optional): pyplot and its image.
        self._plt: Any = None
        self._image: Any = None

    def show(self, image: np.ndarray, fps: float) -> None:
        if self._plt is None:
            import matplotlib.pyplot as plt

            self._plt = plt
            fig = plt.figure("mwip")
            ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
            ax.set_axis_off()
            self._image = ax.imshow(image)
            plt.show(block=False)
        else:
            self._image.set_data(image)
        self._plt.pause(1.0 / fps)

    def close(self) -> None:
        if self._plt is not None:
            self._plt.close("mwip")
            self._plt = None


def show(window: _Window | None, image: np.ndarray, fps: float) -> _Window:
    """Show ``image`` in ``window`` (created when None); returns the window."""
    window = window or _Window()
    window.show(image, fps)
    return window

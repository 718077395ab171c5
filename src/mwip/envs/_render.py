"""A minimal side-view frame of the robot for the environments' ``render()``.

The interface is :func:`frame` (state, params, slope -> RGB array); the animation module
can replace the drawing behind it. Drawn with matplotlib's Agg canvas (no pyplot, so the
user's backend and figures are left alone); :func:`show` opens a pyplot window for
``render_mode="human"``.
"""

from __future__ import annotations

import math

import numpy as np

from ..params import RobotParams

__all__ = ["frame", "show"]

_VIEW = 0.3  # m of ground shown either side of the axle


def _matplotlib():
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - matplotlib is a core dependency
        raise ImportError("rendering needs matplotlib: pip install matplotlib") from exc
    return Figure, FigureCanvasAgg


def frame(
    state, params: RobotParams, slope: float, *, width: int = 480, height: int = 320
) -> np.ndarray:
    """The robot seen from its right side, the camera following the axle.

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

    Returns
    -------
    ndarray of uint8, shape (height, width, 3)
    """
    Figure, FigureCanvasAgg = _matplotlib()
    s = np.asarray(state, dtype=np.float64)
    psi, theta, x = float(s[0]), float(s[1]), float(s[6])
    r, l = params.r, params.l
    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    cs, ss = math.cos(slope), math.sin(slope)
    # Axle: the contact point x along the incline, lifted r along the plane normal.
    ax_x, ax_z = x * cs - r * ss, x * ss + r * cs
    along = np.array([-_VIEW, _VIEW]) * 2.0 + x
    ax.plot(along * cs, along * ss, color="0.35", lw=2)
    wheel_angle = np.linspace(0.0, 2.0 * math.pi, 60)
    ax.fill(ax_x + r * np.cos(wheel_angle), ax_z + r * np.sin(wheel_angle), color="0.75")
    # A spoke at the wheel angle psi (forward roll turns it clockwise in this view).
    ax.plot([ax_x, ax_x + r * math.sin(psi)], [ax_z, ax_z + r * math.cos(psi)], color="0.2")
    top = 2.0 * l  # the body drawn as a rod twice the CoM height, theta from the vertical
    ax.plot([ax_x, ax_x + top * math.sin(theta)], [ax_z, ax_z + top * math.cos(theta)],
            color="tab:blue", lw=6, solid_capstyle="round")  # fmt: skip
    ax.plot(ax_x + l * math.sin(theta), ax_z + l * math.cos(theta), "o", color="tab:red")
    ax.text(0.02, 0.95, f"tilt {math.degrees(theta):+.1f} deg", transform=ax.transAxes,
            va="top", fontsize=10)  # fmt: skip
    aspect = height / width
    ax.set_xlim(ax_x - _VIEW, ax_x + _VIEW)
    ax.set_ylim(ax_z - 0.3 * 2 * _VIEW * aspect, ax_z + 0.7 * 2 * _VIEW * aspect)
    ax.set_aspect("equal", adjustable="box")
    ax.set_axis_off()
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[:height, :width, :3])


class _Window:
    """A pyplot window showing frames (``render_mode="human"``)."""

    def __init__(self) -> None:
        self._plt = None
        self._image = None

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

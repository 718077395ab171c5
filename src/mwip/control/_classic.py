"""What the classic balance controllers share (docs/controllers/).

The forward and yaw channels of the linearised nominal model, their zero-order-hold
discretisation, the design rate every automatic design scales with, the numba
controller they all run as, and the checks of their scenario-file settings.

Channels. On flat ground the linearisation (:func:`mwip.control.lqr.linearize`) splits
into a forward channel on ``x_f = [theta, theta_dot, psi_dot]`` (rad, rad/s) driven by
the common torque ``u_f = (u_r + u_l) / 2`` and a yaw channel on
``x_y = [alpha, alpha_dot]`` driven by the differential torque ``u_y = (u_r - u_l) / 2``
(N m per wheel); ``u_r = u_f + u_y``, ``u_l = u_f - u_y``.

Design rate. ``p_u``, the nominal model's unstable pole (rad/s; 12.03 rad/s on the
reference robot), sets the bandwidths of every automatic design, so that a design for
another robot scales with how fast that robot falls.
"""

from __future__ import annotations

import math

import numpy as np

from mwip._validate import real_number, whole_number
from mwip.control.lqr import linearize
from mwip.control.numba_controller import NumbaController
from mwip.errors import ParameterError
from mwip.plant.params import RobotParams

__all__ = [
    "ClassicController", "channel_models", "zoh", "unstable_rate", "split", "check_settings",
    "POSITIVE", "WHOLE", "DIAG4", "DIAG2", "FRACTION", "butterworth", "rate_or",
    "check_discrete_stable",
]  # fmt: skip

# Kinds of settings values (check_settings).
POSITIVE, WHOLE, DIAG4, DIAG2, FRACTION = "positive", "whole", "diag4", "diag2", "fraction"
# Where the LQR state x = [theta, psi_dot, theta_dot, alpha_dot] puts the forward channel.
_FORWARD_IN_LQR = (0, 2, 1)


def channel_models(
    nominal: RobotParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(A_f, B_f, A_y, B_y)``: the forward and yaw channels (module docstring).

    ``A_f`` (3, 3) and ``B_f`` (3,) on ``x_f = [theta, theta_dot, psi_dot]`` with input
    ``u_f`` (N m per wheel); ``A_y`` (2, 2) and ``B_y`` (2,) on ``[alpha, alpha_dot]``
    with ``u_y``.
    """
    lm = linearize(nominal)
    i = list(_FORWARD_IN_LQR)
    A_f = lm.A[np.ix_(i, i)].copy()
    B_f = lm.B[i, 0] + lm.B[i, 1]  # u_r = u_l = u_f
    A_y = np.array([[0.0, 1.0], [0.0, lm.A[3, 3]]])
    B_y = np.array([0.0, lm.B[3, 0] - lm.B[3, 1]])  # u_r = -u_l = u_y
    return A_f, B_f, A_y, B_y


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(Phi, Gamma)`` of ``x' = A x + B u`` with ``u`` held over ``Ts`` (s)."""
    B2 = B.reshape(A.shape[0], -1)
    n, m = B2.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = A
    big[:n, n:] = B2
    import scipy.linalg  # here, not at import: ``import mwip`` stays light

    E = scipy.linalg.expm(big * Ts)
    return E[:n, :n], E[:n, n:].reshape(B.shape)


def unstable_rate(nominal: RobotParams) -> float:
    """Return ``p_u`` (rad/s), the largest real part of the forward channel's poles."""
    A_f, _, _, _ = channel_models(nominal)
    p = float(np.max(np.linalg.eigvals(A_f).real))
    if not p > 0.0:
        raise ParameterError(f"the nominal robot's upright is not unstable (largest pole "
                             f"{p!r} rad/s): the automatic designs scale with its unstable "
                             "pole")  # fmt: skip
    return p


def butterworth(order: int, radius: float) -> np.ndarray:
    """Return the ``order`` Butterworth poles of ``radius`` (rad/s), in the left half plane."""
    k = np.arange(order)
    p = radius * np.exp(1j * np.pi * (2 * k + order + 1) / (2 * order))
    # Exact conjugate pairs and a real pole exactly real (place_poles checks them).
    p = np.where(np.abs(p.imag) < 1e-12 * radius, p.real + 0j, p)
    upper = p[p.imag > 0]
    return np.concatenate([upper, np.conj(upper), p[p.imag == 0]])


def split(u_f: float, u_y: float) -> tuple[float, float]:
    """Return the wheel torques ``(u_r, u_l)`` of the common and differential torques."""
    return u_f + u_y, u_f - u_y


def check_settings(owner: str, table: dict, keys: dict) -> dict:
    """Return ``table``'s settings checked against ``keys`` (key -> kind), or raise.

    Unknown keys are errors; POSITIVE: a finite number > 0; WHOLE: an integer >= 1;
    FRACTION: in (0, 1]; DIAG4/DIAG2: a diagonal (list of 4/2 numbers >= 0, > 0 for
    DIAG2) or the full matrix, symmetric, returned as a tuple of tuples.
    """
    extra = sorted(set(table) - set(keys))
    if extra:
        raise ParameterError(f"{owner}: unknown key(s) {', '.join(map(repr, extra))}; "
                             f"allowed: {', '.join(sorted(keys))}")  # fmt: skip
    out: dict = {}
    for key, value in table.items():
        kind = keys[key]
        if kind == POSITIVE:
            out[key] = real_number(owner, key, value, lo=0.0, lo_open=True)
        elif kind == FRACTION:
            out[key] = real_number(owner, key, value, lo=0.0, hi=1.0, lo_open=True)
        elif kind == WHOLE:
            out[key] = whole_number(owner, key, value, minimum=1)
        elif kind in (DIAG4, DIAG2):
            n = 4 if kind == DIAG4 else 2
            out[key] = _weight(owner, key, value, n, definite=kind == DIAG2)
        else:  # a programming error in a keys table
            raise ParameterError(f"{owner}.{key}: unknown kind {kind!r}")
    return out


def _weight(owner: str, key: str, value, n: int, *, definite: bool) -> tuple:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n) or not np.all(np.isfinite(arr)) or not np.array_equal(arr, arr.T):
        raise ParameterError(f"{owner}.{key} = {value!r}: must be {n} diagonal entries or a "
                             f"symmetric ({n}, {n}) array of finite numbers")  # fmt: skip
    low = float(np.min(np.linalg.eigvalsh(arr)))
    if (definite and low <= 0.0) or low < -1e-12:
        what = "positive definite" if definite else "positive semi-definite"
        raise ParameterError(f"{owner}.{key} = {value!r}: must be {what}")
    return tuple(tuple(float(v) for v in row) for row in arr)


class ClassicController(NumbaController):
    """A classic balance controller: a :class:`NumbaController` that knows its design.

    Parameters
    ----------
    step, params, memory_size, reset, sampling_period, torque_limit, name
        As :class:`~mwip.control.numba_controller.NumbaController`.
    design : dict
        The design values it was built with (bandwidths, gains; JSON-ready), what
        :func:`mwip.control.gains.controller_gains` reports.
    memory_names : tuple of str
        Names of the memory entries :meth:`replay` returns (the first entries).
    """

    def __init__(self, step, params, *, memory_size: int = 1, reset=None,
                 sampling_period: float = 0.005, torque_limit: float = 1.5,
                 name: str = "classic", design: dict | None = None,
                 memory_names: tuple[str, ...] = ()):  # fmt: skip
        super().__init__(step, params, memory_size=memory_size, reset=reset,
                         sampling_period=sampling_period, torque_limit=torque_limit,
                         name=name)  # fmt: skip
        self.design = dict(design or {})
        if len(memory_names) > self.memory_size:
            raise ParameterError(f"{name}: more memory names than memory entries")
        self.memory_names = tuple(memory_names)

    def replay(self, measurement, *, full: bool = False) -> dict[str, np.ndarray]:
        """Run the controller over a run's recorded measurements; return its memory.

        Parameters
        ----------
        measurement : array_like, shape (n, 5)
            ``SimulationResult.measurement`` of a run of this controller (every sample
            kept). The controller's memory depends on the measurements only, so the
            replay is exactly the run's.
        full : bool
            Also return the whole memory, ``"memory"`` (n, memory_size).

        Returns
        -------
        dict
            ``memory_names`` -> array (n,): the memory after each sample's step (what
            the next sample starts from), and ``"torque"`` (n, 2), the clipped torques (N m).
        """
        ys = np.asarray(measurement, dtype=np.float64)
        if ys.ndim != 2 or ys.shape[1] != 5:
            raise ParameterError(f"measurement must have shape (n, 5), got {ys.shape}")
        n = ys.shape[0]
        mem = np.zeros(self.memory_size)
        nxt = np.empty(self.memory_size)
        out = np.empty((n, self.memory_size))
        torque = np.empty((n, 2))
        for j in range(n):
            y = np.ascontiguousarray(ys[j])
            if j == 0:
                self.reset_fn(self.params, y, mem)
            ur, ul = self.step_fn(self.params, mem, y, nxt)
            lim = self.torque_limit
            torque[j] = (min(max(ur, -lim), lim), min(max(ul, -lim), lim))
            mem[:] = nxt
            out[j] = mem
        signals = {name: out[:, i].copy() for i, name in enumerate(self.memory_names)}
        signals["torque"] = torque
        if full:
            signals["memory"] = out
        return signals


def rate_or(own: dict, key: str, default: float) -> float:
    """Return setting ``key`` of ``own`` if given, else ``default`` (a design rule's value)."""
    return float(own[key]) if key in own else float(default)


def check_discrete_stable(name: str, Acl: np.ndarray) -> None:
    """Raise if the sampled closed loop ``Acl`` of a design has an eigenvalue outside |z| < 1."""
    rho = float(np.max(np.abs(np.linalg.eigvals(Acl))))
    if not rho < 1.0 or not math.isfinite(rho):
        raise ParameterError(f"{name}: the design's linear sampled loop is unstable "
                             f"(spectral radius {rho:.4f}); lower its bandwidths or sample "
                             "faster")  # fmt: skip

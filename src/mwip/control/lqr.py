"""Linearisation at the upright equilibrium and the LQR baseline (Sec. V-B).

LQR state ``x = [theta, psi_dot, theta_dot, alpha_dot]`` (rad, rad/s), input
``u = [u_r, u_l]`` (N m), feedback ``u = +K x`` as printed in the paper. The state is in
the paper's order, which is not the measurement's: ``y = [theta, theta_dot, psi_dot,
alpha, alpha_dot]`` (:data:`mwip.control.base.MEASUREMENT_NAMES`); the weights Q and the
(2, 4) gain are on ``x``, the (2, 5) ``StateFeedback`` gain on ``y``. The weights are
read by one conversion, :func:`weight_matrix` (a number, the diagonal, or the matrix),
in the library and in scenario files alike.

The paper's printed gains (``LQR.paper()``) cannot come from the printed model with the
stated weights Q = 5 I4, R = 25 I2: the yaw channel decouples and its gain obeys
``K14^2 + (2 b (Dw + Db) / r) |K14| = 0.1`` for ``u = +K x``, so ``|K14| <= 0.3162``, while
the paper prints 0.3177 (docs/equations.md, "LQR baseline"). ``LQR.design`` builds the LQR from
the model's linearisation with those weights instead; both are kept.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from mwip._validate import real_number
from mwip.control._config import check_sampling_period
from mwip.control._zoh import zoh_cost
from mwip.control.base import MEASUREMENT_NAMES, StateFeedback
from mwip.errors import ParameterError
from mwip.plant.params import RobotParams

__all__ = [
    "LinearModel", "linearize", "LQR", "lqr_gain", "PAPER_LQR_GAIN", "LQR_STATE_NAMES",
    "sampled_loop_eigenvalues", "asbuilt_loop_eigenvalues", "weight_matrix", "STATE_ORDER",
    "SharedDiagonal",
]  # fmt: skip

LQR_STATE_NAMES = ("theta", "psi_dot", "theta_dot", "alpha_dot")
#: The LQR state and the measurement, in words, for docstrings and error messages.
STATE_ORDER = (
    f"x = [{', '.join(LQR_STATE_NAMES)}] (the LQR state; the measurement is in another "
    f"order, y = [{', '.join(MEASUREMENT_NAMES)}])"
)


class SharedDiagonal(str):
    """A searched weight whose whole diagonal is ONE coordinate of ``mwip tune``'s search.

    An entry of a ``*_SEARCHED`` declaration (:data:`mwip.control.gains.SEARCHED_KEYS`)
    names a scenario-file key; a plain name that holds a weight searches each diagonal
    entry on its own, this one searches one value ``r`` set on every diagonal entry
    (off-diagonal entries kept). R on ``[u_r, u_l]`` is declared so: the robot is
    left-right symmetric, so a search must not weigh one wheel's torque more than the
    other's (``R = r I2``). Made from the scenario-file key, ``SharedDiagonal("R")``; it
    compares, hashes and prints as that key.
    """

    __slots__ = ()


def weight_matrix(value, name: str = "Q", where: str = "LQR") -> np.ndarray:
    """Return an LQR weight as its matrix: ``Q`` on the state, ``R`` on the input.

    The one conversion of Q and R, for :func:`lqr_gain`, :meth:`LQR.design` and the
    scenario file's ``[controller.lqr]``. Accepted alike everywhere: a number ``q``
    (``q I``), the n diagonal entries, or the symmetric (n, n) matrix, finite; Q
    (n = 4, on :data:`STATE_ORDER`) positive semi-definite, R (n = 2, on
    ``[u_r, u_l]``) positive definite.

    Parameters
    ----------
    value : float or array_like
        The weight as given.
    name : str
        ``"Q"`` or ``"R"``.
    where : str
        What the error names as its owner (``"LQR"``, ``"controller.lqr"``).

    Returns
    -------
    numpy.ndarray
        The (n, n) float64 matrix.
    """
    n, on = (4, STATE_ORDER) if name == "Q" else (2, "u = [u_r, u_l]")
    forms = f"a number (times I{n}), {n} diagonal entries or a symmetric ({n}, {n}) array on {on}"

    shown = value.tolist() if isinstance(value, np.ndarray) else value  # on one line

    def fail(problem: str) -> ParameterError:
        return ParameterError(f"{where}.{name} = {shown!r}: {problem}; {name} may be {forms}")

    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise fail("not an array of numbers") from None
    if arr.dtype.kind not in "iuf":
        raise fail("must be real numbers")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise fail("must be finite")
    if arr.ndim == 0:
        M = float(arr) * np.eye(n)
    elif arr.shape == (n,):
        M = np.diag(arr)
    elif arr.shape == (n, n):
        M = arr.copy()
    else:
        raise fail(f"has shape {arr.shape}")
    if not np.array_equal(M, M.T):
        raise fail("must be symmetric")
    eig = np.linalg.eigvalsh(M)
    if name == "Q" and np.any(eig < -1e-12):
        raise fail("must be positive semi-definite")
    if name != "Q" and np.any(eig <= 0.0):
        raise fail("must be positive definite")
    return M


# Sec. V-B: K11..K14 (right wheel), K21..K24 (left wheel).
PAPER_LQR_GAIN = np.array([[10.1196, 0.3844, 1.0584, -0.3177], [10.1196, 0.3844, 1.0584, 0.3177]])
PAPER_LQR_GAIN.flags.writeable = False

# Where each LQR state sits in y = [theta, theta_dot, psi_dot, alpha, alpha_dot].
_Y_INDEX = tuple(MEASUREMENT_NAMES.index(n) for n in LQR_STATE_NAMES)


@dataclass(frozen=True, eq=False)
class LinearModel:
    """``x' = A x + B u + offset`` about the upright equilibrium.

    ``offset`` is the constant acceleration from the slope (zero on flat ground): facing
    straight uphill the slope adds the torque -(mb + 2 mw) g r sin(slope) on the psi row.
    On a slope the body stands at the plane pitch ``phi = slope`` when theta = 0, so the
    mass matrix, the yaw inertia and (through that torque) the tilt column of A are those
    at ``phi = slope``; on flat ground this is the plain linearisation at the upright.
    """

    A: np.ndarray
    B: np.ndarray
    offset: np.ndarray
    state_names: tuple[str, ...] = LQR_STATE_NAMES
    input_names: tuple[str, ...] = ("u_r", "u_l")

    def to_statespace(self):
        """Return the linear model as a continuous-time python-control ``StateSpace``.

        Needs the ``control`` extra.

        Returns
        -------
        control.StateSpace
            ``x' = A x + B u``, ``y = x`` (C = I4, D = 0), with the states, inputs and
            outputs named :data:`LQR_STATE_NAMES` (rad, rad/s) and ``u_r``, ``u_l`` (N m).

        Notes
        -----
        ``offset`` is dropped: the system is ``A``, ``B`` alone. On flat ground the offset
        is zero and this is the whole model. On a slope the constant slope acceleration is
        not in it, so its states are deviations from the response to the offset alone
        (the model is linear: ``x(t) = x_ss(t) + x_offset(t)``, where ``x_offset`` solves
        ``x' = A x + offset`` from zero); add ``offset`` yourself, for example as a third,
        constant input with column ``offset``, to simulate the sloped model.
        """
        try:
            import control
        except ImportError as exc:
            raise ImportError(
                "to_statespace() needs python-control: pip install 'mwip[control]'"
            ) from exc
        return control.ss(
            self.A, self.B, np.eye(4), np.zeros((4, 2)),
            states=list(self.state_names), inputs=list(self.input_names),
            outputs=list(self.state_names),
        )  # fmt: skip


def linearize(params: RobotParams, *, slope: float = 0.0) -> LinearModel:
    """Analytic linearisation of (1) at theta = 0, all rates zero, heading uphill."""
    p = params
    # At theta = 0 facing uphill the plane pitch is phi = slope (mwip.plant.model): M is M(phi).
    c = math.cos(slope)
    s = math.sin(slope)
    mc = p.m12 * c + p.m12c  # with the rotors' constant coupling (docs/rotor.md)
    M0 = np.array([[p.m11, mc], [mc, p.m22]])
    Minv = np.linalg.inv(M0)
    # Right-hand sides of the psi and theta rows of (1), linear in x and u.
    F = np.array(
        [
            [0.0, -2.0 * (p.Dw + p.Db), 2.0 * p.Db, 0.0],
            [p.Gb, 2.0 * p.Db, -2.0 * p.Db, 0.0],
        ]
    )
    G = np.array([[1.0, 1.0], [-1.0, -1.0]])
    A = np.zeros((4, 4))
    B = np.zeros((4, 2))
    A[0, 2] = 1.0
    A[1:3, :] = Minv @ F
    B[1:3, :] = Minv @ G
    yaw_inertia = p.m33 + p.Ibl * s * s
    A[3, 3] = -2.0 * p.b**2 / p.r**2 * (p.Dw + p.Db) / yaw_inertia
    B[3, :] = np.array([1.0, -1.0]) * p.b / p.r / yaw_inertia
    offset = np.zeros(4)
    slope_torque = np.array([-p.total_mass * p.g * p.r * s, 0.0])
    offset[1:3] = Minv @ slope_torque
    # d(M^-1)/dtheta = -M^-1 (dM/dphi) M^-1 acting on the slope torque.
    dM = np.array([[0.0, -p.m12 * s], [-p.m12 * s, 0.0]])
    A[1:3, 0] += -Minv @ dM @ offset[1:3]
    return LinearModel(A, B, offset)


def lqr_gain(
    model: LinearModel,
    Q=None,
    R=None,
    *,
    sampling_period: float | None = None,
) -> np.ndarray:
    """Gain K for ``u = +K x`` minimising the integral of x'Qx + u'Ru.

    ``x = [theta, psi_dot, theta_dot, alpha_dot]`` (:data:`STATE_ORDER`; not the
    measurement's order). ``sampling_period=None`` solves the continuous Riccati
    equation; a period solves the discrete one for the zero-order-hold model with the
    exactly sampled cost (as MATLAB's ``lqrd``), so the discrete design optimises the
    same continuous-time cost.

    Parameters
    ----------
    model : LinearModel
        The linearised robot (:func:`linearize`).
    Q : float or array_like, optional
        State weight on x: a number, 4 diagonal entries or a (4, 4) matrix
        (:func:`weight_matrix`); default 5 I4.
    R : float or array_like, optional
        Input weight on ``[u_r, u_l]``: a number, 2 diagonal entries or a (2, 2) matrix;
        default 25 I2.
    sampling_period : float, optional
        Ts (s) of the discrete design; None: the continuous gain.

    Returns
    -------
    numpy.ndarray
        The (2, 4) gain on x.
    """
    Q = 5.0 * np.eye(4) if Q is None else weight_matrix(Q, "Q", "lqr_gain")
    R = 25.0 * np.eye(2) if R is None else weight_matrix(R, "R", "lqr_gain")
    import scipy.linalg  # here, not at import: ``import mwip`` stays light

    A, B = model.A, model.B
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # reported below as an error
            if sampling_period is None:
                P = scipy.linalg.solve_continuous_are(A, B, Q, R)
                K = np.linalg.solve(R, B.T @ P) * -1.0
            else:
                Ts = check_sampling_period(sampling_period)
                Phi, Gam, Qd, Rd, Nd = zoh_cost(A, B, Q, R, Ts)
                P = scipy.linalg.solve_discrete_are(Phi, Gam, Qd, Rd, s=Nd)
                K = -np.linalg.solve(Rd + Gam.T @ P @ Gam, Gam.T @ P @ Phi + Nd.T)
    except (np.linalg.LinAlgError, ValueError) as exc:
        if isinstance(exc, ParameterError):
            raise
        how = "continuous" if sampling_period is None else f"Ts = {sampling_period!r} s"
        raise ParameterError(
            f"LQR design ({how}) has no stabilising solution for this model and these weights "
            f"({exc}); a sampling period much longer than the robot's fall time (about "
            "sqrt(m22/Gb)) cannot be stabilised"
        ) from None
    if not np.all(np.isfinite(K)):
        raise ParameterError("LQR design gave a non-finite gain; check the model and weights")
    return K


class LQR(StateFeedback):
    """State feedback ``u = +K x`` on ``x = [theta, psi_dot, theta_dot, alpha_dot]``.

    Build with ``LQR(K)``, ``LQR.paper()`` (printed gains) or ``LQR.design(nominal, ...)``.
    ``K`` is the (2, 4) gain on ``x`` (``lqr.gain``), or the (2, 5) gain on the
    measurement ``y`` (``lqr.K``, as every :class:`StateFeedback` has it), whose yaw-angle
    column must then be zero; so ``LQR(lqr.K)`` and ``LQR(lqr.gain)`` rebuild ``lqr``.
    """

    #: The (2, 4) gain of ``u = +K x`` on :data:`LQR_STATE_NAMES`.
    gain: np.ndarray
    #: The weights it was designed with, ``{"Q": 4x4, "R": 2x2}`` as nested lists
    #: (:meth:`design`); empty for a gain given as such.
    weights: dict

    def __init__(
        self,
        K,
        *,
        sampling_period: float = 0.005,
        torque_limit: float = 1.5,
        name: str = "lqr",
    ):
        K = np.asarray(K, dtype=np.float64)
        layout = (
            f"LQR gain K must be a finite (2, 4) array on x = {LQR_STATE_NAMES}, or (2, 5) on "
            f"y = {MEASUREMENT_NAMES} with a zero alpha column"
        )
        if not np.all(np.isfinite(K)):
            raise ParameterError(f"{layout}; got non-finite entries")
        if K.shape == (2, 5):
            alpha = MEASUREMENT_NAMES.index("alpha")
            if np.any(K[:, alpha] != 0.0):
                raise ParameterError(
                    f"{layout}; this one feeds back alpha, use StateFeedback(K) for that"
                )
            K = K[:, list(_Y_INDEX)]
        elif K.shape != (2, 4):
            raise ParameterError(f"{layout}; got shape {K.shape}")
        Ky = np.zeros((2, 5))
        Ky[:, list(_Y_INDEX)] = K
        super().__init__(Ky, sampling_period=sampling_period, torque_limit=torque_limit, name=name)
        object.__setattr__(self, "gain", K.copy())
        object.__setattr__(self, "weights", {})

    @classmethod
    def paper(
        cls, *, sampling_period: float = 0.005, torque_limit: float = 1.5, name: str = "lqr-paper"
    ) -> LQR:
        """Build the LQR with the paper's printed gains (Sec. V-B)."""
        return cls(
            PAPER_LQR_GAIN, sampling_period=sampling_period, torque_limit=torque_limit, name=name
        )

    @classmethod
    def design(
        cls,
        nominal: RobotParams | None = None,
        Q=None,
        R=None,
        *,
        discrete: bool = True,
        sampling_period: float = 0.005,
        torque_limit: float = 1.5,
        name: str = "lqr",
    ) -> LQR:
        """LQR from the linearised nominal model; default weights Q = 5 I4, R = 25 I2.

        ``discrete=True`` designs for the sampling period (zero-order hold, exactly
        sampled cost); ``False`` uses the continuous-time gain.

        Parameters
        ----------
        nominal : RobotParams, optional
            The controller's model of the robot (default: the reference robot).
        Q : float or array_like, optional
            State weight on ``x = [theta, psi_dot, theta_dot, alpha_dot]`` (the LQR
            state, not the measurement's order): a number, 4 diagonal entries
            (``[1, 1, 1, 1]``) or a (4, 4) matrix, as in a scenario file
            (:func:`weight_matrix`).
        R : float or array_like, optional
            Input weight on ``[u_r, u_l]``: a number, 2 diagonal entries or a (2, 2)
            matrix.
        discrete : bool
            Design for the sampling period (True) or use the continuous gain.
        sampling_period : float
            Ts (s).
        torque_limit : float
            Actuator limit per wheel (N m).
        name : str
            The controller's name.

        Returns
        -------
        LQR
            The designed controller.
        """
        model = linearize(nominal or RobotParams.reference())
        Q = None if Q is None else weight_matrix(Q, "Q", "LQR.design")
        R = None if R is None else weight_matrix(R, "R", "LQR.design")
        K = lqr_gain(model, Q, R, sampling_period=sampling_period if discrete else None)
        lqr = cls(K, sampling_period=sampling_period, torque_limit=torque_limit, name=name)
        weights = {"Q": (5.0 * np.eye(4) if Q is None else Q).tolist(),
                   "R": (25.0 * np.eye(2) if R is None else R).tolist()}  # fmt: skip
        object.__setattr__(lqr, "weights", weights)
        return lqr


def sampled_loop_eigenvalues(
    params: RobotParams,
    controller: StateFeedback,
    *,
    differenced_encoders: bool = True,
    actuation_delay: float = 0.0,
) -> np.ndarray:
    """Eigenvalues of the linearised sampled-data loop of a linear feedback.

    The plant (flat ground, upright) is discretised exactly with a zero-order hold at the
    controller's period. With ``differenced_encoders`` the wheel speed and yaw rate are
    what the simulator's sensors deliver: encoder angle differences over the last period
    (plus the gyro rate for psi_dot), which lag the true rates by about Ts/2; otherwise
    they are exact. The loop is stable when every eigenvalue is inside the unit circle;
    the wheel-angle and (without yaw feedback) yaw-angle modes sit at exactly 1.

    ``actuation_delay`` (s, >= 0) is the simulator's: the torque computed at sample k acts
    from t_k + delay until the next one takes effect. A delay ``m Ts + r`` with ``r`` in
    ``(0, Ts]`` applies over each period the torque of sample k - m - 1 for ``r``, then
    that of sample k - m (``m = 0``: the previous torque, then the new one); the torques
    on their way, ``m + 1`` of them, are states of the loop.

    Returns the eigenvalues sorted by decreasing magnitude.
    """
    p = params
    Ts = controller.sampling_period
    delay = real_number("", "actuation_delay", actuation_delay, lo=0.0, unit="s")
    m = max(0, math.ceil(delay / Ts * (1.0 - 1e-12)) - 1)  # whole periods before the switch
    tau = delay - m * Ts  # the rest: the earlier torque's share of the period, in (0, Ts]
    lm = linearize(p)
    # Continuous model on z = [theta, psi, alpha, theta_dot, psi_dot, alpha_dot].
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    order = [3, 4, 5]  # rows of theta'', psi'', alpha''
    lqr_rows = [2, 1, 3]  # the same rows in the LQR state [theta, psi_dot, theta_dot, alpha_dot]
    for zrow, lrow in zip(order, lqr_rows, strict=True):
        A[zrow, 0] = lm.A[lrow, 0]
        A[zrow, 3] = lm.A[lrow, 2]
        A[zrow, 4] = lm.A[lrow, 1]
        A[zrow, 5] = lm.A[lrow, 3]
        B[zrow] = lm.B[lrow]

    def hold(h):
        """exp(A h) and the integral of exp(A s) B over [0, h]."""
        import scipy.linalg

        E = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 8))]]) * h)
        return E[:6, :6], E[:6, 6:]

    Ad, _ = hold(Ts)
    late, Bd = hold(Ts - tau)  # the new torque acts over the last Ts - tau
    _, early = hold(tau)
    Bprev = late @ early  # the previous torque over the first tau
    kb = p.b / p.r
    # Motor (encoder) angles m_r, m_l = psi +- (b/r) alpha - theta, as rows on z.
    Mr = np.array([-1.0, 1.0, kb, 0, 0, 0])
    Ml = np.array([-1.0, 1.0, -kb, 0, 0, 0])
    half = 0.5 / kb
    # Measurement y = C_z z + C_prev [m_r_prev, m_l_prev].
    Cz = np.zeros((5, 6))
    Cp = np.zeros((5, 2))
    Cz[0, 0] = 1.0
    Cz[1, 3] = 1.0
    Cz[3] = half * (Mr - Ml)
    if differenced_encoders:
        Cz[2] = 0.5 * (Mr + Ml) / Ts
        Cz[2, 3] += 1.0
        Cp[2] = [-0.5 / Ts, -0.5 / Ts]
        Cz[4] = half * (Mr - Ml) / Ts
        Cp[4] = [-half / Ts, half / Ts]
    else:
        Cz[2, 4] = 1.0
        Cz[4, 5] = 1.0
    K = controller.K
    # Loop state [z (6), previous encoder angles (2), torques of lags 1 .. m + 1 (2 each)].
    n = 8 + 2 * (m + 1)
    F = np.zeros((n, n))
    if m == 0:
        F[:6, :6] = Ad + Bd @ K @ Cz
        F[:6, 6:8] = Bd @ K @ Cp
    else:
        F[:6, :6] = Ad
        F[:6, 8 + 2 * (m - 1) : 8 + 2 * m] = Bd  # the torque of lag m after the switch
    F[:6, n - 2 :] = Bprev  # lag m + 1 before it
    F[6, :6] = Mr
    F[7, :6] = Ml
    F[8:10, :6] = K @ Cz
    F[8:10, 6:8] = K @ Cp
    for i in range(m):  # every torque on its way ages by one sample
        F[10 + 2 * i : 12 + 2 * i, 8 + 2 * i : 10 + 2 * i] = np.eye(2)
    keep = list(range(6))
    if differenced_encoders:
        keep += [6, 7]
    if delay > 0.0:
        keep += list(range(8, n))
    eig = np.linalg.eigvals(F[np.ix_(keep, keep)])
    return eig[np.argsort(-np.abs(eig))]


def _plant_rows(params: RobotParams):
    """Continuous upright model on z = [theta, psi, alpha, theta', psi', alpha'].

    The one sampled_loop_eigenvalues uses.
    """
    lm = linearize(params)
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    for zrow, lrow in zip([3, 4, 5], [2, 1, 3], strict=True):
        A[zrow, 0] = lm.A[lrow, 0]
        A[zrow, 3] = lm.A[lrow, 2]
        A[zrow, 4] = lm.A[lrow, 1]
        A[zrow, 5] = lm.A[lrow, 3]
        B[zrow] = lm.B[lrow]
    return A, B


def _kalman_gains(Ts, q_angle, q_bias, r_tilt, p0, n_iter=200_000):
    """Steady-state gains (k1, k2) of the [tilt, bias] Kalman filter (estimators.py)."""
    p11, p12, p22 = r_tilt, 0.0, p0
    k1 = k2 = 0.0
    for _ in range(n_iter):
        p11 = p11 - 2.0 * Ts * p12 + Ts * Ts * p22 + q_angle
        p12 = p12 - Ts * p22
        p22 = p22 + q_bias
        s = p11 + r_tilt
        n1, n2 = p11 / s, p12 / s
        p22 = p22 - n2 * p12
        p12 = p12 - n1 * p12
        p11 = p11 - n1 * p11
        if abs(n1 - k1) < 1e-15 and abs(n2 - k2) < 1e-15:
            break
        k1, k2 = n1, n2
    return n1, n2


def asbuilt_loop_eigenvalues(
    params: RobotParams,
    controller: StateFeedback,
    *,
    motor=None,
    motor_nominal=None,
    imu=None,
    estimator=None,
    rate_resolution: float = 0.0,
) -> np.ndarray:
    """Eigenvalues of the linearised sampled loop of the robot as built.

    DC motors driven through the firmware's torque-to-duty conversion, the tilt estimator
    and the accelerometer seeing the robot's acceleration, encoder-differenced wheel
    speed.

    Linearised about upright rest (docs/motor.md, docs/imu.md): the motor's wheel torque
    is ``u = h - c w`` with the duty-held part ``h = N eta K_t V_s d / R`` and the
    back-EMF and friction damping ``c = N^2 eta (K_t K_b / R + tau_c / w_c)`` on the wheel
    rate relative to the body ``w`` (continuous, inside the period); the conversion of
    the NOMINAL motor computes ``d`` from the torque command and the ESTIMATED rate
    (friction compensated, linearised the same way). Gear efficiency is taken in the
    motoring direction; deadband, current limit and supply sag are left out (at rest
    they are inactive or second order). The accelerometer's tilt is
    ``theta - (r psi'' + up theta'') / g`` with the accelerations under the torque
    acting at the sample; the gyro reads theta' (biases drop out of a linear model).
    Tilt estimators: ``"noise"`` (exact theta), ``"complementary"``, ``"kalman"``
    (steady-state gains). Wheel speed: differencing only. No actuation delay.

    ``motor=None``: torque source; ``imu=None``: the tilt is exact theta.

    ``rate_resolution`` (rad/s): the wheel-rate estimate's step, one encoder count per
    period (``SensorModel.resolution(N) / Ts``); 0 (default) treats it as continuous.
    When one step at the motor shaft, ``N rate_resolution``, exceeds the nominal motor's
    ``coulomb_speed``, the firmware's friction compensation ``tau_c tanh(N w^ / w_c)`` is
    0 below one count and saturated from one count on: a relay, with no small-signal
    slope, so its term is left out (docs/asbuilt.md, "Case 1 as built").
    Returns the eigenvalues sorted by decreasing magnitude.
    """
    p = params
    Ts = controller.sampling_period
    A, B = _plant_rows(p)
    kb = p.b / p.r
    N = p.gear_ratio
    # Rates of the wheels relative to the body, w_i = psi' +- kb alpha' - theta'.
    Wd = np.array([[0.0, 0, 0, -1.0, 1.0, kb], [0.0, 0, 0, -1.0, 1.0, -kb]])
    if motor is not None:
        mn = motor_nominal or motor
        c = (
            N
            * N
            * motor.gear_efficiency
            * (
                motor.torque_constant * motor.back_emf_constant / motor.resistance
                + motor.coulomb_friction / motor.coulomb_speed
            )
        )
        g_true = N * motor.gear_efficiency * motor.torque_constant / motor.resistance
        # Nominal conversion: d V_s = R_n (u / (N eta_n) + tau_cn N w^ / w_cn) / K_tn
        #                              + K_bn N w^
        g_cmd = mn.resistance / (N * mn.gear_efficiency * mn.torque_constant)
        g_w = mn.resistance * mn.coulomb_friction * N / (mn.coulomb_speed * mn.torque_constant)
        if N * rate_resolution > mn.coulomb_speed:  # quantised: the compensation is a relay
            g_w = 0.0
        g_w += mn.back_emf_constant * N
        Gh = g_true * g_cmd  # h = Gh u_cmd + Hw w^
        Hw = g_true * g_w
    else:
        c, Gh, Hw = 0.0, 1.0, 0.0
    import scipy.linalg

    Ac = A - c * B @ Wd
    E = scipy.linalg.expm(np.block([[Ac, B], [np.zeros((2, 8))]]) * Ts)
    Ad, Bd = E[:6, :6], E[:6, 6:]
    tilt = "noise" if imu is None else "complementary"
    if imu is not None and estimator is not None:
        tilt = estimator.tilt
    if estimator is not None and estimator.speed != "difference":
        raise ParameterError(
            f"asbuilt_loop_eigenvalues: speed estimator {estimator.speed!r} is not modelled; "
            "only 'difference'"
        )
    n_e = {"noise": 0, "complementary": 1, "kalman": 2}[tilt]
    # Loop state X = [z (6), previous encoder angles (2), held drive input h (2), est].
    n = 10 + n_e
    iz, ih, ie = slice(0, 6), slice(8, 10), slice(10, n)
    Mr = np.array([-1.0, 1.0, kb, 0, 0, 0])
    Ml = np.array([-1.0, 1.0, -kb, 0, 0, 0])
    # Rows (on X) of the quantities the firmware computes at the sample.
    theta = np.zeros(n)
    theta[0] = 1.0
    gyro = np.zeros(n)
    gyro[3] = 1.0
    zdd = np.zeros((6, n))  # accelerations under the torque acting at t_k
    zdd[:, iz] = Ac
    zdd[:, ih] = B
    up = imu.position[2] if imu is not None else 0.0
    tilt_acc = theta - (p.r * zdd[4] + up * zdd[3]) / p.g
    rate_r = np.zeros(n)
    rate_l = np.zeros(n)
    rate_r[iz] = Mr / Ts
    rate_r[6] = -1.0 / Ts
    rate_l[iz] = Ml / Ts
    rate_l[7] = -1.0 / Ts
    e_new = np.zeros((n_e, n))
    if tilt == "noise":
        th_hat = theta
        gyro_hat = gyro
    elif tilt == "complementary":
        tau_c = estimator.time_constant if estimator is not None else 0.5
        a = tau_c / (tau_c + Ts)
        prev = np.zeros(n)
        prev[10] = 1.0
        th_hat = a * (prev + Ts * gyro) + (1.0 - a) * tilt_acc
        e_new[0] = th_hat
        gyro_hat = gyro
    else:
        q_a = (imu.gyro_noise * Ts) ** 2
        q_b = imu.gyro_bias_walk**2 * Ts
        r_t = estimator.kalman_tilt_noise**2
        k1, k2 = _kalman_gains(Ts, q_a, q_b, r_t, estimator.kalman_initial_bias_std**2)
        prev_th = np.zeros(n)
        prev_th[10] = 1.0
        prev_b = np.zeros(n)
        prev_b[11] = 1.0
        pred = prev_th + Ts * (gyro - prev_b)
        th_hat = pred + k1 * (tilt_acc - pred)
        b_hat = prev_b + k2 * (tilt_acc - pred)
        e_new[0] = th_hat
        e_new[1] = b_hat
        gyro_hat = gyro - b_hat
    half = 0.5 / kb
    Cy = np.zeros((5, n))
    Cy[0] = th_hat
    Cy[1] = gyro_hat
    Cy[2] = 0.5 * (rate_r + rate_l) + gyro_hat
    Cy[3, iz] = half * (Mr - Ml)
    Cy[4] = half * (rate_r - rate_l)
    K = controller.K
    H = Gh * (K @ Cy) + Hw * np.vstack([rate_r, rate_l])  # new held drive input
    F = np.zeros((n, n))
    F[iz] = Ad @ np.eye(6, n) + Bd @ H
    F[6, iz] = Mr
    F[7, iz] = Ml
    F[ih] = H
    F[ie] = e_new
    eig = np.linalg.eigvals(F)
    return eig[np.argsort(-np.abs(eig))]

"""LQG: the designed discrete LQR on a steady-state Kalman filter of the measurements.

(docs/controllers/linear.md.) The LQR is the catalogue's ``lqr`` (ZOH model, exactly
sampled cost, Q = 5 I4, R = 25 I2 by default) on ``x = [theta, psi_dot, theta_dot,
alpha_dot]``; the filter is the steady-state (current-estimate) Kalman filter of the
same ZOH model, measuring x's four entries directly, run each sample as::

    x_hat = x_pred + M (y_x - x_pred)          (update with this sample's measurement)
    u = clip(K x_hat)                          (the LQR on the estimate)
    x_pred+ = Phi x_hat + Gamma u              (predict with the torque applied)

Noise covariances, from the scenario's sensor model (:class:`MeasurementNoise`):

- measurement: tilt ``sigma_t^2``; pitch rate ``sigma_g^2``; wheel speed (mean encoder
  rate, backward difference over Ts, plus the gyro rate) ``q^2 / (12 Ts^2) + sigma_g^2``,
  correlated with the pitch rate by ``sigma_g^2`` (the same gyro); yaw rate (encoder
  difference) ``(r/b)^2 q^2 / (12 Ts^2)``; ``q`` the encoder's wheel angle per count
  (uniform quantisation, variance q^2/12, taken as white);
- process: a white generalised torque on each of the psi, theta and alpha rows of (1)
  with standard deviation ``sigma_d = 0.1 torque_limit`` per sample, held over the
  period (enters as the ZOH input matrix of the rows' torques).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mwip._validate import real_number, whole_number
from mwip.control._classic import DIAG2, DIAG4, POSITIVE, ClassicController, zoh
from mwip.control._config import check_sampling_period, check_torque_limit
from mwip.control.lqr import SharedDiagonal, linearize, lqr_gain, weight_matrix
from mwip.errors import ParameterError
from mwip.plant.params import RobotParams
from mwip.plant.sensors import encoder_resolution

__all__ = ["MeasurementNoise", "design_lqg", "lqg_step", "lqg_reset", "LQG_KEYS",
           "LQG_SEARCHED"]  # fmt: skip

#: Scenario-file keys of ``[controller.lqg]``: the LQR weights and the process noise.
LQG_KEYS = {"Q": DIAG4, "R": DIAG2, "process_noise_Nm": POSITIVE}
#: The keys ``mwip tune`` searches: the diagonal of Q, one value of R = r I2 (the wheels
#: are symmetric) and the process noise (the Riccati equations then set the gains).
LQG_SEARCHED = ("Q", SharedDiagonal("R"), "process_noise_Nm")

# Where x = [theta, psi_dot, theta_dot, alpha_dot] sits in y.
_Y_OF_X = (0, 2, 1, 4)
# Parameter layout: limit, K (2x4), M (4x4), Phi (4x4), Gamma (4x2), row-major.
P_LIMIT = 0
P_K = 1
P_M = P_K + 8
P_PHI = P_M + 16
P_GAM = P_PHI + 16
P_SIZE = P_GAM + 8


@dataclass(frozen=True)
class MeasurementNoise:
    """The measurement noise the Kalman filter is designed for.

    Parameters
    ----------
    tilt_rad : float
        Standard deviation of the tilt reading (rad).
    gyro_rad_per_s : float
        Standard deviation of the pitch-rate gyro (rad/s).
    encoder_quantum_rad : float
        Wheel angle per encoder count (rad); 0 for ideal encoders.
    """

    tilt_rad: float = 0.002
    gyro_rad_per_s: float = 0.01
    encoder_quantum_rad: float = 2.0 * math.pi / 1024

    def __post_init__(self) -> None:
        for name in ("tilt_rad", "gyro_rad_per_s", "encoder_quantum_rad"):
            object.__setattr__(self, name, real_number("MeasurementNoise", name,
                                                       getattr(self, name), lo=0.0))  # fmt: skip

    @classmethod
    def from_sensors(cls, sensors, params: RobotParams) -> MeasurementNoise:
        """Return the noise of a scenario's sensor model (``mwip.sim.scenario.SensorModel``).

        Parameters
        ----------
        sensors : SensorModel
            Its ``tilt_noise``, ``gyro_noise``, ``encoder_cpr`` and
            ``encoder_on_motor_shaft`` are read.
        params : RobotParams
            The nominal robot (its gear ratio for an encoder on the motor shaft).

        Returns
        -------
        MeasurementNoise
        """
        cpr = whole_number("sensors", "encoder_cpr", sensors.encoder_cpr, minimum=0)
        q = (
            0.0
            if cpr == 0
            else encoder_resolution(
                cpr,
                gear_ratio=params.gear_ratio,
                on_motor_shaft=bool(sensors.encoder_on_motor_shaft),
            )
        )
        return cls(float(sensors.tilt_noise), float(sensors.gyro_noise), q)

    def covariance(self, params: RobotParams, sampling_period: float) -> np.ndarray:
        """Return the (4, 4) covariance on ``[theta, psi_dot, theta_dot, alpha_dot]``.

        The module docstring's formulas; a floor of 1e-12 on the diagonal keeps ideal
        sensors invertible.
        """
        Ts = check_sampling_period(sampling_period)
        g2 = self.gyro_rad_per_s**2
        e2 = self.encoder_quantum_rad**2 / (12.0 * Ts**2)
        Rv = np.array([
            [self.tilt_rad**2, 0.0, 0.0, 0.0],
            [0.0, e2 + g2, g2, 0.0],
            [0.0, g2, g2, 0.0],
            [0.0, 0.0, 0.0, (params.r / params.b) ** 2 * e2],
        ])  # fmt: skip
        return Rv + 1e-12 * np.eye(4)


@njit(cache=True)
def lqg_reset(params, y0, mem):
    """Take the first measurement as the filter's first prediction."""
    for i in range(4):
        mem[i] = y0[_Y_OF_X[i]]
    for i in range(4, mem.shape[0]):
        mem[i] = 0.0


@njit(cache=True)
def lqg_step(params, mem, y, mem_next):
    """One sample: Kalman update, LQR on the estimate, prediction (module docstring)."""
    lim = params[P_LIMIT]
    innov0 = y[0] - mem[0]
    innov1 = y[2] - mem[1]
    innov2 = y[1] - mem[2]
    innov3 = y[4] - mem[3]
    xh0 = mem[0]
    xh1 = mem[1]
    xh2 = mem[2]
    xh3 = mem[3]
    # x_hat = x_pred + M (y_x - x_pred), written out (no allocation)
    m = P_M
    e0 = (
        xh0
        + params[m] * innov0
        + params[m + 1] * innov1
        + params[m + 2] * innov2
        + params[m + 3] * innov3
    )
    e1 = (
        xh1
        + params[m + 4] * innov0
        + params[m + 5] * innov1
        + params[m + 6] * innov2
        + params[m + 7] * innov3
    )
    e2 = (
        xh2
        + params[m + 8] * innov0
        + params[m + 9] * innov1
        + params[m + 10] * innov2
        + params[m + 11] * innov3
    )
    e3 = (
        xh3
        + params[m + 12] * innov0
        + params[m + 13] * innov1
        + params[m + 14] * innov2
        + params[m + 15] * innov3
    )
    k = P_K
    ur = params[k] * e0 + params[k + 1] * e1 + params[k + 2] * e2 + params[k + 3] * e3
    ul = params[k + 4] * e0 + params[k + 5] * e1 + params[k + 6] * e2 + params[k + 7] * e3
    ur = min(max(ur, -lim), lim)
    ul = min(max(ul, -lim), lim)
    for i in range(4):
        p = P_PHI + 4 * i
        g = P_GAM + 2 * i
        mem_next[i] = (params[p] * e0 + params[p + 1] * e1 + params[p + 2] * e2
                       + params[p + 3] * e3 + params[g] * ur + params[g + 1] * ul)  # fmt: skip
    mem_next[4] = e0
    mem_next[5] = e1
    mem_next[6] = e2
    mem_next[7] = e3
    return ur, ul


def design_lqg(nominal: RobotParams | None = None, *, sampling_period: float = 0.005,
               torque_limit: float = 1.5, settings: dict | None = None, sensors=None,
               name: str = "lqg") -> ClassicController:  # fmt: skip
    """Design the LQG on ``nominal`` (module docstring).

    Parameters
    ----------
    nominal : RobotParams, optional
        The design model (default: the reference robot).
    sampling_period : float
        Ts (s).
    torque_limit : float
        Per-wheel limit (N m); also sets the default process noise.
    settings : dict, optional
        :data:`LQG_KEYS` values: ``Q`` (4x4 or diagonal), ``R`` (2x2 or diagonal),
        ``process_noise_Nm``.
    sensors : SensorModel or MeasurementNoise, optional
        The scenario's sensors (default: the reproduction protocol's,
        ``MeasurementNoise()``).
    name : str
        The controller's name.

    Returns
    -------
    ClassicController
        Its memory: the prediction (4) and the last estimate (4) of x.
    """
    own = dict(settings or {})
    nom = nominal if nominal is not None else RobotParams.reference()
    Ts = check_sampling_period(sampling_period)
    limit = check_torque_limit(torque_limit)
    if sensors is None:
        noise = MeasurementNoise()
    elif isinstance(sensors, MeasurementNoise):
        noise = sensors
    else:
        noise = MeasurementNoise.from_sensors(sensors, nom)
    model = linearize(nom)
    Q = np.array(own["Q"]) if "Q" in own else None
    R = np.array(own["R"]) if "R" in own else None
    K = lqr_gain(model, Q, R, sampling_period=Ts)
    Phi, Gam = zoh(model.A, model.B, Ts)
    # Process noise: torques on the psi, theta, alpha rows, through M^-1 and the hold.
    p = nom
    M = np.array([[p.m11, p.m12 + p.m12c], [p.m12 + p.m12c, p.m22]])
    Bw = np.zeros((4, 3))
    Bw[1:3, 0:2] = np.linalg.inv(M)
    Bw[3, 2] = 1.0 / p.m33
    _, Gw = zoh(model.A, Bw, Ts)
    sigma_d = float(own.get("process_noise_Nm", 0.1 * min(limit, 1e3)))
    Qw = sigma_d**2 * Gw @ Gw.T
    Rv = noise.covariance(nom, Ts)
    try:
        import scipy.linalg  # here, not at import: ``import mwip`` stays light

        P = scipy.linalg.solve_discrete_are(Phi.T, np.eye(4), Qw + 1e-15 * np.eye(4), Rv)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ParameterError(f"lqg: the Kalman filter's Riccati equation has no solution ({exc})"
                             ) from None  # fmt: skip
    Mk = P @ np.linalg.inv(P + Rv)  # C = I: the current-estimate gain
    params = np.zeros(P_SIZE)
    params[P_LIMIT] = limit
    params[P_K : P_K + 8] = K.ravel()
    params[P_M : P_M + 16] = Mk.ravel()
    params[P_PHI : P_PHI + 16] = Phi.ravel()
    params[P_GAM : P_GAM + 8] = Gam.ravel()
    design = {"Q": weight_matrix(5.0 if Q is None else Q, "Q", "lqg").tolist(),
              "R": weight_matrix(25.0 if R is None else R, "R", "lqg").tolist(),
              "K": K.tolist(), "kalman_gain": Mk.tolist(), "process_noise_Nm": sigma_d,
              "measurement_covariance": Rv.tolist()}  # fmt: skip
    return ClassicController(lqg_step, params, memory_size=8, reset=lqg_reset,
                             sampling_period=Ts, torque_limit=limit, name=name, design=design,
                             memory_names=("theta_pred", "psi_dot_pred", "theta_dot_pred",
                                           "alpha_dot_pred", "theta_hat", "psi_dot_hat",
                                           "theta_dot_hat", "alpha_dot_hat"))  # fmt: skip

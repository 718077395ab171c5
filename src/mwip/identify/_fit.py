"""The fit, stage 1: each log prepared, then filtered linear least squares.

See ``docs/identification.md`` for the method; in short:

1. **Linear least squares on filtered equations.** (1) is linear in the base parameters,
   and in momentum form ``d/dt(Ym(q, q') beta) + Ya(q, q') beta = Eu u``
   (:func:`mwip.plant.model.momentum_regressor`, :func:`mwip.plant.model.regressor_rest`) it needs
   velocities only. The raw signals (encoder angles, gyro, tilt) AND the torque pass
   through the same zero-phase low-pass filter; the regressor is built from the filtered
   states, the momentum columns are differentiated, and the torque side is the filtered
   torque, so every linear term of the equation sees the same filter.
2. **Output-error refinement.** The full nonlinear model is simulated over the log with
   the logged torques and compared with the raw measurements (tilt, gyro, encoder
   angles), each weighted by its noise level. The upright robot is unstable, so the log
   is cut into short segments, each with its own initial state (multiple shooting); a
   Levenberg-Marquardt iteration fits parameters and initial states together, the states
   eliminated per step by a QR factorisation of each segment's block (``scipy.optimize.
   least_squares`` with a sparse Jacobian reaches the same optimum, about 100 times
   slower on a 60 s log: its iterative solver converges slowly on this structure).
3. **Intervals** from the Gauss-Newton covariance at the optimum, the segment states
   eliminated (Schur complement); the per-log share of the information says which log
   each parameter came from.

Stage 2 and the driver of the whole fit are :mod:`mwip.identify._refine`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mwip._validate import real_number, whole_number
from mwip.errors import LogError, ParameterError
from mwip.identify import _diagnosis as diagnosis
from mwip.identify._log import ExperimentLog
from mwip.plant.model import momentum_regressor, regressor_rest

__all__ = [
    "FitOptions",
    "FIT_PARAMETERS",
    "CHANNELS",
    "noise_level",
    "prepare",
    "SEEN_BY",
]

#: What the fit estimates: the base parameters with m12 = mbl r, Gb = mbl g (one rigid
#: body: mbl = mb l), and the wheel inertia Iwa when a spin test is given without masses.
FIT_PARAMETERS = ("m11", "mbl", "m22", "m33", "Ibl", "Dw", "Db", "Iwa")
SEEN_BY = {
    "balance": ("m11", "mbl", "m22", "m33", "Ibl", "Dw", "Db"),
    "swing": ("mbl", "m22", "Db"),
    "spin": ("Iwa", "Db"),
}
#: A parameter whose relative standard error exceeds this is not identifiable from the
#: logs (its 95% interval would reach past zero) and is held at a placeholder.
MAX_RELATIVE_STD = 0.5
#: Smallest noise level (per output) the output-error weights assume: far below any real
#: sensor, and it keeps the weights finite on noise-free (simulated) logs, where the
#: estimated noise is zero and the cost would otherwise be dominated by round-off.
SIGMA_FLOOR = {"balance": (1e-5, 1e-4, 1e-5, 1e-5), "swing": (1e-5, 1e-4), "spin": (1e-5, 1e-5)}
#: A segment whose mean squared weighted residual exceeds this many times the median
#: segment's is left out as an outlier (a push, a bump: a torque the log does not have).
OUTLIER_RATIO = 10.0
_MIN_COUNTS = 8  # peak-to-peak encoder motion below this many counts is "no motion"
#: The outputs the fit compares, per experiment (the columns of ``Prepared.y``).
CHANNELS = {
    "balance": ("tilt (rad)", "gyro (rad/s)", "enc_r angle (rad)", "enc_l angle (rad)"),
    "swing": ("swing angle (rad)", "gyro (rad/s)"),
    "spin": ("enc_r angle (rad)", "enc_l angle (rad)"),
}
#: What a balance log must determine for its model to be simulated at all: without the
#: inertias and the gravity term no placeholder robot exists (its m11, m12, m22, Gb).
BALANCE_CORE = ("m11", "mbl", "m22")


@dataclass(frozen=True)
class FitOptions:
    """Options of :func:`mwip.identify.fit`.

    Parameters
    ----------
    segment_duration : float
        Length of a multiple-shooting segment (s). Short enough that the open-loop
        unstable model stays close to the data, long enough to see the dynamics.
    cutoff : float
        Corner frequency (Hz) of the zero-phase Butterworth filter of the least squares.
    substeps : int
        RK4 steps per sampling period in the output-error simulation.
    drop_saturated : bool
        Leave out the segments with saturated torque instead of refusing the log.
    refine : bool
        Run the output-error refinement (False: least squares only).
    """

    segment_duration: float = 0.25
    cutoff: float = 5.0
    substeps: int = 2
    drop_saturated: bool = False
    refine: bool = True

    def __post_init__(self) -> None:
        for name, unit in (("segment_duration", "s"), ("cutoff", "Hz")):
            real_number("FitOptions", name, getattr(self, name), lo=0.0, lo_open=True, unit=unit)
        whole_number("FitOptions", "substeps", self.substeps, minimum=1)


def noise_level(x: np.ndarray) -> float:
    """Estimate the standard deviation of the white noise on a smooth signal.

    From its fourth difference (variance 70 sigma^2 for white noise; a smooth signal
    contributes (omega Ts)^4 of its amplitude), robust to outliers (median absolute
    deviation).
    """
    d4 = np.diff(np.asarray(x, dtype=np.float64), 4)
    if d4.size == 0:
        return 0.0
    mad = np.median(np.abs(d4 - np.median(d4)))
    return float(1.4826 * mad / math.sqrt(70.0))


# --------------------------------------------------------------------------------------
# Per-log preparation


@dataclass
class Prepared:
    log: ExperimentLog
    kind: str
    y: np.ndarray  # (N, n_out) measured outputs
    sigma: np.ndarray  # (n_out,) the weights: noise levels, then residual RMS
    starts: np.ndarray
    lengths: np.ndarray
    x0: np.ndarray  # (n_seg, n_states) initial guesses
    U: np.ndarray
    smooth: dict = field(default_factory=dict)
    seen: tuple = ()
    unseen_reason: dict = field(default_factory=dict)
    dropped: list = field(default_factory=list)  # start times (s) of outlier segments
    noise: np.ndarray | None = None  # (n_out,) the log's noise levels, found before the fit


def _filter(x: np.ndarray, cutoff: float, Ts: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    nyquist = 0.5 / Ts
    if cutoff >= nyquist:
        raise ParameterError(
            f"cutoff = {cutoff!r} Hz: must be below the Nyquist frequency {nyquist:g} Hz"
        )
    sos = butter(4, cutoff, fs=1.0 / Ts, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def _centred_torque(u: np.ndarray) -> np.ndarray:
    """Average the held torque over +-Ts/2 around each sample.

    The torque side at the sample instants that matches sampled states (a held u_k acts
    on [t_k, t_k+1)).
    """
    prev = np.vstack([u[:1], u[:-1]])
    return 0.5 * (prev + u)


def _segments(n: int, length: int, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    starts = np.arange(0, n - length + 1, length)
    starts = np.array([s for s in starts if keep[s : s + length].all()], dtype=np.int64)
    return starts, np.full(starts.size, length, dtype=np.int64)


def prepare(log: ExperimentLog, options: FitOptions) -> Prepared:
    """One log made ready for the fit: outputs, noise levels, segments, smoothed states.

    Checks the log first (:mod:`mwip.identify._diagnosis`): a log that contradicts its
    own declarations (units, experiment type, encoder resolution), is saturated or has no
    excitation raises :class:`~mwip.errors.LogError`.
    """
    Ts = log.sampling_period
    n = log.n_samples
    where = f"log {log.name!r}"
    _refuse(diagnosis.torque_finding(where, log.torque, log.torque_limit))
    sat = log.saturated()
    if sat.any() and not options.drop_saturated:
        i = int(np.flatnonzero(sat)[0])
        raise LogError(
            f"log {log.name!r}: saturated: the torque is at the limit {log.torque_limit:g} N m "
            f"in {int(sat.sum())} samples (first at t = {log.time[i]:.3f} s), where the logged "
            "torque is not what the motor delivered; lower the excitation, or leave those "
            "segments out (drop_saturated, --drop-saturated)"
        )
    length = 4 * max(int(round(options.segment_duration / Ts / 4)), 1)
    starts, lengths = _segments(n, length, ~sat)
    if starts.size == 0:
        raise LogError(
            f"log {log.name!r}: no unsaturated segment of {options.segment_duration:g} s is left"
        )
    phi = log.encoder_angles
    res = log.resolution
    sig_enc = res / math.sqrt(12.0)
    sm = lambda x: _filter(x, options.cutoff, Ts)  # noqa: E731
    d = lambda x: np.gradient(x, Ts, axis=0)  # noqa: E731
    U = np.ascontiguousarray(log.torque, dtype=np.float64)
    ptp_counts = np.ptp(log.counts, axis=0)
    k = log.r / (2.0 * log.b)  # alpha = k (phi_r - phi_l)
    in_band = math.sqrt(2.0 * options.cutoff * Ts)  # white noise RMS kept by the filter
    reasons: dict[str, str] = {}
    if log.experiment == "balance":
        y = np.column_stack([log.tilt, log.gyro, phi[:, 0], phi[:, 1]])
        sigma = np.array([noise_level(log.tilt), noise_level(log.gyro), sig_enc, sig_enc])
        mean_phi = sm(phi.mean(axis=1))
        diff_phi = sm(phi[:, 0] - phi[:, 1])
        theta = sm(log.tilt)
        theta_d = sm(log.gyro)
        psi_d = d(mean_phi) + theta_d
        alpha_d = k * d(diff_phi)
        x0 = np.column_stack([mean_phi + theta, theta, k * diff_phi, psi_d, theta_d, alpha_d])
        smooth = {"theta": theta, "q_dot": np.column_stack([psi_d, theta_d, alpha_d])}
        seen = list(SEEN_BY["balance"])
        drive = np.ptp(log.counts.sum(axis=1)) / 2.0
        pitch = np.std(log.tilt - np.mean(log.tilt)) > 3.0 * sigma[0]
        if drive < _MIN_COUNTS and not pitch:
            raise LogError(
                f"log {log.name!r}: no excitation: tilt and wheels stay within the sensor "
                f"noise ({drive:.0f} counts of wheel motion); it cannot see "
                f"{', '.join(parameter_names(seen))}; add the excitation of docs/identification.md"
            )
        yaw = np.ptp(log.counts[:, 0] - log.counts[:, 1])
        if yaw < 2 * _MIN_COUNTS:
            for p in ("m33", "Ibl"):
                seen.remove(p)
                reasons[p] = f"no yaw motion in {log.name} ({yaw} counts between the wheels)"
        gyro_noise = sigma[1] * in_band
        _refuse(diagnosis.tilt_findings(where, "balance", log.tilt, d(theta), theta_d, gyro_noise))
    elif log.experiment == "swing":
        mean_phi = phi.mean(axis=1)
        offset = float(np.mean(log.tilt + mean_phi))  # psi0 of the held wheels
        theta_enc = offset - mean_phi
        y = np.column_stack([theta_enc, log.gyro])
        sigma = np.array([sig_enc, noise_level(log.gyro)])
        theta = sm(theta_enc)
        theta_d = d(theta)
        x0 = np.column_stack([theta, theta_d])
        smooth = {"theta": theta, "q_dot": np.column_stack([0 * theta, theta_d, 0 * theta])}
        seen = list(SEEN_BY["swing"])
        if np.ptp(log.counts.mean(axis=1)) < _MIN_COUNTS:
            raise LogError(
                f"log {log.name!r}: no excitation: the body does not swing "
                f"(< {_MIN_COUNTS} counts); it cannot see m22, Gb, Db"
            )
        gyro = sm(log.gyro)
        gyro_noise = sigma[1] * in_band
        _refuse(
            diagnosis.tilt_findings(where, "swing", log.tilt, d(sm(log.tilt)), gyro, gyro_noise)
        )
        _refuse(diagnosis.swing_encoder_finding(where, theta_d, gyro, gyro_noise, log.encoder_cpr))
    else:  # spin
        y = phi.copy()
        sigma = np.array([sig_enc, sig_enc])
        phis = sm(phi)
        x0 = np.column_stack([phis, d(phis)])
        smooth = {"phi": phis}
        seen = list(SEEN_BY["spin"])
        if np.min(ptp_counts) < _MIN_COUNTS:
            raise LogError(
                f"log {log.name!r}: no excitation: a wheel does not turn "
                f"(< {_MIN_COUNTS} counts); it cannot see Iwa, Db"
            )
        gyro_noise = noise_level(log.gyro) * in_band
        _refuse(diagnosis.still_body_finding(where, sm(log.gyro), gyro_noise))
    if not np.any(np.abs(log.torque) > 0):
        raise LogError(
            f"log {log.name!r}: no excitation: the torque is zero throughout, so the log "
            f"fixes only ratios of parameters and cannot see the scale of "
            f"{', '.join(parameter_names(seen))}; drive the motors with the excitation"
        )
    smooth["x_all"] = x0
    sigma = np.maximum(sigma, SIGMA_FLOOR[log.experiment])
    return Prepared(
        log,
        log.experiment,
        y,
        sigma,
        starts,
        lengths,
        np.ascontiguousarray(x0[starts]),
        U,
        smooth,
        tuple(seen),
        reasons,
        noise=sigma.copy(),
    )


def _refuse(finding: diagnosis.Finding | None) -> None:
    """Refuse, in one line, a log that fails a check before the fit: it is bad input."""
    if finding is not None:
        raise LogError(finding.message)


def parameter_names(fit_names) -> list[str]:
    out = []
    for p in fit_names:
        out += ["m12", "Gb"] if p == "mbl" else [p]
    return out


# --------------------------------------------------------------------------------------
# Stage 1: linear least squares on filtered equations


def ls_rows(
    prep: Prepared, options: FitOptions, masses_r2: float | None, *, states=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows (A, rhs, group) of the filtered linear equations, columns FIT_PARAMETERS.

    ``states`` = (theta, q_dot, r) replaces the smoothed states and the wheel radius of a
    balance or swing log (the unit and setting corrections of :func:`consistency`).
    """
    log = prep.log
    Ts = log.sampling_period
    r, b, g = log.r, log.b, log.g
    if states is not None:
        r = states[2]
    n = log.n_samples
    u = _filter(_centred_torque(log.torque), options.cutoff, Ts)
    trim = slice(min(int(0.5 / Ts), n // 4), n - min(int(0.5 / Ts), n // 4))
    col = {p: i for i, p in enumerate(FIT_PARAMETERS)}
    smooth = prep.smooth
    if prep.kind in ("balance", "swing"):
        theta, q_dot = states[:2] if states is not None else (smooth["theta"], smooth["q_dot"])
        Ym = momentum_regressor(theta, q_dot)
        Y = np.gradient(Ym, Ts, axis=0) + regressor_rest(theta, q_dot, b_over_r=b / r)
        base = np.zeros(Y.shape[:2] + (len(FIT_PARAMETERS),))
        # base columns m11 m12 m22 m33 Ibl Gb Dw Db -> fit columns (m12 = mbl r, Gb = mbl g)
        base[..., col["m11"]] = Y[..., 0]
        base[..., col["mbl"]] = r * Y[..., 1] + g * Y[..., 5]
        base[..., col["m22"]] = Y[..., 2]
        base[..., col["m33"]] = Y[..., 3]
        base[..., col["Ibl"]] = Y[..., 4]
        base[..., col["Dw"]] = Y[..., 6]
        base[..., col["Db"]] = Y[..., 7]
        k = b / r
        Eu_u = np.column_stack([u[:, 0] + u[:, 1], -(u[:, 0] + u[:, 1]), k * (u[:, 0] - u[:, 1])])
        rows = (0, 1, 2) if prep.kind == "balance" else (1,)  # swing: the theta row only
        A = np.concatenate([base[trim, i, :] for i in rows])
        rhs = np.concatenate([Eu_u[trim, i] for i in rows])
        group = np.concatenate([np.full(base[trim].shape[0], i) for i in rows])
        return A, rhs, group
    # spin: Iwa phi'' + Db phi' = u per wheel, momentum Iwa phi'
    phis = prep.smooth["phi"]
    rate = np.gradient(phis, Ts, axis=0)
    acc = np.gradient(rate, Ts, axis=0)
    A = np.zeros((2 * (trim.stop - trim.start), len(FIT_PARAMETERS)))
    rhs = np.concatenate([u[trim, 0], u[trim, 1]])
    a = np.concatenate([acc[trim, 0], acc[trim, 1]])
    A[:, col["Db"]] = np.concatenate([rate[trim, 0], rate[trim, 1]])
    if masses_r2 is None:
        A[:, col["Iwa"]] = a
    else:  # Iwa = (m11 - (mb + 2 mw) r^2) / 2
        A[:, col["m11"]] = 0.5 * a
        rhs = rhs + 0.5 * masses_r2 * a
    return A, rhs, np.zeros(A.shape[0], dtype=int)


def least_squares(blocks, free: list[str]):
    """Row-group-weighted least squares on the columns ``free``; returns (values, std)."""
    idx = [FIT_PARAMETERS.index(p) for p in free]
    A = np.concatenate([bl[0][:, idx] for bl in blocks])
    rhs = np.concatenate([bl[1] for bl in blocks])
    groups = np.concatenate([bl[2] + 10 * i for i, bl in enumerate(blocks)])
    w = np.ones_like(rhs)
    # Unweighted first; then each row group weighted by its robust residual scale, rows
    # beyond 5 of those scales left out (a push or a bump the log does not have).
    for _ in range(4):
        Aw = A * w[:, None]
        scale = np.linalg.norm(Aw, axis=0)
        scale[scale == 0] = 1.0
        sol, *_ = np.linalg.lstsq(Aw / scale, rhs * w, rcond=None)
        beta = sol / scale
        resid = rhs - A @ beta
        for gid in np.unique(groups):
            m = groups == gid
            sigma = 1.4826 * np.median(np.abs(resid[m])) or 1.0
            w[m] = np.where(np.abs(resid[m]) <= 5.0 * sigma, 1.0 / sigma, 0.0)
    Aw = A * w[:, None] / scale
    dof = max(len(rhs) - len(free), 1)
    s2 = np.sum(((rhs - A @ beta) * w) ** 2) / dof
    cov = np.linalg.pinv(Aw.T @ Aw) * s2
    std = np.sqrt(np.abs(np.diag(cov))) / scale
    return dict(zip(free, beta, strict=True)), dict(zip(free, std, strict=True))


def _unexplained(A, rhs, group, cols) -> float:
    """Return the fraction of the torque side the least squares leaves unexplained.

    Each row group (equation) is scaled to unit RMS so that pitch, drive and yaw count
    alike. As in :func:`least_squares`, rows beyond 5 robust standard deviations (a
    push, a bump) are left out, refitting twice.
    """
    idx = [FIT_PARAMETERS.index(p) for p in cols]
    unit = np.ones_like(rhs)
    for gid in np.unique(group):
        m = group == gid
        unit[m] = 1.0 / (math.sqrt(float(np.mean(rhs[m] ** 2))) or 1.0)
    A = A[:, idx] * unit[:, None]
    b = rhs * unit
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    keep = np.ones(b.size, dtype=bool)
    for _ in range(3):
        sol, *_ = np.linalg.lstsq(A[keep] / scale, b[keep], rcond=None)
        resid = b - (A / scale) @ sol
        for gid in np.unique(group):
            m = group == gid
            sigma = 1.4826 * float(np.median(np.abs(resid[m])))
            keep[m] = np.abs(resid[m]) <= 5.0 * sigma if sigma > 0 else True
    total = float(np.sum(b[keep] ** 2))
    return float(np.sum(resid[keep] ** 2)) / total if total > 0 else math.nan


def consistency(prep: Prepared, options: FitOptions) -> diagnosis.Check:
    """Fit the equations of motion to a balance log as declared and after each correction.

    The corrections are the simple unit or setting mistakes (encoder_cpr wrong by a
    quadrature factor, the diameter or the wrong unit for r, tilt and gyro in degrees):
    a correction that explains the log far better is the likely error. Filtering is
    linear, so each correction rescales the smoothed states instead of filtering again.
    """
    log = prep.log
    theta = prep.smooth["theta"]
    psi_d, theta_d, alpha_d = prep.smooth["q_dot"].T
    wheel_d = psi_d - theta_d  # d/dt of the mean motor angle
    cols = list(prep.seen)

    def rows(theta, psi_d, theta_d, alpha_d, r) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q_dot = np.column_stack([psi_d, theta_d, alpha_d])
        return ls_rows(prep, options, None, states=(theta, q_dot, r))

    unexplained = {"as logged": _unexplained(*ls_rows(prep, options, None), cols)}
    implied = {}
    for s in diagnosis.ENCODER_SCALES:
        key = f"encoder_scale:x{s:g}"
        implied[key] = (f"encoder_cpr = {log.encoder_cpr / s:.6g}", f"not {log.encoder_cpr}")
        A = rows(theta, s * wheel_d + theta_d, theta_d, s * alpha_d, log.r)
        unexplained[key] = _unexplained(*A, cols)
    for c in diagnosis.RADIUS_SCALES:
        key = f"radius_scale:x{c:g}"
        implied[key] = (f"r = {c * log.r:.4g} m", f"not {log.r:g} m")
        unexplained[key] = _unexplained(*rows(theta, psi_d, theta_d, c * alpha_d, c * log.r), cols)
    deg = diagnosis.DEGREE
    implied["degrees"] = ("tilt and gyro read as degrees", "")
    A = rows(deg * theta, wheel_d + deg * theta_d, deg * theta_d, alpha_d, log.r)
    unexplained["degrees"] = _unexplained(*A, cols)
    return diagnosis.correction_check(f"log {log.name!r}", unexplained, implied)


# --------------------------------------------------------------------------------------
# Stage 2: output error, multiple shooting


# --------------------------------------------------------------------------------------
# The whole fit

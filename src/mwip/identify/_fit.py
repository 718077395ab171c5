"""The fit: filtered linear least squares, then output-error refinement (multiple shooting).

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
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mwip._validate import real_number, whole_number
from mwip.errors import LogError, ParameterError
from mwip.identify import _diagnosis as diagnosis
from mwip.identify._log import ExperimentLog
from mwip.identify._models import simulate_segments
from mwip.plant.model import momentum_regressor, regressor_rest

__all__ = [
    "FitOptions",
    "FIT_PARAMETERS",
    "CHANNELS",
    "fit_parameters",
    "noise_level",
    "prepare",
    "output_error",
    "segment_rows",
    "check_same_robot",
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
_SIGMA_FLOOR = {"balance": (1e-5, 1e-4, 1e-5, 1e-5), "swing": (1e-5, 1e-4), "spin": (1e-5, 1e-5)}
#: A segment whose mean squared weighted residual exceeds this many times the median
#: segment's is left out as an outlier (a push, a bump: a torque the log does not have).
OUTLIER_RATIO = 10.0
_MIN_COUNTS = 8  # peak-to-peak encoder motion below this many counts is "no motion"
#: The outputs the fit compares, per experiment (the columns of ``_Prepared.y``).
CHANNELS = {
    "balance": ("tilt (rad)", "gyro (rad/s)", "enc_r angle (rad)", "enc_l angle (rad)"),
    "swing": ("swing angle (rad)", "gyro (rad/s)"),
    "spin": ("enc_r angle (rad)", "enc_l angle (rad)"),
}
#: What a balance log must determine for its model to be simulated at all: without the
#: inertias and the gravity term no placeholder robot exists (its m11, m12, m22, Gb).
_BALANCE_CORE = ("m11", "mbl", "m22")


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
class _Prepared:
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


def prepare(log: ExperimentLog, options: FitOptions) -> _Prepared:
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
                f"{', '.join(_names(seen))}; add the excitation of docs/identification.md"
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
            f"{', '.join(_names(seen))}; drive the motors with the excitation"
        )
    smooth["x_all"] = x0
    sigma = np.maximum(sigma, _SIGMA_FLOOR[log.experiment])
    return _Prepared(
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


def _names(fit_names) -> list[str]:
    out = []
    for p in fit_names:
        out += ["m12", "Gb"] if p == "mbl" else [p]
    return out


# --------------------------------------------------------------------------------------
# Stage 1: linear least squares on filtered equations


def _ls_rows(
    prep: _Prepared, options: FitOptions, masses_r2: float | None, *, states=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows (A, rhs, group) of the filtered linear equations, columns FIT_PARAMETERS.

    ``states`` = (theta, q_dot, r) replaces the smoothed states and the wheel radius of a
    balance or swing log (the unit and setting corrections of :func:`_consistency`).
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


def _least_squares(blocks, free: list[str]):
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
    alike. As in :func:`_least_squares`, rows beyond 5 robust standard deviations (a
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


def _consistency(prep: _Prepared, options: FitOptions) -> diagnosis.Check:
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
        return _ls_rows(prep, options, None, states=(theta, q_dot, r))

    unexplained = {"as logged": _unexplained(*_ls_rows(prep, options, None), cols)}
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


class _Problem:
    """Residuals of all logs for [free parameters / p0, segment initial states].

    Within a log every segment has the same length, so a log's residuals are an array
    (segment, sample, output) and its Jacobian is block-sparse: every segment depends on
    the parameters and on its own initial state only.
    """

    def __init__(self, preps, free, fixed, p0, masses_r2, options):
        self.preps = preps
        self.free = list(free)
        self.fixed = dict(fixed)
        self.p0 = np.array([p0[p] for p in self.free])
        self.masses_r2 = masses_r2
        self.options = options
        self.uses = [np.array([_depends(prep, p, masses_r2) for p in self.free]) for prep in preps]

    def values(self, xp) -> dict[str, float]:
        v = dict(self.fixed)
        v.update(zip(self.free, xp * self.p0, strict=True))
        if self.masses_r2 is not None and "m11" in v:
            v["Iwa"] = 0.5 * (v["m11"] - self.masses_r2)
        return v

    def outputs(self, i, values, X):
        prep = self.preps[i]
        log = prep.log
        h = log.sampling_period / self.options.substeps
        return simulate_segments(
            prep.kind,
            values,
            log.r,
            log.b,
            log.g,
            np.ascontiguousarray(X),
            prep.starts,
            prep.lengths,
            prep.U,
            self.options.substeps,
            h,
        )

    def residual(self, i, values, X) -> np.ndarray:
        """(n_seg, L * n_out) weighted residuals of log i."""
        prep = self.preps[i]
        pred = self.outputs(i, values, X)
        rows = segment_rows(prep)
        res = (pred[rows] - prep.y[rows]) / prep.sigma
        return res.reshape(len(prep.starts), -1)

    def residuals(self, xp, Xs) -> list[np.ndarray]:
        values = self.values(xp)
        return [self.residual(i, values, X) for i, X in enumerate(Xs)]

    def jacobian(self, xp, Xs, res, central: bool = False):
        """Finite differences: (J_p per log (n_seg, m, n_p), J_X per log (n_seg, m, n_x)).

        A parameter is perturbed for the whole log at once; a state index is perturbed in
        every segment at once (segments are independent), so a Jacobian costs n_p + n_x
        simulations of the log (forward differences) or twice that (central).
        """
        n_p = len(self.free)
        rel = 1e-5 if central else 1e-7
        Jp = [np.zeros(r.shape + (n_p,)) for r in res]
        for j in range(n_p):
            step = rel * max(abs(xp[j]), 1e-3)
            xq = xp.copy()
            xq[j] += step
            hi = self.values(xq)
            xq[j] -= 2 * step if central else step
            lo = self.values(xq)
            for i, X in enumerate(Xs):
                if self.uses[i][j]:
                    base = self.residual(i, lo, X) if central else res[i]
                    span = 2 * step if central else step
                    Jp[i][..., j] = (self.residual(i, hi, X) - base) / span
        values = self.values(xp)
        JX = []
        for i, X in enumerate(Xs):
            J = np.zeros(res[i].shape + (X.shape[1],))
            for c in range(X.shape[1]):
                step = rel * np.maximum(np.abs(X[:, c]), 1e-2)
                Xq = X.copy()
                Xq[:, c] += step
                up = self.residual(i, values, Xq)
                if central:
                    Xq[:, c] -= 2 * step
                    J[..., c] = (up - self.residual(i, values, Xq)) / (2 * step[:, None])
                else:
                    J[..., c] = (up - res[i]) / step[:, None]
            JX.append(J)
        return Jp, JX


def segment_rows(prep: _Prepared) -> np.ndarray:
    """Return the sample indices the segments of ``prep`` cover, in order."""
    return np.concatenate(
        [np.arange(s, s + n) for s, n in zip(prep.starts, prep.lengths, strict=True)]
    )


def _depends(prep: _Prepared, p: str, masses_r2) -> bool:
    if prep.kind == "spin" and p == "m11":
        return masses_r2 is not None
    return p in SEEN_BY[prep.kind]


def _reduced_step(Jp, JX, res, lam, *, back: bool = True):
    """One damped Gauss-Newton step with the segment states eliminated.

    Per segment, the state columns are factored by QR (with the Marquardt rows
    ``sqrt(lam) diag|J_X|`` appended) and the parameter columns and residuals projected
    onto their orthogonal complement: the reduced problem in the parameters is solved by
    least squares, then each segment's state step follows by back-substitution. This is
    the Schur complement done with orthogonal transformations: forming J^T J instead
    squares the condition number, and with precise encoders (small sigma) the reduced
    information is lost to cancellation.

    Returns (dp, dXs, per-log information matrices J_p_perp^T J_p_perp).
    """
    n_p = Jp[0].shape[-1]
    rows_p, rows_r, saved, infos = [], [], [], []
    for jp, jx, r in zip(Jp, JX, res, strict=True):
        n_seg, m, n_x = jx.shape
        scale = np.sqrt(np.einsum("smi,smi->si", jx, jx))
        # A segment whose simulation left the valid range has zero columns: keep R
        # invertible there (its step is then zero and it ends up an outlier).
        scale = np.maximum(scale, 1e-8 * scale.max(axis=1, keepdims=True) + 1e-300)
        damp = math.sqrt(max(lam, 1e-20)) * scale[:, :, None] * np.eye(n_x)
        aug = np.concatenate([jx, damp], axis=1)
        Q, R = np.linalg.qr(aug)
        jp_aug = np.concatenate([jp, np.zeros((n_seg, n_x, n_p))], axis=1)
        r_aug = np.concatenate([r, np.zeros((n_seg, n_x))], axis=1)
        jp_perp = jp_aug - Q @ np.einsum("smi,smj->sij", Q, jp_aug)
        r_perp = r_aug - np.einsum("smi,si->sm", Q, np.einsum("smi,sm->si", Q, r_aug))
        rows_p.append(jp_perp.reshape(n_seg * (m + n_x), n_p))
        rows_r.append(r_perp.reshape(-1))
        saved.append((Q, R, jp_aug, r_aug))
        infos.append(rows_p[-1].T @ rows_p[-1])
    A = np.concatenate(rows_p)
    b = np.concatenate(rows_r)
    if n_p:
        colscale = np.sqrt(np.sum(A * A, axis=0)) + 1e-300
        A_d = np.concatenate([A, math.sqrt(lam) * np.diag(colscale)])
        b_d = np.concatenate([b, np.zeros(n_p)])
        dp = -np.linalg.lstsq(A_d / colscale, b_d, rcond=None)[0] / colscale
    else:
        dp = np.zeros(0)
    dXs = []
    for Q, R, jp_aug, r_aug in saved if back else ():
        rhs = np.einsum("smi,sm->si", Q, r_aug + jp_aug @ dp)
        dXs.append(-np.linalg.solve(R, rhs[..., None])[..., 0])
    return dp, dXs, infos


def _levenberg_marquardt(problem, xp, Xs, *, max_iter=60, tol=1e-10, central=False):
    """Levenberg-Marquardt on the multiple-shooting problem, states eliminated per step."""
    res = problem.residuals(xp, Xs)
    cost = 0.5 * sum(float(np.sum(r * r)) for r in res)
    lam = 1e-3
    n_sims = 1
    for _ in range(max_iter):
        Jp, JX = problem.jacobian(xp, Xs, res, central)
        n_sims += (len(xp) + Xs[0].shape[1]) * (2 if central else 1)
        improved = False
        for _ in range(12):
            dp, dXs, _ = _reduced_step(Jp, JX, res, lam)
            xp_new = xp + dp
            Xs_new = [X + dX for X, dX in zip(Xs, dXs, strict=True)]
            res_new = problem.residuals(xp_new, Xs_new)
            n_sims += 1
            cost_new = 0.5 * sum(float(np.sum(r * r)) for r in res_new)
            if np.isfinite(cost_new) and cost_new < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        drop = (cost - cost_new) / max(cost, 1e-300)
        absolute = cost - cost_new
        xp, Xs, res, cost = xp_new, Xs_new, res_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        # Converged when the cost no longer moves: by less than 1e-4 (in units of the
        # weighted chi^2 / 2, i.e. parameter moves far below one standard error) or by a
        # relative tol (noise-free logs, where the cost itself goes to zero).
        if absolute < 1e-4 or drop < tol:
            break
    return xp, Xs, res, cost, n_sims


def _drop_outliers(preps, res, Xs, q: int) -> bool:
    """Leave out segments the model cannot follow from any initial state (in place).

    ``res`` and ``Xs`` are those of a level whose segments are the logs' cut into ``q``;
    a full segment goes when one of its parts is an outlier.
    """
    any_dropped = False
    for i, (prep, r) in enumerate(zip(preps, res, strict=True)):
        part_cost = np.mean(r * r, axis=1)
        limit = OUTLIER_RATIO * max(float(np.median(part_cost)), 1.0)
        bad = part_cost.reshape(-1, q).max(axis=1) > limit
        if bad.any() and not bad.all():
            t0 = prep.log.time[0]
            prep.dropped += [float(prep.log.time[s] - t0) for s in prep.starts[bad]]
            prep.starts = prep.starts[~bad]
            prep.lengths = prep.lengths[~bad]
            prep.x0 = prep.x0[~bad]
            Xs[i] = Xs[i][~np.repeat(bad, q)]
            any_dropped = True
    return any_dropped


def _reweight(preps, res) -> bool:
    """Scale each channel's noise level by its residual RMS; True if one moved by > 5%.

    Outlier segments are already left out.
    """
    changed = False
    for prep, r in zip(preps, res, strict=True):
        factor = np.sqrt(np.mean(r.reshape(-1, len(prep.sigma)) ** 2, axis=0))
        new = np.maximum(prep.sigma * factor, _SIGMA_FLOOR[prep.kind])
        changed |= bool(np.any(np.abs(new / prep.sigma - 1.0) > 0.05))
        prep.sigma = new
    return changed


def _subdivided(prep: _Prepared, q: int) -> _Prepared:
    """``prep`` with every segment cut into ``q`` equal parts (states from smoothing)."""
    from dataclasses import replace

    m = int(prep.lengths[0]) // q
    starts = (prep.starts[:, None] + m * np.arange(q)[None, :]).ravel()
    return replace(
        prep,
        starts=starts,
        lengths=np.full(starts.size, m, dtype=np.int64),
        x0=np.ascontiguousarray(prep.smooth["x_all"][starts]),
    )


def output_error(preps, free, fixed, p0, masses_r2, options):
    """Fit by multiple-shooting output error, with continuation in the segment length.

    Quarter segments first (nearly linear even for the unstable upright robot, so
    Gauss-Newton converges from smoothed states), then halves, then full segments, each
    level from the previous one's states. At each level, outlier segments are left out
    and the noise levels re-estimated from the residuals, then the level is refitted.
    """
    xp = np.ones(len(free))
    Xs = [_subdivided(prep, 4).x0.copy() for prep in preps]
    n_sims = 0
    for q in (4, 2, 1):
        if q < 4:
            Xs = [X[::2] for X in Xs]
        final = q == 1
        for _ in range(4):
            level = [_subdivided(prep, q) for prep in preps]
            problem = _Problem(level, free, fixed, p0, masses_r2, options)
            xp, Xs, res, cost, n = _levenberg_marquardt(
                problem, xp, Xs, max_iter=60 if final else 15, tol=1e-10 if final else 1e-6
            )
            n_sims += n
            dropped = _drop_outliers(preps, res, Xs, q)
            changed = _reweight(preps, problem.residuals(xp, Xs) if dropped else res)
            if not (dropped or changed):
                break
    level = [_subdivided(prep, 1) for prep in preps]
    problem = _Problem(level, free, fixed, p0, masses_r2, options)
    res = problem.residuals(xp, Xs)
    cost = 0.5 * sum(float(np.sum(r * r)) for r in res)
    Jp, JX = problem.jacobian(xp, Xs, res, central=True)
    _, _, infos = _reduced_step(Jp, JX, res, 0.0, back=False)
    n_res = sum(r.size for r in res)
    n_vars = len(xp) + sum(X.size for X in Xs)
    return problem, xp, Xs, cost, infos, n_sims, n_res - n_vars


# --------------------------------------------------------------------------------------
# The whole fit


def fit_parameters(logs, options: FitOptions):
    """Run both stages on prepared logs; returns a dict the result object is built from.

    ``checks`` in it lists the fit's checks of itself (:mod:`mwip.identify._diagnosis`):
    the consistency of each balance log with the equations of motion, that a balance log
    determines the inertias, that the numerics succeeded, and each channel's residual
    against the log's noise level. A failed one makes the result not usable; the
    estimates are then those of the stage that got furthest.
    """
    t0 = time.perf_counter()
    check_same_robot(logs)
    preps = [prepare(log, options) for log in logs]
    masses = [(lg.mb, lg.mw) for lg in logs if lg.mb is not None and lg.mw is not None]
    masses_r2 = (masses[0][0] + 2 * masses[0][1]) * logs[0].r ** 2 if masses else None
    seen = set()
    for prep in preps:
        seen |= set(prep.seen)
    if masses_r2 is not None and "Iwa" in seen:
        seen.discard("Iwa")
        seen.add("m11")
    free = [p for p in FIT_PARAMETERS if p in seen]
    reasons: dict[str, str] = {}
    for prep in preps:
        for p, why in prep.unseen_reason.items():
            if p not in seen:
                reasons[p] = why
    out: dict[str, Any] = {
        "preps": preps,
        "free": [],
        "reasons": reasons,
        "ls_values": {},
        "ls_std": {},
        "ls_free_values": {},
        "ls_free_std": {},
        "fixed": {},
        "masses_r2": masses_r2,
        "checks": [],
    }
    checks: list[diagnosis.Check] = out["checks"]
    try:
        checks += [_consistency(prep, options) for prep in preps if prep.kind == "balance"]
        blocks = [_ls_rows(prep, options, masses_r2) for prep in preps]
        ls_values, ls_std = _least_squares(blocks, free)
        weak = [
            p
            for p in free
            if not (ls_values[p] > 0 and ls_std[p] < MAX_RELATIVE_STD * ls_values[p])
        ]
        for p in weak:
            reasons[p] = (
                f"not identifiable from these logs: least squares gives "
                f"{ls_values[p]:.3g} +- {1.96 * ls_std[p]:.2g} (95%)"
            )
        free = [p for p in free if p not in weak]
        if free:
            ls_values_free, ls_std_free = _least_squares(blocks, free)
        else:
            ls_values_free, ls_std_free = {}, {}
    except np.linalg.LinAlgError as exc:
        checks.append(_numerical_check(exc, "the least squares"))
        return _without_refinement(out, {p: math.nan for p in free}, {}, t0)
    fixed = {p: None for p in FIT_PARAMETERS if p not in free}
    placeholders, no_robot = _placeholders(ls_values_free, fixed, logs[0], masses_r2)
    out.update(
        free=free,
        ls_values=ls_values,
        ls_std=ls_std,
        ls_free_values=ls_values_free,
        ls_free_std=ls_std_free,
        fixed=placeholders,
    )
    unseen = _balance_unseen(preps, free, ls_values, ls_std)
    if unseen is not None:  # no robot to simulate the balance log with
        checks.append(unseen)
    elif no_robot and any(p.kind == "balance" for p in preps):
        # The balance model needs every base parameter, and the estimates make no robot
        # to take the placeholders from: the measured values contradict the log.
        text = f"the estimates make no rigid body: {no_robot}"
        finding = diagnosis.Finding("not_rigid_body", "fit", text)
        checks.append(diagnosis.Check("rigid body", text, "a rigid body", finding))
    failed = any(not c.passed for c in checks)  # the output error would refine nonsense
    if not options.refine or not free or failed:
        return _without_refinement(out, {**placeholders, **ls_values_free}, ls_std_free, t0)
    t_ls = time.perf_counter() - t0
    try:
        problem, xp, Xs, cost, per_log, n_eval, dof = output_error(
            preps, free, placeholders, ls_values_free, masses_r2, options
        )
        info = sum(per_log)
        s2 = 2.0 * cost / max(dof, 1)
        cov_scaled = np.linalg.pinv(info) * s2
    except np.linalg.LinAlgError as exc:
        checks.append(_numerical_check(exc, "the output-error fit"))
        return _without_refinement(out, {**placeholders, **ls_values_free}, ls_std_free, t0)
    values = problem.values(xp)
    std = {p: float(math.sqrt(abs(cov_scaled[j, j])) * problem.p0[j]) for j, p in enumerate(free)}
    total = np.diag(info)
    shares = {
        p: [float(pl[j, j] / total[j]) if total[j] > 0 else 0.0 for pl in per_log]
        for j, p in enumerate(free)
    }
    bad = [p for p in free if not (math.isfinite(values[p]) and math.isfinite(std[p]))]
    if bad or not np.all(np.isfinite(info)):
        checks.append(
            _numerical_check(None, f"the output-error fit (not finite: {', '.join(bad)})")
        )
    for prep in preps:
        channels = CHANNELS[prep.kind]
        checks += diagnosis.residual_checks(
            f"log {prep.log.name!r}", channels, prep.noise, prep.sigma
        )
    out.update(
        values=values,
        std=std,
        shares=shares,
        problem=problem,
        states=Xs,
        information=info,
        cov_scaled=cov_scaled,
        s2=s2,
        n_eval=n_eval,
        time_ls=t_ls,
        time_oe=time.perf_counter() - t0 - t_ls,
        cost=float(cost),
    )
    return out


def _without_refinement(out: dict, values: dict, std: dict, t0: float) -> dict:
    """``out`` finished with the least-squares ``values`` (no output-error stage)."""
    out.update(
        values=values,
        std=std,
        shares={},
        problem=None,
        time_ls=time.perf_counter() - t0,
        time_oe=0.0,
        n_eval=0,
        cost=math.nan,
    )
    return out


def _numerical_check(exc: Exception | None, stage: str) -> diagnosis.Check:
    what = f"{stage} failed numerically" + (f" ({exc})" if exc is not None else "")
    finding = diagnosis.Finding("numerical", "fit", what)
    return diagnosis.Check("numerics", what, "finite estimates", finding)


def _balance_unseen(preps, free, ls_values, ls_std) -> diagnosis.Check | None:
    """Check that a balance log determines m11, m12 / Gb and m22.

    The balance model cannot be simulated without them (no robot to take placeholders
    from). Whether the log moved enough tells too little excitation from a log that does
    not follow the model.
    """
    balance = [p for p in preps if p.kind == "balance"]
    missing = [p for p in _BALANCE_CORE if p not in free]
    if not balance or not missing:
        return None
    snr = max(float(np.std(p.log.tilt) / p.noise[0]) for p in balance)
    tilt = max(float(np.std(p.log.tilt)) for p in balance)
    ls = ", ".join(
        f"{'mb l' if p == 'mbl' else p} = {ls_values[p]:.3g} +- {1.96 * ls_std[p]:.2g}"
        for p in missing
    )
    seen = (
        f"the balance log does not determine {', '.join(_names(missing))} (least squares: "
        f"{ls}, 95%); its tilt moves {snr:.3g} times its noise, {math.degrees(tilt):.3g} deg "
        f"RMS (the excitation of docs/identification.md: about 12 times, 1.5 deg)"
    )
    symptom = "balance_unseen" if snr < diagnosis.EXCITED_TILT else "balance_mismatch"
    finding = diagnosis.Finding(symptom, "fit", seen)
    return diagnosis.Check("balance log determines m11, m12, m22, Gb", seen, "determined", finding)


def check_same_robot(logs) -> None:
    """Check that logs fitted (or validated) together declare one robot.

    They must declare the same r, b, g, and the same masses where given.
    """
    if not logs:
        raise ParameterError("fit needs at least one log")
    first = logs[0]
    for log in logs[1:]:
        for key in ("r", "b", "g", "mb", "mw"):
            a, b = getattr(first, key), getattr(log, key)
            if a is not None and b is not None and not math.isclose(a, b, rel_tol=1e-9):
                raise LogError(
                    f"logs {first.name!r} and {log.name!r} disagree on [measured] {key}: "
                    f"{a!r} vs {b!r}; logs fitted together must come from one robot"
                )


def _placeholders(values, fixed, log, masses_r2) -> tuple[dict[str, float], str]:
    """Return values for the parameters the logs cannot see, from an assumed realisation.

    The realisation is :func:`mwip.identify.realize`'s; the values are marked as
    placeholders in the report. Returns them and, when no robot could be realised (NaN
    placeholders), why not.
    """
    from mwip.identify._realize import realize

    known = {p: v for p, v in values.items()}
    if not fixed:
        return {}, ""
    try:
        robot, _ = realize(known, r=log.r, b=log.b, g=log.g, mb=log.mb, mw=log.mw)
    except ParameterError as exc:  # no robot to take them from
        return {p: math.nan for p in fixed}, str(exc)
    full = {
        "m11": robot.m11,
        "mbl": robot.mb * robot.l,
        "m22": robot.m22,
        "m33": robot.m33,
        "Ibl": robot.Ibl,
        "Dw": robot.Dw,
        "Db": robot.Db,
        "Iwa": robot.Iwa,
    }
    return {p: float(full[p]) for p in fixed}, ""

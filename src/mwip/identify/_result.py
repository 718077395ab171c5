"""The identification result: estimates with intervals, identifiability, validation."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mwip.errors import LogError, ParameterError
from mwip.identify import _diagnosis as diagnosis
from mwip.identify import _fit, _refine
from mwip.identify._log import ExperimentLog, read_log
from mwip.identify._realize import missing_for_robot, realize
from mwip.plant.model import BASE_PARAMETERS
from mwip.plant.params import RobotParams

__all__ = [
    "Estimate",
    "IdentificationResult",
    "Validation",
    "fit",
    "validate",
    "IDENTIFIED",
    "PARTIAL",
    "NOT_USABLE",
]

#: Result statuses. IDENTIFIED: every check passed and the estimates make a robot (a
#: scenario file). PARTIAL: every check passed, but the logs do not determine a whole
#: robot (e.g. a spin test alone). NOT_USABLE: a check failed; ``message`` names the
#: likely cause.
IDENTIFIED = "identified"
PARTIAL = "partial"
NOT_USABLE = "not usable"

_Z95 = 1.959963984540054
_UNITS = {
    "m11": "kg m^2",
    "m12": "kg m^2",
    "m22": "kg m^2",
    "m33": "kg m^2",
    "Ibl": "kg m^2",
    "Gb": "N m",
    "Dw": "N m s",
    "Db": "N m s",
    "Iwa": "kg m^2",
}


@dataclass(frozen=True)
class Estimate:
    """One identified parameter.

    ``value`` with standard error ``std`` (SI units, see ``unit``), ``status`` one of
    "identified", "weak" (95% interval wider than +-10%), "placeholder" (not
    identifiable from the logs: an assumed value), "rejected" (the fit failed its
    checks, see :attr:`IdentificationResult.message`), and ``source``: which logs carry
    its information (share of the Fisher information).
    """

    name: str
    value: float
    std: float
    status: str
    source: str
    unit: str
    reason: str = ""

    @property
    def interval(self) -> tuple[float, float]:
        """95% confidence interval (normal approximation)."""
        if not math.isfinite(self.std):
            return (math.nan, math.nan)
        return (self.value - _Z95 * self.std, self.value + _Z95 * self.std)

    @property
    def relative_halfwidth(self) -> float:
        """Half-width of the 95% interval relative to the estimate."""
        return _Z95 * self.std / abs(self.value) if self.value else math.inf


@dataclass(frozen=True, eq=False)
class IdentificationResult:
    """What :func:`fit` found.

    ``estimates`` maps m11, m12, m22, m33, Ibl, Gb, Dw, Db (and Iwa when a spin test saw
    it) to :class:`Estimate`; ``robot`` is a rigid-body :class:`~mwip.RobotParams` that
    reproduces the estimates exactly (``assumptions`` lists the choices the logs cannot
    check); ``noise`` the sensor noise levels found in each log; ``least_squares`` the
    first-stage values.

    ``status`` is :data:`IDENTIFIED`, :data:`PARTIAL` or :data:`NOT_USABLE` (a check
    failed: the estimates are marked "rejected" and ``robot`` must not be used);
    ``message`` says what happened in one line (for a failure: what was seen and the
    likely cause); ``checks`` every check the fit made of itself
    (:mod:`mwip.identify._diagnosis`).
    """

    estimates: dict[str, Estimate]
    robot: RobotParams | None
    assumptions: list[str]
    logs: list[ExperimentLog]
    noise: dict[str, dict[str, float]]
    least_squares: dict[str, float]
    identifiability: list[str]
    seconds: float
    simulations: int
    options: _fit.FitOptions
    _raw: dict = field(repr=False, default_factory=dict)
    status: str = IDENTIFIED
    message: str = ""
    checks: tuple[diagnosis.Check, ...] = ()

    @property
    def values(self) -> dict[str, float]:
        """The estimates' values by parameter name (SI units)."""
        return {k: e.value for k, e in self.estimates.items()}

    @property
    def usable(self) -> bool:
        """Whether the estimates passed every check (IDENTIFIED or PARTIAL)."""
        return self.status != NOT_USABLE

    def table_markdown(self) -> str:
        """Return the estimates as a markdown table: value, 95% interval, status, source."""
        lines = [
            "| parameter | estimate | 95% interval | +- | status | from |",
            "|---|---|---|---|---|---|",
        ]
        for e in self.estimates.values():
            lo, hi = e.interval
            iv = f"[{lo:.5g}, {hi:.5g}]" if math.isfinite(lo) else "-"
            rel = f"{100 * e.relative_halfwidth:.2g}%" if math.isfinite(e.std) else "-"
            status = e.status + (f": {e.reason}" if e.reason else "")
            lines.append(
                f"| {e.name} ({e.unit}) | {e.value:.6g} | {iv} | {rel} | {status} | {e.source} |"
            )
        return "\n".join(lines)


def _as_log(item) -> ExperimentLog:
    if isinstance(item, ExperimentLog):
        return item
    if isinstance(item, (str, Path)):
        return read_log(item)
    raise ParameterError(f"fit takes ExperimentLog objects or CSV paths, got {type(item).__name__}")


def fit(logs, *, options: _fit.FitOptions | None = None, **changes) -> IdentificationResult:
    """Identify the robot's parameters from one or more logs fitted together.

    Parameters
    ----------
    logs : ExperimentLog, path, or a sequence of them
        Logs of one robot (any mix of balance, spin and swing experiments).
    options : FitOptions, optional
        Method settings.
    **changes
        Single fields of ``options`` to override (``cutoff=3.0``).

    Returns
    -------
    IdentificationResult
        With ``status`` "identified", "partial" (the logs determine no whole robot) or
        "not usable" (the fit failed one of its own checks: ``message`` names what was
        seen and the likely cause, e.g. the torque's unit or encoder_cpr).

    Raises
    ------
    LogError
        A log is malformed, too short, saturated, has no excitation, or contradicts its
        own declarations (units, experiment type; docs/identification.md, section 7).
    """
    if isinstance(logs, (ExperimentLog, str, Path)):
        logs = [logs]
    logs = [_as_log(item) for item in logs]
    options = options or _fit.FitOptions()
    if changes:
        from dataclasses import replace

        options = replace(options, **changes)
    raw = _refine.fit_parameters(logs, options)
    return _build(raw, logs, options)


def _build(raw: dict, logs, options) -> IdentificationResult:
    values = dict(raw["values"])
    std = dict(raw["std"])
    log0 = logs[0]
    r, g = log0.r, log0.g
    known = {p: values[p] for p in raw["free"]}
    if raw["masses_r2"] is not None and "m11" in known:
        known["Iwa"] = 0.5 * (known["m11"] - raw["masses_r2"])
    checks = list(raw["checks"])
    gap = missing_for_robot(known, mb=log0.mb, mw=log0.mw)
    try:
        robot, notes = realize(known, r=r, b=log0.b, g=g, mb=log0.mb, mw=log0.mw)
    except ParameterError as exc:
        robot, notes = None, [f"no robot could be built: {exc}"]
        if gap is None and diagnosis.first_failure(checks) is None:
            # Everything a robot needs was identified, and it makes no rigid body.
            seen = f"the estimates make no rigid body: {exc}"
            finding = diagnosis.Finding("not_rigid_body", "fit", seen)
            checks.append(diagnosis.Check("rigid body", seen, "a rigid body", finding))
    measured = log0.mb is not None and log0.mw is not None
    if robot is not None:
        checks += diagnosis.plausibility_checks(robot, masses_measured=measured)
    failure = diagnosis.first_failure(checks)
    if failure is not None and failure.symptom in diagnosis.TORQUE_SCALE_SYMPTOMS:
        unit = _torque_unit(known, log0, measured, failure)
        if unit is not None:
            checks.append(unit)
            failure = diagnosis.first_failure(checks)
    if failure is not None:
        status, message = NOT_USABLE, failure.message
    elif robot is None:
        status, message = PARTIAL, f"no robot to write: {gap}"
    else:
        status, message = IDENTIFIED, "identified; every check passed"
    names = [lg.name for lg in logs]

    def source(p: str) -> str:
        shares = raw["shares"].get(p)
        if not shares:
            return "least squares" if p in raw["free"] else "-"
        parts = [(s, n) for s, n in zip(shares, names, strict=True) if s > 0.005]
        parts.sort(reverse=True)
        return ", ".join(f"{n} ({100 * s:.0f}%)" for s, n in parts)

    def estimate(name: str, fit_name: str, factor: float = 1.0) -> Estimate:
        if fit_name in raw["free"]:
            value = values[fit_name] * factor
            s = std.get(fit_name, math.nan) * factor
            rel = _Z95 * s / abs(value) if value else math.inf
            status = "identified" if rel <= 0.1 else "weak"
            return Estimate(name, value, s, status, source(fit_name), _UNITS[name])
        value = getattr(robot, name) if robot is not None else math.nan
        if fit_name == "mbl" and robot is not None:
            value = robot.mb * robot.l * factor
        reason = raw["reasons"].get(fit_name, "no log sees it")
        return Estimate(name, float(value), math.nan, "placeholder", "-", _UNITS[name], reason)

    estimates = {}
    for name in BASE_PARAMETERS:
        if name == "m12":
            estimates[name] = estimate(name, "mbl", r)
        elif name == "Gb":
            estimates[name] = estimate(name, "mbl", g)
        else:
            estimates[name] = estimate(name, name)
    if any(lg.experiment == "spin" for lg in logs):
        if "Iwa" in raw["free"]:
            estimates["Iwa"] = estimate("Iwa", "Iwa")
        elif raw["masses_r2"] is not None and "m11" in raw["free"]:
            e = estimates["m11"]
            estimates["Iwa"] = Estimate(
                "Iwa",
                0.5 * (e.value - raw["masses_r2"]),
                0.5 * e.std,
                e.status,
                e.source + " (with the measured masses)",
                _UNITS["Iwa"],
            )
    noise = {}
    for prep in raw["preps"]:
        channels = _fit.CHANNELS[prep.kind]
        noise[prep.log.name] = {c: float(s) for c, s in zip(channels, prep.sigma, strict=True)}
    identifiability = _identifiability(raw, estimates, r, g, logs)
    if status == NOT_USABLE:
        from dataclasses import replace

        for name, e in estimates.items():
            if e.status in ("identified", "weak"):
                estimates[name] = replace(e, status="rejected", reason="the fit failed its checks")
    return IdentificationResult(
        estimates=estimates,
        robot=robot,
        assumptions=notes,
        logs=list(logs),
        noise=noise,
        least_squares={p: raw["ls_values"][p] for p in raw["ls_values"]},
        identifiability=identifiability,
        seconds=raw["time_ls"] + raw["time_oe"],
        simulations=raw["n_eval"],
        options=options,
        _raw=raw,
        status=status,
        message=message,
        checks=tuple(checks),
    )


def _torque_unit(
    known: dict, log0: ExperimentLog, measured: bool, failure: diagnosis.Finding
) -> diagnosis.Check | None:
    """Find the common torque units that make the estimates a plausible rigid body.

    A unit (mN m, N cm, ...) qualifies when, converted to N m, it turns the estimates
    into a rigid body of plausible mass and size: every base parameter scales with the
    torque's unit, the measured r, b, g and masses do not.
    """
    found = []
    for unit, factor in diagnosis.TORQUE_UNITS.items():
        scaled = {p: v * factor for p, v in known.items()}
        try:
            robot, _ = realize(scaled, r=log0.r, b=log0.b, g=log0.g, mb=log0.mb, mw=log0.mw)
        except ParameterError:
            continue
        if all(c.passed for c in diagnosis.plausibility_checks(robot, masses_measured=measured)):
            density = diagnosis.PLAUSIBLE["density"].value(robot)
            found.append((abs(math.log(density / diagnosis.TYPICAL_DENSITY)), unit, factor))
    if not found:
        return None
    found.sort()
    units = " or ".join(unit for _, unit, _ in found)
    _, unit, factor = found[0]
    seen = (
        f"{failure.seen}, while read as {unit} ({factor:g} N m) the torque makes the "
        "estimates a rigid body of plausible mass and size"
    )
    finding = diagnosis.Finding("torque_unit", "fit", seen, f"the torque is likely in {units}")
    return diagnosis.Check("torque unit", seen, "N m", finding)


def _identifiability(raw, estimates, r, g, logs) -> list[str]:
    lines = [
        "Structural (any log): the model (1)-(4) sees the robot only through m11, m12, m22, "
        "m33, Ibl, Gb, Dw, Db. Separately it cannot see mb from l, Ixx from Izz (only "
        "Ibl = Ixx - Izz + mb l^2 enters), nor Iwd, Izz, Iwa, mw inside "
        "m33 = 2 Iwd + 2 b^2/r^2 (Iwa + mw r^2) + Izz. m12 = mb l r and Gb = mb g l share "
        f"mb l, so the fit estimates mb l and m12 / Gb = r / g = {r / g:.6g} s^2 holds "
        "exactly.",
    ]
    kinds = sorted({lg.experiment for lg in logs})
    lines.append(f"Experiments fitted: {', '.join(kinds)}.")
    for prep in raw["preps"]:
        if prep.dropped:
            times = ", ".join(f"{t:.2f}" for t in sorted(prep.dropped))
            lines.append(
                f"Left out {len(prep.dropped)} segment(s) of {prep.log.name} starting at t = "
                f"{times} s: no initial state lets the model follow them (residuals over "
                f"{_fit.OUTLIER_RATIO:g}x the median segment's), i.e. a torque the log does "
                "not have (a push, a bump, a cable)."
            )
    for name, e in estimates.items():
        if e.status == "placeholder":
            lines.append(
                f"{name}: NOT identifiable from these logs ({e.reason}); the value "
                f"{e.value:.4g} is a placeholder of the realisation."
            )
        elif e.status == "weak":
            lines.append(
                f"{name}: weakly identified, 95% interval +-{100 * e.relative_halfwidth:.0f}%"
                f" ({e.source})."
            )
    if "Ibl" in estimates and all(lg.experiment == "balance" for lg in logs):
        lines.append(
            "Ibl enters only through sin^2(theta) and sin(theta) cos(theta) alpha'^2 terms, "
            "so a log near upright sees it weakly: the interval above is what this log "
            "supports (it narrows with more tilt and yaw-rate excitation). The spin and "
            "swing tests do not see Ibl at all; see docs/identification.md."
        )
    info = raw.get("information")
    finite = info is not None and np.all(np.isfinite(info)) and np.all(np.diag(info) > 0)
    if finite and len(raw["free"]) > 1:
        w, v = np.linalg.eigh(info / np.sqrt(np.outer(np.diag(info), np.diag(info))))
        worst = v[:, 0]
        order = np.argsort(-np.abs(worst))
        combo = " ".join(
            f"{worst[i]:+.2f} {'mb l' if raw['free'][i] == 'mbl' else raw['free'][i]}"
            for i in order[:3]
            if abs(worst[i]) > 0.1
        )
        lines.append(
            f"Conditioning: the normalised information matrix has condition number "
            f"{w[-1] / max(w[0], 1e-300):.3g}; its least determined direction (relative "
            f"changes) is {combo}."
        )
    return lines


# --------------------------------------------------------------------------------------
# Validation on a log that was not fitted


@dataclass(frozen=True, eq=False)
class Validation:
    """Model outputs against a log the fit did not use.

    The parameters are those of the fit; only each segment's initial state is estimated
    from the validation log (the unstable open-loop model cannot be run over a whole log),
    so ``simulated`` is the model's prediction over each ``segment_duration`` from there.
    ``rms`` per channel (SI units), for the identified model and, when given, a reference.
    ``status`` is "passed" or "failed": each channel's RMS error against the fit's own
    residual on that channel (``checks``); ``message`` names the likely cause of a failure.
    """

    log: ExperimentLog
    time: np.ndarray
    measured: np.ndarray
    simulated: np.ndarray
    reference: np.ndarray | None
    channels: tuple[str, ...]
    rms: dict[str, float]
    rms_reference: dict[str, float]
    segment_length: int = 1
    status: str = "passed"
    message: str = ""
    checks: tuple[diagnosis.Check, ...] = ()

    @property
    def passed(self) -> bool:
        """Whether every check of the validation passed (``status`` is "passed")."""
        return self.status == "passed"


def _model_values(params: RobotParams | dict) -> dict[str, float]:
    if isinstance(params, RobotParams):
        return {
            "m11": params.m11,
            "mbl": params.mb * params.l,
            "m22": params.m22,
            "m33": params.m33,
            "Ibl": params.Ibl,
            "Dw": params.Dw,
            "Db": params.Db,
            "Iwa": params.Iwa,
        }
    return dict(params)


def _predict(log: ExperimentLog, values: dict, options):
    """(rows, predicted, measured, prepared log) of the segment predictions of ``log``."""
    prep = _fit.prepare(log, options)
    needed = [p for p in _fit.SEEN_BY[prep.kind] if not math.isfinite(values.get(p, math.nan))]
    if needed:
        raise LogError(
            f"log {log.name!r}: the result has no {', '.join(needed)} to predict a "
            f"{prep.kind} log; validate on a log of an experiment that was fitted"
        )
    try:
        problem, xp, Xs, cost, *_ = _refine.output_error([prep], [], values, {}, None, options)
    except np.linalg.LinAlgError as exc:
        seen = f"the prediction failed numerically ({exc})"
        raise LogError(diagnosis.Finding("numerical", f"log {log.name!r}", seen).message) from None
    values = problem.values(xp)
    pred = problem.outputs(0, values, Xs[0])
    rows = _refine.segment_rows(prep)
    return rows, pred[rows], prep.y[rows], prep


def validate(
    result: IdentificationResult, log, *, reference: RobotParams | None = None
) -> Validation:
    """Predict ``log`` (not used in the fit) with the identified model.

    Optionally also with a ``reference`` robot (e.g. the nominal model before
    identification).

    The validation checks itself: each channel's RMS error must stay within
    :data:`~mwip.identify._diagnosis.VALIDATION_RATIO` times the fit's residual on the
    same channel (or, for an experiment that was not fitted, the log's own noise level);
    otherwise ``status`` is "failed" and ``message`` names the likely cause.

    Raises
    ------
    LogError
        The log is bad, comes from a robot with other ``[measured]`` values, or the
        result cannot predict it (not usable, or the experiment was not fitted).
    """
    log = _as_log(log)
    if not result.usable:
        raise LogError(f"nothing to validate: the fit is not usable ({result.message})")
    _refine.check_same_robot([*result.logs, log])
    values = {**result._raw["values"]}
    if result.robot is not None:
        values.setdefault("Iwa", result.robot.Iwa)
    rows, sim, meas, prep = _predict(log, values, result.options)
    ref = None
    if reference is not None:
        _, ref, _, _ = _predict(log, _model_values(reference), result.options)
    channels = _fit.CHANNELS[log.experiment]
    rms = {
        c: float(np.sqrt(np.mean((meas[:, i] - sim[:, i]) ** 2))) for i, c in enumerate(channels)
    }
    rms_ref: dict[str, float] = (
        {}
        if ref is None
        else {
            c: float(np.sqrt(np.mean((meas[:, i] - ref[:, i]) ** 2)))
            for i, c in enumerate(channels)
        }
    )
    fitted = next(
        (result.noise[lg.name] for lg in result.logs if lg.experiment == log.experiment), None
    )
    level = {
        c: fitted[c] if fitted is not None else float(prep.noise[i]) for i, c in enumerate(channels)
    }
    checks = diagnosis.validation_checks(f"validation log {log.name!r}", rms, level)
    failure = diagnosis.first_failure(checks)
    status, message = ("passed", "validated") if failure is None else ("failed", failure.message)
    length = int(round(result.options.segment_duration / log.sampling_period / 4)) * 4
    return Validation(
        log,
        log.time[rows],
        meas,
        sim,
        ref,
        channels,
        rms,
        rms_ref,
        max(length, 4),
        status,
        message,
        tuple(checks),
    )

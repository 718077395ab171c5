"""The checks of an identification and the likely cause of each failure.

Every check of :mod:`mwip.identify` (of a log before the fit, of the fit's own result,
of a validation) is one :class:`Check`: a quantity found in the data against a limit. A
failed check carries a :class:`Finding` whose ``symptom`` keys :data:`CAUSES`, the table
of what is likely wrong and what to look at, so that a message reads as a fix
("encoder_cpr is likely 1024 (logged 4096)") rather than a numerical error. The limits
live in three tables:

- :data:`MEASURED`: plausible ranges of what a log's TOML declares (``[measured]``);
- :data:`PLAUSIBLE`: plausible ranges of the identified robot's physical quantities,
  each with its reason;
- the thresholds below (residual and validation error against the noise level, the gain
  of a unit or setting correction, the torque limit, the tilt range).

A log that fails a check before the fit is refused (:class:`~mwip.errors.LogError`);
a fit or a validation that fails one is returned with a status that says so
(``docs/identification.md``, section 7).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Range",
    "Plausible",
    "Cause",
    "Finding",
    "Check",
    "MEASURED",
    "PLAUSIBLE",
    "CAUSES",
    "RESIDUAL_RATIO",
    "VALIDATION_RATIO",
    "CORRECTION_GAIN",
    "CORRECTION_MIN",
    "ENCODER_SCALES",
    "RADIUS_SCALES",
    "DEGREE",
    "TORQUE_UNITS",
    "TYPICAL_DENSITY",
    "TORQUE_SCALE_SYMPTOMS",
    "EXCITED_TILT",
    "first_failure",
    "torque_finding",
    "tilt_findings",
    "still_body_finding",
    "swing_encoder_finding",
    "correction_check",
    "residual_checks",
    "plausibility_checks",
    "validation_checks",
]

#: A channel whose fit residual exceeds this many times the log's own noise level (the
#: noise found before the fit: the fourth-difference estimate, the encoder quantisation)
#: is not described by the model. Good logs give 0.25-1.01 (the identify study's 40
#: logs, the tests); a real robot's backlash and Coulomb friction add a few times the
#: quantisation, not ten.
RESIDUAL_RATIO = 10.0
#: A validation whose RMS error exceeds this many times the fit's own residual on the
#: same channel does not carry over to the validation log. A log of the same robot
#: gives about 1.0; the same robot with twice the body mass 4.6-8.4.
VALIDATION_RATIO = 3.0
#: A unit or setting correction (encoder_cpr x2, r / 10, degrees, ...) that leaves at
#: most 1/CORRECTION_GAIN of the unexplained torque of the log as declared, and explains
#: at least CORRECTION_MIN more of it, is the likely error. The right correction gains
#: 10-200x and 0.4-9 % on the tests' logs. On correct logs the as-declared fit leaves
#: 0.04-0.15 % unexplained (filtering and sampling), and a wrong correction may shave a
#: few hundredths of a per cent off that (at most 2.5x on the 20 robots of
#: benchmarks/identify_study.py), never 0.2 %.
CORRECTION_GAIN = 5.0
CORRECTION_MIN = 0.002
#: Encoder angle scales tried (quadrature decoded x1 / x2 / x4 mixed up).
ENCODER_SCALES = (0.25, 0.5, 2.0, 4.0)
#: Wheel radius scales tried (diameter for radius; cm for mm, mm for cm).
RADIUS_SCALES = (0.1, 0.5, 2.0, 10.0)
DEGREE = math.pi / 180.0
#: Torque units met in motor and servo data sheets, in N m: a log in one of them scales
#: every identified base parameter by the same factor.
TORQUE_UNITS = {"mN m": 1e-3, "N cm": 1e-2, "oz in": 7.0615518e-3, "kgf cm": 0.0980665}
#: Density of the reference robot in the cube of its track (kg/m^3): the most likely of
#: several plausible torque units is the one whose robot comes closest to it.
TYPICAL_DENSITY = 309.0
#: Failed checks that a torque in another unit than N m explains.
TORQUE_SCALE_SYMPTOMS = ("mass_high", "mass_low", "wheel_inertia", "geometry", "not_rigid_body")
#: A torque above this many times the logged torque_limit cannot have been applied.
TORQUE_OVER_LIMIT = 1.5
#: A balancing robot stays within +-90 deg; a hanging or upside-down body within this of pi.
HANGING_WITHIN = 0.6  # rad
#: Below this the pitch rate is "still" (low-passed RMS, rad/s) for the tilt/gyro checks.
STILL_RATE = 0.02
#: The low-passed signals must move by this many times the noise in the filter's band
#: before their ratios are trusted.
MOTION_OVER_NOISE = 5.0
#: A balance log whose tilt RMS is below this many times its noise level barely moved:
#: the excitation is too small (the identification excitation gives about 12).
EXCITED_TILT = 5.0
#: d(tilt)/dt against the gyro (and the encoder angle against the gyro in a swing test):
#: a ratio outside this range is a unit, sign or resolution error.
RATE_RATIO = (0.5, 2.0)


@dataclass(frozen=True)
class Range:
    """A plausible interval ``[lo, hi]`` (``lo`` None: no lower bound) with its reason."""

    lo: float | None
    hi: float
    unit: str
    reason: str

    def contains(self, value: float) -> bool:
        return math.isfinite(value) and (self.lo is None or value >= self.lo) and value <= self.hi

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.lo is None:
            return f"<= {self.hi:g}{unit}"
        return f"[{self.lo:g}, {self.hi:g}]{unit}"


#: What a log's ``[measured]`` table may declare: the plausible ranges of
#: :class:`~mwip.RobotParams` (``mwip.plant.params``), so that every robot the simulator
#: accepts can write and read a log, and every log declares a robot that can be built.
_ROBOT = "the range of RobotParams, a palm-sized toy to a ride-on vehicle"
MEASURED = {
    "r": Range(1e-4, 10.0, "m", f"the wheel RADIUS; {_ROBOT}"),
    "b": Range(1e-4, 10.0, "m", f"HALF the track width; {_ROBOT}"),
    "g": Range(1e-3, 100.0, "m/s^2", f"{_ROBOT}, up to about 10 g"),
    "mb": Range(1e-4, 1e4, "kg", f"the body; {_ROBOT}"),
    "mw": Range(1e-4, 1e4, "kg", f"ONE wheel; {_ROBOT}"),
}


@dataclass(frozen=True)
class Plausible:
    """A physical quantity of the identified robot and its plausible range.

    ``low`` and ``high`` are the symptom keys (:data:`CAUSES`) of a value below and above
    the range.
    """

    label: str
    range: Range
    value: Callable
    low: str
    high: str
    needs_masses: bool = False


#: The identified robot's physical quantities and their plausible ranges. The base
#: parameters scale with the unit of the logged torque (every one of them by the same
#: factor), so the masses are what a torque in mN m shows in: the density is the mass
#: in the cube spanned by the track (2 b), which the robot cannot be much lighter or
#: denser than.
PLAUSIBLE = {
    "mass": Plausible(
        "total mass mb + 2 mw",
        Range(0.01, 1000.0, "kg", "a palm-sized toy to a ride-on vehicle with its rider"),
        lambda p: p.mb + 2.0 * p.mw,
        "mass_low",
        "mass_high",
    ),
    "density": Plausible(
        "mass in the cube of the track, (mb + 2 mw) / (2 b)^3",
        Range(
            2.0,
            2e4,
            "kg/m^3",
            "heavier than the air in that cube (1.2 kg/m^3), lighter than solid lead or "
            "tungsten (11,300-19,300 kg/m^3); the reference robot has 309",
        ),
        lambda p: (p.mb + 2.0 * p.mw) / (2.0 * p.b) ** 3,
        "mass_low",
        "mass_high",
    ),
    "height": Plausible(
        "centre-of-mass height in track widths, l / (2 b)",
        Range(None, 25.0, "", "a body at most 25 times as tall as its track is wide"),
        lambda p: p.l / (2.0 * p.b),
        "geometry",
        "geometry",
    ),
    "wheel": Plausible(
        "wheel inertia in mw r^2, Iwa / (mw r^2), with the measured masses",
        Range(
            None,
            500.0,
            "",
            "a wheel alone is at most 1 (a ring); the rotors through the gearbox, "
            "J_m N^2, add up to a few hundred times that at high gear ratios",
        ),
        lambda p: p.Iwa / (p.mw * p.r**2),
        "wheel_inertia",
        "wheel_inertia",
        needs_masses=True,
    ),
}


@dataclass(frozen=True)
class Cause:
    """What a symptom most likely means, and what to do about it.

    ``what`` names the likely mistake (units, experiment type, encoder resolution, ...),
    ``fix`` what to check or change.
    """

    what: str
    fix: str


#: Likely cause per symptom, most specific first: a result with several failed checks
#: reports the first of them in this order. ``what`` names the kind of mistake (units,
#: experiment type, encoder resolution, wheel radius, ...), ``fix`` what to check.
CAUSES = {
    # A log, before the fit
    "torque_above_limit": Cause(
        "units, the torque not in N m",
        "log the torque APPLIED to each wheel in N m, not mN m or N cm, and not the command "
        "before the drive's limit",
    ),
    "tilt_in_degrees": Cause("units, tilt in degrees", "log the tilt in rad, the gyro in rad/s"),
    "gyro_in_degrees": Cause("units, gyro in deg/s", "log the gyro in rad/s, the tilt in rad"),
    "tilt_gyro_sign": Cause(
        "sign convention", "tilt and gyro share one sign: forward lean > 0, its rate > 0"
    ),
    "tilt_gyro_mismatch": Cause(
        "units or the tilt estimate",
        "tilt in rad must be the pitch angle whose rate the gyro reads in rad/s",
    ),
    "tilt_out_of_range": Cause(
        "units, tilt and gyro in degrees",
        "a balancing robot stays within 1.57 rad (90 deg) of upright: log rad and rad/s, "
        "and cut a log that holds a fall before the fall",
    ),
    "hanging_in_balance": Cause(
        "experiment type, a swing or spin test",
        'a body that hangs or is upside down (tilt near pi) needs experiment = "swing" or '
        '"spin" in the TOML',
    ),
    "body_moves_in_spin": Cause(
        "experiment type, a balance or swing log",
        "a spin test holds the body still, wheels up: a moving body needs experiment = "
        '"balance" or "swing" in the TOML',
    ),
    "upright_in_swing": Cause(
        "experiment type, a balance log",
        "a swing test hangs the body below the axle, tilt near pi: an upright robot needs "
        'experiment = "balance" in the TOML',
    ),
    "swing_encoder_scale": Cause(
        "encoder resolution",
        "encoder_cpr counts per WHEEL revolution relative to the body, after quadrature "
        "decoding and the gearbox",
    ),
    # The fit
    "encoder_scale": Cause(
        "encoder resolution",
        "encoder_cpr counts per WHEEL revolution relative to the body, after quadrature "
        "decoding and the gearbox",
    ),
    "radius_scale": Cause("wheel radius", "[measured] r is the wheel RADIUS in m"),
    "degrees": Cause("units, tilt and gyro in degrees", "log the tilt in rad, the gyro in rad/s"),
    "torque_unit": Cause(
        "units, the torque not in N m",
        "log the torque at the wheels in N m (every identified inertia scales with its unit)",
    ),
    "mass_high": Cause(
        "units, the torque in mN m or N cm",
        "every identified inertia, and so every mass, scales with the torque's unit: log "
        "the torque in N m",
    ),
    "mass_low": Cause(
        "units, the torque in a unit larger than N m or before the gearbox",
        "log the torque at the wheels in N m",
    ),
    "wheel_inertia": Cause(
        "measured masses or the torque's unit",
        "[measured] mw is ONE wheel and mb the body, in kg; a torque in mN m makes every "
        "inertia 1000 times too large",
    ),
    "geometry": Cause(
        "wheel radius or track width",
        "[measured] r is the wheel RADIUS and b HALF the track width, both in m",
    ),
    "not_rigid_body": Cause(
        "measured masses or dimensions, or units",
        "check [measured] mb, mw of ONE wheel, the RADIUS r, HALF the track b, and the "
        "torque in N m",
    ),
    "balance_unseen": Cause(
        "too little excitation",
        "a log of the controller alone shows little more than the sensor noise: add the "
        "excitation of docs/identification.md, or check units, encoder_cpr and r",
    ),
    "balance_mismatch": Cause(
        "a log that does not follow the model",
        "the log moves enough, yet the balance equations do not fit it: check experiment, "
        "the units N m, rad and rad/s, encoder_cpr, r and b",
    ),
    "residual_high": Cause(
        "experiment type, units or an unlogged torque",
        "check experiment, the units, encoder_cpr, and that nothing pushed, pulled or "
        "tilted the robot",
    ),
    "numerical": Cause(
        "a log that does not follow the model",
        "check experiment, the units N m, rad and rad/s, encoder_cpr, r and b",
    ),
    # A validation
    "validation_error": Cause(
        "a different robot or setting",
        "the validation log must come from the same robot, payload, sensors and units as "
        "the fitted logs",
    ),
}


@dataclass(frozen=True)
class Finding:
    """A failed check.

    ``seen`` says what was found (with numbers) in ``where`` (a log's name, or "fit"),
    ``likely`` (optional) the specific value the data point to.
    """

    symptom: str
    where: str
    seen: str
    likely: str = ""

    @property
    def cause(self) -> Cause:
        return CAUSES[self.symptom]

    @property
    def message(self) -> str:
        """One line: what was seen, the likely cause, what to check."""
        likely = f", {self.likely}" if self.likely else ""
        cause = self.cause
        return f"{self.where}: {self.seen}; likely cause: {cause.what}{likely}; {cause.fix}"


@dataclass(frozen=True)
class Check:
    """One check: what was ``found`` against the ``limit``; ``finding`` when it failed."""

    name: str
    found: str
    limit: str
    finding: Finding | None = None

    @property
    def passed(self) -> bool:
        """Whether the check passed (it has no finding)."""
        return self.finding is None


def first_failure(checks) -> Finding | None:
    """Return the failed check whose cause is the most specific (the order of :data:`CAUSES`)."""
    order = list(CAUSES)
    failed = [c.finding for c in checks if c.finding is not None]
    return min(failed, key=lambda f: order.index(f.symptom)) if failed else None


# --------------------------------------------------------------------------------------
# A log, before the fit (the caller raises the finding as a LogError)


def torque_finding(where: str, torque: np.ndarray, limit: float) -> Finding | None:
    """Find a torque far above the logged limit, which no drive applied: a unit error."""
    peak = float(np.max(np.abs(torque))) if torque.size else 0.0
    if math.isfinite(limit) and peak > TORQUE_OVER_LIMIT * limit:
        return Finding(
            "torque_above_limit",
            where,
            f"the torque reaches {peak:.4g} N m, {peak / limit:.3g} times the logged "
            f"torque_limit = {limit:g} N m, which no drive applied",
        )
    return None


def _moving(rate: np.ndarray, noise_in_band: float) -> bool:
    motion = float(np.sqrt(np.mean((rate - np.mean(rate)) ** 2)))
    return motion > max(STILL_RATE, MOTION_OVER_NOISE * noise_in_band)


def _ratio(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares k in x = k y (means removed)."""
    x = x - np.mean(x)
    y = y - np.mean(y)
    yy = float(np.dot(y, y))
    return float(np.dot(x, y) / yy) if yy > 0 else math.nan


def tilt_findings(
    where: str,
    experiment: str,
    tilt: np.ndarray,
    tilt_rate: np.ndarray,
    gyro: np.ndarray,
    gyro_noise_in_band: float,
) -> Finding | None:
    """Check the tilt column against the experiment and against the gyro.

    ``tilt`` is the raw column (rad), ``tilt_rate`` the derivative of its low-passed
    version and ``gyro`` the low-passed gyro (rad/s); ``gyro_noise_in_band`` the gyro's
    noise in the filter's band.
    """
    mean = float(np.mean(tilt))
    hanging = abs(abs(mean) - math.pi) < HANGING_WITHIN
    if experiment == "balance" and hanging:
        return Finding(
            "hanging_in_balance", where, f"a balance log whose tilt stays near {mean:.3g} rad"
        )
    if experiment == "swing" and abs(mean) < 0.5 * math.pi:
        return Finding(
            "upright_in_swing", where, f"a swing log whose tilt stays near {mean:.3g} rad"
        )
    k = _ratio(tilt_rate, gyro) if _moving(gyro, gyro_noise_in_band) else 1.0
    if not RATE_RATIO[0] <= k <= RATE_RATIO[1]:
        seen = f"d(tilt)/dt is {k:.4g} times the gyro (1 expected)"
        if abs(k * DEGREE - 1.0) < 0.25:
            return Finding("tilt_in_degrees", where, seen)
        if abs(k / DEGREE - 1.0) < 0.25:
            return Finding("gyro_in_degrees", where, seen)
        if -RATE_RATIO[1] <= k <= -RATE_RATIO[0]:
            return Finding("tilt_gyro_sign", where, seen)
        return Finding("tilt_gyro_mismatch", where, seen)
    peak = float(np.max(np.abs(tilt)))
    if experiment == "balance" and peak > 0.5 * math.pi:
        return Finding(
            "tilt_out_of_range",
            where,
            f"the tilt of a balancing robot reaches {peak:.4g} rad ({math.degrees(peak):.0f} deg)",
        )
    return None


def still_body_finding(where: str, gyro: np.ndarray, gyro_noise_in_band: float) -> Finding | None:
    """Find a body that moves in a spin test, which holds the body.

    A low-passed pitch rate (``gyro``, rad/s) above the noise is a body that moves: a
    balance or swing log declared as a spin test.
    """
    if not _moving(gyro, gyro_noise_in_band):
        return None
    rms = float(np.sqrt(np.mean((gyro - np.mean(gyro)) ** 2)))
    return Finding(
        "body_moves_in_spin",
        where,
        f"a spin log whose body turns at {rms:.3g} rad/s RMS (a held body: below "
        f"{STILL_RATE:g} rad/s)",
    )


def swing_encoder_finding(
    where: str,
    angle_rate: np.ndarray,
    gyro: np.ndarray,
    gyro_noise_in_band: float,
    encoder_cpr: int,
) -> Finding | None:
    """Check the swing angle the encoders read against the gyro.

    With the wheels held, the encoders read the swing angle: its rate must be the gyro's
    (``angle_rate`` from the encoders, ``gyro`` low-passed, rad/s).
    """
    if not _moving(gyro, gyro_noise_in_band):
        return None
    k = _ratio(angle_rate, gyro)
    if RATE_RATIO[0] <= k <= RATE_RATIO[1]:
        return None
    likely = ""
    if math.isfinite(k) and k != 0:
        # A quadrature factor or gear ratio of 2^n is the usual mistake: snap to it.
        n = round(math.log2(abs(k)))
        scale = 2.0**n if abs(abs(k) / 2.0**n - 1.0) < 0.1 else abs(k)
        likely = f"encoder_cpr is likely {scale * encoder_cpr:.6g} (logged {encoder_cpr})"
        likely += ", counting the other way" if k < 0 else ""
    return Finding(
        "swing_encoder_scale",
        where,
        f"the swing angle from the encoders turns {k:.4g} times as fast as the gyro reads",
        likely,
    )


# --------------------------------------------------------------------------------------
# The fit


def correction_check(
    where: str, unexplained: dict[str, float], implied: dict[str, tuple[str, str]]
) -> Check:
    """Compare the least-squares fit of the log as declared with the fit after each correction.

    The corrections are of a unit or a setting: ``unexplained`` maps "as logged" and each
    correction (its symptom key and a label, ``"encoder_scale:x4"``) to the fraction of
    the torque the equations leave unexplained; ``implied`` each correction's setting and
    what the log declares instead (``("encoder_cpr = 1024", "not 4096")``).
    """
    base = unexplained["as logged"]
    others = {k: v for k, v in unexplained.items() if k != "as logged" and math.isfinite(v)}
    best = min(others, key=lambda k: others[k]) if others else None
    found = f"{100 * base:.3g}% of the torque unexplained"
    if best is not None:
        found += f"; best correction, {implied[best][0]}: {100 * others[best]:.3g}%"
    limit = (
        f"no correction explains it {CORRECTION_GAIN:g}x better and {100 * CORRECTION_MIN:g}% more"
    )
    finding = None
    if (
        best is not None
        and base > CORRECTION_GAIN * others[best]
        and base - others[best] > CORRECTION_MIN
    ):
        setting, instead = implied[best]
        finding = Finding(
            best.split(":")[0],
            where,
            f"the equations of motion leave {100 * base:.3g}% of the torque unexplained, "
            f"{base / max(others[best], 1e-300):.3g} times more than with {setting}",
            f"{setting}, {instead}" if instead else setting,
        )
    return Check(f"model consistency ({where})", found, limit, finding)


def residual_checks(where: str, channels, noise, residual) -> list[Check]:
    """Check each channel's fit residual against the log's own noise level.

    ``residual`` is the residual RMS per channel, ``noise`` the noise level found before
    the fit (same units).
    """
    checks = []
    for channel, s0, s in zip(channels, noise, residual, strict=True):
        ratio = float(s / s0) if s0 > 0 else math.inf
        finding = None
        if not ratio <= RESIDUAL_RATIO:
            finding = Finding(
                "residual_high",
                where,
                f"the fit misses {channel} by {s:.3g} RMS, {ratio:.3g} times the log's "
                f"noise level {s0:.3g}",
            )
        checks.append(
            Check(
                f"residual, {channel} ({where})",
                f"{s:.3g} = {ratio:.3g}x the noise {s0:.3g}",
                f"<= {RESIDUAL_RATIO:g}x",
                finding,
            )
        )
    return checks


def plausibility_checks(robot, *, masses_measured: bool) -> list[Check]:
    """Check the identified robot's physical quantities against :data:`PLAUSIBLE`."""
    checks = []
    for name, q in PLAUSIBLE.items():
        if q.needs_masses and not masses_measured:
            continue
        value = float(q.value(robot))
        finding = None
        if not q.range.contains(value):
            low = q.range.lo is not None and value < q.range.lo
            finding = Finding(
                q.low if low else q.high,
                "fit",
                f"the identified robot has {q.label} = {value:.4g} {q.range.unit}".rstrip()
                + f", outside the plausible {q.range.text()} ({q.range.reason})",
            )
        checks.append(
            Check(
                f"plausible {name}: {q.label}",
                f"{value:.4g} {q.range.unit}".rstrip(),
                q.range.text(),
                finding,
            )
        )
    return checks


# --------------------------------------------------------------------------------------
# A validation


def validation_checks(
    where: str, rms: dict[str, float], reference: dict[str, float]
) -> list[Check]:
    """Check each channel's validation RMS error against the fit's own residual.

    ``reference`` is the fit's residual on that channel (same units as ``rms``).
    """
    checks = []
    for channel, value in rms.items():
        ref = reference[channel]
        ratio = value / ref if ref > 0 else math.inf
        finding = None
        if not ratio <= VALIDATION_RATIO:
            finding = Finding(
                "validation_error",
                where,
                f"the identified model predicts {channel} with {value:.3g} RMS error, "
                f"{ratio:.3g} times its residual on the fitted logs ({ref:.3g})",
            )
        checks.append(
            Check(
                f"validation, {channel} ({where})",
                f"{value:.3g} = {ratio:.3g}x the fit's residual {ref:.3g}",
                f"<= {VALIDATION_RATIO:g}x",
                finding,
            )
        )
    return checks

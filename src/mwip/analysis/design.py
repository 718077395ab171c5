"""Design verdicts for a robot, a protocol and gains: what passes, what fails, what to change.

:func:`design_report` checks, on the scenario's nominal robot (the controllers' model) and
its true robot (the plant):

``theorem1_gamma``
    Theorem 1's gamma = min(a1..a6) of (35)-(36) (:func:`mwip.control.stability_margins`,
    a6 corrected) for the DSC and DSCNDO gains; must be > 0.
``lemma1_beta``
    Lemma 1's guaranteed rate beta of the NDO for X^-1 (:func:`mwip.control.ndo_rate`, the
    smallest diagonal entry of X^-1) at the assumed bound on ``|theta'|``; must be > 0.
``ndo_rate_vs_Ts``
    The fastest observer rate (:func:`mwip.control.observer_rates`) times Ts; must be at
    most :data:`RATE_TS_MAX`.
``dsc_rates_vs_Ts``
    The DSC's continuous-time rates (k11..k22, 1/T11, 1/T12) times Ts, at most
    :data:`RATE_TS_MAX`: a rule of thumb for a design that the sampled loop still follows.
``sampled_loop``
    The spectral radius of the linearised sampled-data loop of every controller
    (:func:`sampled_loop_radius`): the Jacobian, by central differences, of one sample of
    the simulator's own compiled loop (sensors with differenced encoders, the controller
    with its memory, the zero-order hold, the actuation delay, RK4) about the upright
    rest on flat ground; < 1 is stable. The modes at exactly 1 (wheel angle, position,
    a yaw angle the controller does not feed back, memory entries it does not use) are
    left out and counted. For the LQR this
    reproduces :func:`mwip.control.sampled_loop_eigenvalues` (a test checks it).
``torque_headroom``
    Each controller run under the protocol on the true robot: the largest ``|torque|`` during
    each push and the 0.5 s after it, against the torque limit; the run must not fall
    and stay below the limit.

:func:`suggest_gains` returns gains that pass the gain conditions (the paper's gains where
they do, else the smallest changes with a 10 % margin: k11 > rho, k12 > 1, k21 > (k11 +
rho)/2, k22 > (k12 + 1)/2, 1/T11 > (3 k11 + rho)/2, 1/T12 > (3 k12 + 1)/2, and X^-1 for a
target beta), or says why none exist at this Ts; and, where the designed LQR's sampled loop
is unstable, the first LQR weights of :data:`LQR_CANDIDATES` whose loop is stable.
:func:`round_gains` rounds what it changed to :data:`WRITE_DIGITS` significant digits (more
where fewer would break a condition), and :func:`unfixable` says, for each check that gains
cannot pass, why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from decimal import ROUND_CEILING, ROUND_HALF_EVEN, Decimal
from typing import Any

import numpy as np

from mwip._validate import real_number
from mwip.analysis.linearise import sampled_loop_radius
from mwip.control import DSCGains, ndo_gain, ndo_rate, observer_rates, stability_margins
from mwip.control.catalog import CONTROLLERS
from mwip.control.dsc import theorem1_rho
from mwip.control.gains import DSC_KEYS, ControllerGains, DSCSettings, LQRSettings
from mwip.errors import ParameterError
from mwip.plant.cases import Case, custom_case
from mwip.plant.params import RobotParams
from mwip.sim.protocol import Protocol, make_controller

__all__ = ["Check", "DesignReport", "design_report", "suggest_gains", "round_gains",
           "unfixable", "check_options", "tracking_report", "RATE_TS_MAX", "WRITE_DIGITS",
           "LQR_CANDIDATES", "DESIGNED"]  # fmt: skip

#: The controllers whose gains ``mwip design`` checks, suggests and writes: the paper's DSC
#: and DSCNDO and the designed LQR (its sampled-loop checks linearise their compiled laws;
#: the classic controllers have their own design rules, docs/controllers/).
DESIGNED = ("dsc", "dscndo", "lqr")

#: Largest rate x Ts accepted for a continuous-time design rate (DSC gains, NDO).
RATE_TS_MAX = 0.5
_MARGIN = 1.1
#: Significant digits the changed gains are written with (more where fewer break a check).
WRITE_DIGITS = 3
#: The designed LQR's weights tried, in order, when its sampled loop is unstable: the
#: default (Q = 5 I4, R = 25 I2), then a costlier torque (R x 4, 16, ...), which slows it.
LQR_CANDIDATES = tuple(((5.0,) * 4, (25.0 * 4.0**i,) * 2) for i in range(6))
_AFTER_PUSH = 0.5  # s after a push still counted as its response


@dataclass(frozen=True)
class Check:
    """One condition of the design checks.

    ``value`` against ``limit`` (text), ``passed``, and ``advice`` (what to change; empty
    when it passes).
    """

    name: str
    controller: str
    passed: bool
    value: float
    limit: str
    detail: str
    advice: str = ""

    def line(self) -> str:
        """Return the check as one report line (two with advice): PASS/FAIL, name, detail."""
        mark = "PASS" if self.passed else "FAIL"
        who = f" [{self.controller}]" if self.controller else ""
        text = f"{mark} {self.name}{who}: {self.detail} (needs {self.limit})"
        return text + (f"\n       -> {self.advice}" if self.advice else "")


@dataclass(frozen=True)
class DesignReport:
    """All checks of :func:`design_report`."""

    robot: str
    sampling_period: float  # s
    checks: tuple[Check, ...]

    @property
    def passed(self) -> bool:
        """Whether every check passes."""
        return all(c.passed for c in self.checks)

    def failures(self) -> tuple[Check, ...]:
        """Return the checks that fail."""
        return tuple(c for c in self.checks if not c.passed)

    def get(self, name: str, controller: str = "") -> Check:
        """Return the check ``name`` of ``controller`` (``""``: a robot check); KeyError if none."""
        for c in self.checks:
            if c.name == name and c.controller == controller:
                return c
        raise KeyError((name, controller))

    def to_text(self) -> str:
        """Return the report as text: a heading, then one line per check."""
        head = (f"Design checks for {self.robot}, Ts = {1e3 * self.sampling_period:g} ms: "
                f"{len(self.failures())} of {len(self.checks)} fail")  # fmt: skip
        return "\n".join([head] + ["  " + c.line() for c in self.checks]) + "\n"


def _dsc_settings(protocol: Protocol, name: str) -> DSCSettings:
    return protocol.controllers.get(name) or DSCSettings()


def _gamma_check(name: str, nominal: RobotParams, s: DSCSettings) -> Check:
    g = s.gains
    m = stability_margins(nominal, g)
    rho = theorem1_rho(nominal)
    need = {
        "a1": f"k11 > rho = {rho:.4g} 1/s",
        "a2": "k12 > 1 1/s",
        "a3": f"k21 > (k11 + rho)/2 = {(g.k11 + rho) / 2:.4g} 1/s",
        "a4": f"k22 > (k12 + 1)/2 = {(g.k12 + 1) / 2:.4g} 1/s",
        "a5": f"T11 < 1/((3 k11 + rho)/2) = {1 / ((3 * g.k11 + rho) / 2):.4g} s",
        "a6": f"T12 < 1/((3 k12 + 1)/2) = {1 / ((3 * g.k12 + 1) / 2):.4g} s",
    }
    bad = [f"a{i}" for i, a in enumerate(m.as_tuple(), start=1) if a <= 0.0]
    detail = "a1..a6 = " + ", ".join(f"{a:.4g}" for a in m.as_tuple()) + f"; gamma = {m.gamma:.4g}"
    advice = "; ".join(f"{a} <= 0: make {need[a]}" for a in bad)
    return Check("theorem1_gamma", name, m.satisfied, m.gamma, "gamma > 0", detail, advice)


def _beta_check(nominal, s: DSCSettings, max_tilt_rate, target_beta) -> Check:
    x = min(s.x_inv)
    beta = ndo_rate(nominal, x, max_tilt_rate)
    need = ndo_gain(nominal, target_beta, max_tilt_rate)
    detail = (f"beta = {beta:.4g} 1/s for X^-1 = {x:.4g} (|theta'| <= {max_tilt_rate:g} "
              "rad/s)")  # fmt: skip
    advice = "" if beta > 0 else (
        f"raise X^-1 to {need:.4g} for beta = {target_beta:g} 1/s (mwip design --write)"
    )  # fmt: skip
    return Check("lemma1_beta", "dscndo", beta > 0.0, beta, "beta > 0", detail, advice)


def _ndo_ts_check(nominal, s: DSCSettings, Ts: float) -> Check:
    fastest = float(np.max(observer_rates(nominal, s.x_inv)))
    v = fastest * Ts
    ok = v <= RATE_TS_MAX
    detail = f"fastest observer rate {fastest:.4g} 1/s x Ts = {v:.3g}"
    advice = "" if ok else (
        f"lower X^-1 by {v / RATE_TS_MAX:.3g}x, or sample faster: Ts <= "
        f"{RATE_TS_MAX / fastest * 1e3:.3g} ms"
    )  # fmt: skip
    return Check("ndo_rate_vs_Ts", "dscndo", ok, v, f"<= {RATE_TS_MAX:g}", detail, advice)


def _dsc_ts_check(name: str, s: DSCSettings, Ts: float) -> Check:
    g = s.gains
    rates = {"k11": g.k11, "k12": g.k12, "k21": g.k21, "k22": g.k22,
             "1/T11": 1 / g.T11, "1/T12": 1 / g.T12}  # fmt: skip
    worst = max(rates, key=lambda n: rates[n])
    v = rates[worst] * Ts
    ok = v <= RATE_TS_MAX
    detail = f"fastest rate {worst} = {rates[worst]:.4g} 1/s x Ts = {v:.3g}"
    advice = "" if ok else (
        f"lower {worst} to {RATE_TS_MAX / Ts:.4g} 1/s or sample faster: Ts <= "
        f"{RATE_TS_MAX / rates[worst] * 1e3:.3g} ms"
    )  # fmt: skip
    return Check("dsc_rates_vs_Ts", name, ok, v, f"<= {RATE_TS_MAX:g}", detail, advice)


def _loop_check(name, controller, plant, protocol) -> Check:
    radius, ones = sampled_loop_radius(controller, plant, protocol)
    ok = radius < 1.0
    detail = f"spectral radius {radius:.4f} ({ones} integrator modes at 1 left out)"
    advice = (
        ""
        if ok
        else ("the sampled loop is unstable about upright: lower the gains or sample faster")
    )
    return Check("sampled_loop", name, ok, radius, "< 1", detail, advice)


def _headroom_check(name, controller, case, protocol, loop_ok: bool = True) -> Check:
    from mwip.sim.loop import simulate

    result = simulate(controller, protocol.scenario(case))
    limit = protocol.torque_limit
    peak = 0.0
    t = result.time[:-1]
    for p in protocol.pushes:
        window = (t >= p.start) & (t <= p.stop + _AFTER_PUSH)
        if np.any(window):
            peak = max(peak, float(np.max(np.abs(result.torque[window]))))
    headroom = 1.0 - peak / limit if math.isfinite(limit) else 1.0
    ok = not result.fell and peak < limit * (1.0 - 1e-9)
    detail = (
        f"peak |torque| {peak:.3g} N m at the pushes, limit {limit:g} N m "
        f"(headroom {100 * headroom:.0f}%)" + ("; the robot fell" if result.fell else "")
    )
    if ok:
        advice = ""
    elif not loop_ok:
        advice = "the sampled loop itself is unstable (sampled_loop); fix that first"
    else:
        advice = (
            "the pushes need more torque than the motors give: a higher torque limit (motor, "
            "gear ratio) or smaller pushes; or accept saturation"
        )
    return Check("torque_headroom", name, ok, headroom, "peak < limit, no fall", detail, advice)


def check_options(
    max_tilt_rate: float,
    target_beta: float,
    names: tuple[str, str] = ("max_tilt_rate", "target_beta"),
) -> tuple[float, float]:
    """Return the options of the checks, checked: the one check of both, for every caller.

    Parameters
    ----------
    max_tilt_rate : float
        Assumed bound on ``|theta'|`` for Lemma 1 (rad/s), >= 0.
    target_beta : float
        The NDO rate (1/s) the advice and the suggested X^-1 aim at, > 0.
    names : (str, str)
        How the caller calls them, for the error (``("--max-tilt-rate", "--beta")``).

    Returns
    -------
    (float, float)
    """
    max_tilt_rate = real_number("", names[0], max_tilt_rate, lo=0.0, unit="rad/s")
    target_beta = real_number("", names[1], target_beta, lo=0.0, lo_open=True, unit="1/s")
    return max_tilt_rate, target_beta


def design_report(
    protocol: Protocol,
    *,
    max_tilt_rate: float = 2.0,
    target_beta: float = 5.0,
    controllers=CONTROLLERS,
    headroom: bool = True,
) -> DesignReport:
    """Run every check of the module docstring for ``protocol``.

    The robot is the protocol's ``[robot]`` (default the reference robot), the gains its
    own (:attr:`mwip.Protocol.controllers`).

    Parameters
    ----------
    protocol : Protocol
        Robot, sampling, limits, pushes and gains.
    max_tilt_rate : float
        Assumed bound on ``|theta'|`` for Lemma 1 (rad/s).
    target_beta : float
        The rate (1/s) the advice on X^-1 aims at.
    controllers : names
        Built-in controllers whose loops and headroom are checked.
    headroom : bool
        Run the torque-headroom simulations (one run per controller).
    """
    max_tilt_rate, target_beta = check_options(max_tilt_rate, target_beta)
    case = protocol.robot or custom_case(RobotParams.reference(), name="reference")
    # The controllers' model as make_controller designs on it: with the protocol's rotor
    # inertia and gear ratio (m12c) under the robot as built.
    nominal, plant, Ts = protocol.as_built(case.nominal), case.plant, protocol.sampling_period
    checks = []
    for name in ("dsc", "dscndo"):
        s = _dsc_settings(protocol, name)
        checks.append(_gamma_check(name, nominal, s))
        checks.append(_dsc_ts_check(name, s, Ts))
    s = _dsc_settings(protocol, "dscndo")
    checks.append(_beta_check(nominal, s, max_tilt_rate, target_beta))
    checks.append(_ndo_ts_check(nominal, s, Ts))
    for name in controllers:
        c = make_controller(name, case, protocol)
        loop = _loop_check(name, c, plant, protocol)
        checks.append(loop)
        if headroom:
            checks.append(_headroom_check(name, c, case, protocol, loop.passed))
    title = "the reference robot" if protocol.robot is None else (
        f"the scenario's robot ({plant.total_mass:g} kg, r = {plant.r:g} m)"
    )  # fmt: skip
    return DesignReport(title, Ts, tuple(checks))


def suggest_gains(
    protocol: Protocol, *, max_tilt_rate: float = 2.0, target_beta: float = 5.0
) -> ControllerGains:
    """Find gains for the protocol's nominal robot that pass the gain conditions.

    The conditions are those of the module docstring; a ParameterError says why no
    gains exist at this Ts. The designed LQR (``lqr``) keeps its settings when its sampled
    loop is stable, else takes the first of :data:`LQR_CANDIDATES` that is (none stable:
    its settings are kept, and :func:`unfixable` says so).

    Parameters
    ----------
    protocol : Protocol
        Robot, sampling and the gains to start from.
    max_tilt_rate : float
        Assumed bound on ``|theta'|`` for Lemma 1 (rad/s).
    target_beta : float
        The NDO rate (1/s) X^-1 is chosen for, where the protocol's is slower.

    Returns
    -------
    ControllerGains
    """
    max_tilt_rate, target_beta = check_options(max_tilt_rate, target_beta)
    case: Case = protocol.robot or custom_case(RobotParams.reference())
    nominal, Ts = protocol.as_built(case.nominal), protocol.sampling_period
    rho = theorem1_rho(nominal)
    out = protocol.controllers
    for name in ("dsc", "dscndo"):
        g = _dsc_settings(protocol, name).gains
        k11 = max(g.k11, _MARGIN * rho)
        k12 = max(g.k12, _MARGIN * 1.0)
        k21 = max(g.k21, _MARGIN * (k11 + rho) / 2)
        k22 = max(g.k22, _MARGIN * (k12 + 1) / 2)
        T11 = min(g.T11, 1.0 / (_MARGIN * (3 * k11 + rho) / 2))
        T12 = min(g.T12, 1.0 / (_MARGIN * (3 * k12 + 1) / 2))
        new = DSCGains(k11, k12, k21, k22, T11, T12)
        fastest = max(k11, k12, k21, k22, 1 / T11, 1 / T12)
        if fastest * Ts > RATE_TS_MAX:
            raise ParameterError(
                f"{name}: Theorem 1 needs rates up to {fastest:.4g} 1/s on this robot (rho = "
                f"{rho:.4g} 1/s), more than {RATE_TS_MAX:g}/Ts = {RATE_TS_MAX / Ts:.4g} 1/s; "
                f"sample faster: Ts <= {RATE_TS_MAX / fastest * 1e3:.3g} ms"
            )
        x_inv = _dsc_settings(protocol, name).x_inv
        if name == "dscndo":
            x = ndo_gain(nominal, target_beta, max_tilt_rate)
            if ndo_rate(nominal, min(x_inv), max_tilt_rate) < target_beta:
                x_inv = (x,) * 3  # X^-1 for the target beta
            fastest_ndo = float(np.max(observer_rates(nominal, x_inv)))
            if fastest_ndo * Ts > RATE_TS_MAX:
                raise ParameterError(
                    f"dscndo: X^-1 = {x_inv[0]:.4g} for beta = {target_beta:g} 1/s makes the "
                    f"observer rate {fastest_ndo:.4g} 1/s, more than {RATE_TS_MAX:g}/Ts; ask "
                    f"for a smaller beta or sample faster (Ts <= "
                    f"{RATE_TS_MAX / fastest_ndo * 1e3:.3g} ms)"
                )
        changes: dict[str, Any] = {name: DSCSettings(new, x_inv)}
        out = replace(out, **changes)
    return replace(out, lqr=_stable_lqr(protocol, case))


def _loop_radius(name: str, case: Case, protocol: Protocol) -> float:
    return sampled_loop_radius(make_controller(name, case, protocol), case.plant, protocol)[0]


def _stable_lqr(protocol: Protocol, case: Case) -> LQRSettings | None:
    """Return the protocol's LQR settings if its loop is stable, else the first stable candidate."""
    own = protocol.controllers.lqr
    if _loop_radius("lqr", case, protocol) < 1.0:
        return own
    for Q, R in LQR_CANDIDATES:
        settings = LQRSettings(Q=Q, R=R)
        trial = protocol.replace(controllers=replace(protocol.controllers, lqr=settings))
        if _loop_radius("lqr", case, trial) < 1.0:
            return settings
    return own


def _significant(value: float, digits: int, up: bool = False) -> float:
    """Return ``value`` to ``digits`` significant digits: to nearest, or up (never below)."""
    exact = Decimal(value)
    if exact == 0:
        return 0.0
    step = Decimal(1).scaleb(exact.adjusted() - digits + 1)
    return float(exact.quantize(step, rounding=ROUND_CEILING if up else ROUND_HALF_EVEN))


def _rounded(new, old, digits: int):
    """Return ``new`` with each value that differs from ``old``'s rounded to ``digits``."""
    if new is None or new == old:
        return new
    base = old.as_dict() if old is not None else {}
    table = {}
    for key, value in new.as_dict().items():
        up = key == "x_inv"  # X^-1 rounded up keeps the NDO at least as fast as chosen
        if base.get(key) == value:
            table[key] = value
        elif isinstance(value, list):
            table[key] = [
                [_significant(v, digits) for v in row] if isinstance(row, list) else
                _significant(row, digits, up) for row in value
            ]  # fmt: skip
        else:
            table[key] = _significant(value, digits, up)
    return type(new)(**_settings_fields(new, table))


def _settings_fields(settings, table: dict) -> dict:
    if isinstance(settings, LQRSettings):
        return table
    x = table["x_inv"]
    gains = DSCGains(**{DSC_KEYS[k]: v for k, v in table.items() if k in DSC_KEYS})
    return {"gains": gains, "x_inv": tuple(x) if isinstance(x, list) else (x,) * 3}


def _passes(protocol: Protocol, max_tilt_rate: float, target_beta: float) -> set:
    """Return the (check, controller) pairs that pass without the runs; beta >= target too."""
    r = design_report(protocol, max_tilt_rate=max_tilt_rate, target_beta=target_beta,
                      controllers=DESIGNED, headroom=False)  # fmt: skip
    passed = {(c.name, c.controller) for c in r.checks if c.passed}
    if r.get("lemma1_beta", "dscndo").value >= target_beta * (1.0 - 1e-12):
        passed.add(("beta_target", "dscndo"))
    return passed


def round_gains(protocol: Protocol, gains: ControllerGains, *, max_tilt_rate: float = 2.0,
                target_beta: float = 5.0) -> tuple[ControllerGains, int]:  # fmt: skip
    """Round the gains that differ from the protocol's, keeping every check they pass.

    Each value of ``gains`` that is not the protocol's own is rounded to
    :data:`WRITE_DIGITS` significant digits (``60.0``, not ``59.99999999999999``); where that
    would make a check fail that the unrounded gains pass (the gain conditions, the sampled
    loops of dsc, dscndo and lqr, and beta >= ``target_beta``), to one digit more, up to 17.

    Parameters
    ----------
    protocol : Protocol
        The protocol whose gains ``gains`` replace (its values are kept as they are).
    gains : ControllerGains
        What :func:`suggest_gains` returned.
    max_tilt_rate : float
        Assumed bound on ``|theta'|`` for Lemma 1 (rad/s).
    target_beta : float
        The NDO rate (1/s) the suggested X^-1 reaches.

    Returns
    -------
    (ControllerGains, int)
        The rounded gains and the significant digits used.
    """
    max_tilt_rate, target_beta = check_options(max_tilt_rate, target_beta)
    want = _passes(protocol.replace(controllers=gains), max_tilt_rate, target_beta)
    old = protocol.controllers
    for digits in range(WRITE_DIGITS, 18):
        changes = {n: _rounded(gains.get(n), old.get(n), digits) for n in DESIGNED}
        rounded = replace(gains, **changes)
        if want <= _passes(protocol.replace(controllers=rounded), max_tilt_rate, target_beta):
            return rounded, digits
    return gains, 17  # pragma: no cover - 17 digits reproduce every float


def unfixable(report: DesignReport) -> list[str]:
    """Return, for each failing check of ``report``, why written gains cannot pass it.

    ``report`` is the report of gains from :func:`suggest_gains`: what still fails is not
    in the gains that a scenario file sets.

    Parameters
    ----------
    report : DesignReport
        The checks of the suggested gains.

    Returns
    -------
    list of str
        One line per failing check.
    """
    lines = []
    for c in report.failures():
        who = f"{c.name} [{c.controller}]"
        if c.controller == "lqr-paper":
            why = ("lqr-paper is the paper's printed gain K, which a scenario file does not "
                   "set; the designed LQR (lqr) is the one whose gains are written")  # fmt: skip
        elif c.name == "torque_headroom" and any(
            d.name == "sampled_loop" and d.controller == c.controller and not d.passed
            for d in report.checks
        ):
            why = "its sampled loop is unstable (above); that comes first"
        elif c.name == "torque_headroom":
            why = ("the peak torque at the pushes is set by the pushes and the torque limit "
                   "(motors, gear ratio) more than by the gains; --write does not trade "
                   "gains for torque")  # fmt: skip
        elif c.name == "sampled_loop" and c.controller == "lqr":
            why = (f"no LQR weights tried (Q = 5 I4, R = 25 I2 to R x {4**5:g}) give a "
                   "stable sampled loop at this Ts and actuation delay: sample faster or "
                   "shorten the delay")  # fmt: skip
        elif c.name == "sampled_loop":
            why = ("Theorem 1's gains are a continuous-time design; at this Ts and actuation "
                   "delay the sampled loop with them is unstable: sample faster")  # fmt: skip
        else:
            why = "no gain change found for it"
        lines.append(f"{who}: not fixed by --write: {why}")
    return lines


def tracking_report(nominal: RobotParams, plant: RobotParams, sampling_period: float,
                    torque_limit: float) -> str:  # fmt: skip
    """Report the tracking controllers' section of ``mwip design``.

    Their gains and the largest ``|eigenvalue|`` of the linearised sampled loop
    (:func:`mwip.analysis.linearise.loop_eigenvalues`, encoder-differenced speed, no
    actuation delay) on ``plant``.

    Parameters
    ----------
    nominal : RobotParams
        The controllers' model.
    plant : RobotParams
        The robot the loop is linearised on.
    sampling_period : float
        Ts, s.
    torque_limit : float
        Per wheel, N m.
    """
    from mwip.analysis.linearise import loop_eigenvalues
    from mwip.control import LQI, DriveDSCNDO

    drive = DriveDSCNDO(nominal, sampling_period=sampling_period, torque_limit=torque_limit)
    lqi = LQI.design(nominal, sampling_period=sampling_period, torque_limit=torque_limit)
    g = drive.drive
    lines = ["", "Tracking controllers (docs/drive.md), linearised sampled loop through the "
             "simulator's code (encoder-differenced speed, no actuation delay)",
             f"  DSCNDO + drive: k_x = {g.k_x:g} rad/m, k_v = {g.k_v:g} rad s/m, k_i = {g.k_i:g} "
             f"rad/(m s), T_theta = {g.T_theta:g} s, |theta_d| <= {g.theta_max_rad:g} rad, "
             f"lean feedforward {'on' if g.lean_feedforward else 'off'}"]  # fmt: skip
    for label, c in (("DSCNDO + drive", drive), ("LQI", lqi)):
        eig = loop_eigenvalues(c, plant)
        rho = float(np.max(np.abs(eig)))
        verdict = "stable" if rho < 1.0 else "UNSTABLE"
        lines.append(f"  {label:<15} largest |eigenvalue| {rho:.5f} ({verdict}; "
                     f"{len(eig)} modes, absolute wheel angle and heading left out)")  # fmt: skip
    k = ", ".join(f"{v:.4f}" for v in lqi.K[0])
    lines.append(f"  LQI K_r = [{k}] on [theta, theta_dot, e_psi_dot, e_alpha, e_alpha_dot, "
                 "e_psi, int e_psi]")  # fmt: skip
    return "\n".join(lines)

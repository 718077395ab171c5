"""Design verdicts for a robot, a protocol and gains: what passes, what fails, what to change.

:func:`design_report` checks, on the scenario's nominal robot (the controllers' model) and
its true robot (the plant):

``theorem1_gamma``
    Theorem 1's gamma = min(a1..a6) of (35)-(36) (:func:`mwip.control.stability_margins`,
    a6 corrected) for the DSC and DSCNDO gains; must be > 0.
``lemma1_beta``
    Lemma 1's guaranteed rate beta of the NDO for X^-1 (:func:`mwip.control.ndo_rate`, the
    smallest diagonal entry of X^-1) at the assumed bound on |theta'|; must be > 0.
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
    Each controller run under the protocol on the true robot: the largest |torque| during
    each push and the 0.5 s after it, against the torque limit; the run must not fall
    and stay below the limit.

:func:`suggest_gains` returns gains that pass the gain conditions (the paper's gains where
they do, else the smallest changes with a 10 % margin: k11 > rho, k12 > 1, k21 > (k11 +
rho)/2, k22 > (k12 + 1)/2, 1/T11 > (3 k11 + rho)/2, 1/T12 > (3 k12 + 1)/2, and X^-1 for a
target beta), or says why none exist at this Ts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from mwip._validate import real_number
from mwip.control import DSCGains, ndo_gain, ndo_rate, observer_rates, stability_margins
from mwip.control.dsc import theorem1_rho
from mwip.control.gains import ControllerGains, DSCSettings
from mwip.errors import ParameterError
from mwip.plant.cases import Case, custom_case
from mwip.plant.params import RobotParams
from mwip.sim.protocol import Protocol
from mwip.studies.catalog import CONTROLLERS, make_controller

__all__ = ["Check", "DesignReport", "design_report", "suggest_gains", "sampled_loop_radius",
           "sampled_loop_jacobian", "LoopJacobian", "RATE_TS_MAX"]  # fmt: skip

#: Largest rate x Ts accepted for a continuous-time design rate (DSC gains, NDO).
RATE_TS_MAX = 0.5
_MARGIN = 1.1
_AFTER_PUSH = 0.5  # s after a push still counted as its response
# |lambda - 1| below this: an integrator mode, left out. The modes at 1 form Jordan
# blocks (an angle and its copy in the encoder and measurement memory), which the
# central differences' round-off splits by about its square root (1e-6 with the IMU
# loop's states); a true mode this close to 1 has a time constant over 500 s at 5 ms.
_ONE = 1e-5


@dataclass(frozen=True)
class Check:
    """One condition: ``value`` against ``limit`` (text), ``passed``, and ``advice`` (what
    to change; empty when it passes)."""

    name: str
    controller: str
    passed: bool
    value: float
    limit: str
    detail: str
    advice: str = ""

    def line(self) -> str:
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
        return all(c.passed for c in self.checks)

    def failures(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if not c.passed)

    def get(self, name: str, controller: str = "") -> Check:
        for c in self.checks:
            if c.name == name and c.controller == controller:
                return c
        raise KeyError((name, controller))

    def to_text(self) -> str:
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
    worst = max(rates, key=rates.get)
    v = rates[worst] * Ts
    ok = v <= RATE_TS_MAX
    detail = f"fastest rate {worst} = {rates[worst]:.4g} 1/s x Ts = {v:.3g}"
    advice = "" if ok else (
        f"lower {worst} to {RATE_TS_MAX / Ts:.4g} 1/s or sample faster: Ts <= "
        f"{RATE_TS_MAX / rates[worst] * 1e3:.3g} ms"
    )  # fmt: skip
    return Check("dsc_rates_vs_Ts", name, ok, v, f"<= {RATE_TS_MAX:g}", detail, advice)


class LoopJacobian(NamedTuple):
    """The Jacobian of one sample of the simulator's loop (:func:`sampled_loop_jacobian`):
    ``J`` on the vector of the loop's carried state entries ``carry`` (slots of
    ``simulation.K_*``) followed by the controller memory entries ``memory`` (slots of
    ``control._kernels.M_*``), in that order."""

    J: np.ndarray
    carry: tuple[int, ...]
    memory: tuple[int, ...]


def sampled_loop_jacobian(controller, plant: RobotParams, protocol: Protocol,
                          eps: float = 1e-6) -> LoopJacobian:  # fmt: skip
    """The linearised sampled loop of a compiled ``controller`` on ``plant``: the
    Jacobian, by central differences, of one sample of the simulator's own compiled loop
    (``simulation._run_compiled``: sensing, the controller with its memory, the
    actuation, RK4) about the upright rest on flat ground (:func:`_rest_loop`).

    This is the one linearisation of the loop: :func:`sampled_loop_radius` (mwip design)
    and :func:`mwip.control.loop_jacobian` (the tracking controllers) are read from it.
    Every carried entry but the estimators' covariances and every memory entry but the
    step counter is perturbed by ``eps``.
    """
    from mwip.control import _kernels as k
    from mwip.sim.simulation import _run_compiled

    L, C, carry0, mem0 = _rest_loop(controller, plant, protocol)
    size = mem0.size
    mem_idx = [i for i in range(size) if i != k.M_COUNT]  # all but the step counter
    free = [i for i in range(carry0.size) if i not in _COVARIANCES]
    v0 = np.concatenate([carry0[free], mem0[mem_idx]])
    n = v0.size
    n_free = len(free)

    def step(v):
        carry = carry0.copy()
        carry[free] = v[:n_free]
        mem = mem0.copy()
        mem[mem_idx] = v[n_free:]
        states = np.empty((2, 8))
        ys, us, sigs = np.empty((1, 5)), np.empty((1, 2)), np.empty((1, k.N_SIGNALS_ALL))
        _run_compiled(L, C, carry, mem, states, ys, us, sigs)
        return np.concatenate([carry[free], mem[mem_idx]])

    J = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        J[:, i] = (step(v0 + e) - step(v0 - e)) / (2 * eps)
    return LoopJacobian(J, tuple(free), tuple(mem_idx))


def sampled_loop_radius(controller, plant: RobotParams, protocol: Protocol,
                        eps: float = 1e-6) -> tuple[float, int]:  # fmt: skip
    """Spectral radius of the linearised sampled loop of a compiled ``controller`` on
    ``plant`` (see the module docstring; :func:`sampled_loop_jacobian`), and the number
    of modes at exactly 1 left out.

    Parameters
    ----------
    controller : CompiledController or VoltageDrive
        Any compiled controller (its per-sample kernel is what is linearised); under a
        protocol with motors, the controller driving them (:meth:`Protocol.drive`).
    plant : RobotParams
        The simulated robot, upright at rest on flat ground.
    protocol : Protocol
        Ts, RK4 substep and actuation delay; the robot as built when it has motors and
        an IMU (:func:`_rest_loop`).
    eps : float
        Central-difference step on every state and memory entry.
    """
    lam = np.linalg.eigvals(sampled_loop_jacobian(controller, plant, protocol, eps).J)
    ones = np.abs(lam - 1.0) < _ONE
    rest = np.abs(lam[~ones])
    return (float(rest.max()) if rest.size else 0.0), int(ones.sum())


def _covariance_slots() -> frozenset:
    from mwip.sim.simulation import K_OBS_L, K_OBS_R, K_TILT

    # The Kalman filters' covariances evolve on their own (no measurement enters them):
    # held at their settled values, they are not modes of the loop.
    slots = [K_TILT + 2, K_TILT + 3, K_TILT + 4]
    for base in (K_OBS_R, K_OBS_L):
        slots += [base + 3 + i for i in range(6)]
    return frozenset(slots)


_COVARIANCES = _covariance_slots()
#: Samples run at rest before linearising a loop with an IMU: its Kalman filter's
#: covariance settles (to 1e-10 relative for the reference-gearmotor's IMU by 20 000).
_SETTLE_SAMPLES = 20_000


def _motoring_branch(motor):
    """``motor`` with the gearbox's efficiency taken in the motoring direction both ways.

    The wheel torque is ``N eta tau_in`` when the motor drives the wheel and
    ``N tau_in / eta`` when the wheel drives the motor: a kink at rest, where a
    central difference mixes the branches (state perturbations back-drive the gearbox,
    duty perturbations drive it). With eta = 1, K_t -> eta K_t, tau_c -> eta tau_c the
    torque is ``N eta tau_in`` on both sides, and the firmware's conversion is inverted
    the same way: the linearisation of ``asbuilt_loop_eigenvalues`` (motoring direction).
    """
    eta = motor.gear_efficiency
    return replace(motor, gear_efficiency=1.0, torque_constant=eta * motor.torque_constant,
                   coulomb_friction=eta * motor.coulomb_friction)  # fmt: skip


def _rest_loop(controller, plant: RobotParams, protocol: Protocol):
    """One sample of the simulator's loop at upright rest on flat ground and its
    operating point: (loop inputs, controller config, carry, memory).

    Sensors noise-free, encoders differenced over Ts with a quantisation far below any
    perturbation. Without an IMU the operating point is all zeros (the step counter at
    100, past any start-up). With an IMU its biases are 0, its noise draws 0 (the Kalman
    filter keeps the IMU's noise figures as its tuning) and the loop first runs
    ``_SETTLE_SAMPLES`` samples at rest so the filter's covariance is at steady state.
    Motors are taken in the motoring direction (:func:`_motoring_branch`).
    """
    from mwip.control import _kernels as k
    from mwip.sim.simulation import (
        K_SIZE,
        SensorModel,
        _loop_start,
        _run_compiled,
        _unwrap_drive,
        loop_inputs,
    )

    sensors = SensorModel(tilt_noise=0.0, gyro_noise=0.0, encoder_cpr=0)
    imu = protocol.imu
    if imu is not None:
        imu = replace(imu, accel_bias=(0.0, 0.0, 0.0), gyro_bias=(0.0, 0.0, 0.0))
    settle = _SETTLE_SAMPLES if imu is not None else 0
    sc = protocol.scenario(custom_case(plant)).replace(
        sensors=sensors, disturbance=(), duration=(settle + 2) * protocol.sampling_period,
        initial_state=(0.0,) * 6, fall_angle=math.pi, imu=imu,
    )  # fmt: skip
    inner, motor_nominal = _unwrap_drive(controller, sc)
    if sc.motor is not None:
        sc = sc.replace(motor=_motoring_branch(sc.motor))
        motor_nominal = _motoring_branch(motor_nominal)
    C = inner.config
    size = getattr(k, "M_SIZE_TRACK", k.M_SIZE)  # what the loop allocates

    # Today's sensors give exact rates at resolution 0, so differenced encoders need a
    # resolution > 0 there (far below eps); the IMU loop's estimators difference the
    # readings at any resolution, and 0 is exact.
    res = 0.0 if imu is not None else 1e-13

    def window(first, count):
        zeros = np.zeros((count, 9)) if imu is not None else None
        return loop_inputs(sc, first, count, noise=np.zeros((count, 2)), imu_noise=zeros,
                           motor_nominal=motor_nominal)._replace(enc_res=res)  # fmt: skip

    carry = np.zeros(K_SIZE)
    mem = np.zeros(size)
    if settle:
        L0 = window(0, settle)
        _loop_start(L0, carry)
        states, ys = np.empty((settle + 1, 8)), np.empty((settle, 5))
        us, sigs = np.empty((settle, 2)), np.empty((settle, k.N_SIGNALS_ALL))
        _run_compiled(L0, C, carry, mem, states, ys, us, sigs)
    else:
        mem[k.M_COUNT] = 100.0
    # One sample, not the first (no reset).
    return window(max(settle, 1), 1), C, carry, mem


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
    from mwip.sim.simulation import simulate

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


def design_report(
    protocol: Protocol,
    *,
    max_tilt_rate: float = 2.0,
    target_beta: float = 5.0,
    controllers=CONTROLLERS,
    headroom: bool = True,
) -> DesignReport:
    """Every check of the module docstring for ``protocol`` (its ``[robot]``, default the
    reference robot) and its gains (:attr:`mwip.Protocol.controllers`).

    Parameters
    ----------
    protocol : Protocol
        Robot, sampling, limits, pushes and gains.
    max_tilt_rate : float
        Assumed bound on |theta'| for Lemma 1 (rad/s).
    target_beta : float
        The rate (1/s) the advice on X^-1 aims at.
    controllers : names
        Built-in controllers whose loops and headroom are checked.
    headroom : bool
        Run the torque-headroom simulations (one run per controller).
    """
    max_tilt_rate = real_number("design", "max_tilt_rate", max_tilt_rate, lo=0.0, unit="rad/s")
    target_beta = real_number("design", "target_beta", target_beta, lo=0.0, lo_open=True,
                              unit="1/s")  # fmt: skip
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
    """Gains for the protocol's nominal robot that pass the gain conditions (see the
    module docstring); a ParameterError says why none exist at this Ts."""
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
        out = replace(out, **{name: DSCSettings(new, x_inv)})
    return out

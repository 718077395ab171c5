"""C99 sensing and actuation of the robot as built.

Raw sensor readings to the controller's measurement y, wheel torques to PWM duties.

:func:`export_io` writes, from a scenario's IMU, encoder, estimator and motor
configuration, the firmware half that :func:`mwip.codegen.exact.export_c` leaves to the builder,
as a module ``<name>.h`` + ``<name>.c`` beside the controller:

- ``<name>_sense``: pitch gyro (rad/s), accelerometer forward and axial components
  (m/s^2) and the encoder counts of both wheels (on the motor shaft or the wheel, as the
  scenario says) -> ``y = [theta, theta_dot, psi_dot, alpha, alpha_dot]``, through the
  scenario's tilt filter (complementary, or Kalman with gyro bias) and wheel-speed
  estimator (differencing, low-pass, observer);
- ``<name>_duty``: the controller's wheel torques -> PWM duties in [-1, 1], the firmware
  conversion of docs/motor.md section 5 with the NOMINAL motor and the estimated wheel
  rates relative to the body.

It is what the simulator's loop does (``mwip.sim._kernels.estimate`` and
``mwip.plant._kernels.torque_to_duty``), in the same operations and operand order, with the
constants taken from the loop's own configuration (``sense_config``, ``act_config``,
``SensorModel.resolution``): in double on the host it reproduces the loop bit for bit
(``tests/codegen/test_export_io.py`` over a whole closed-loop run). :func:`io_replay` runs the
loop's own code over recorded raw readings, the reference of the C module;
:func:`raw_readings` takes those readings out of a run.

The same design as the controller's export: no heap, no global state (the caller owns
``<name>_state``), one scalar type ``<name>_real``, constants as named ``static const``
with unit and source, only the configured estimators' code.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np

from mwip.codegen._common import fill, literal, module_place, source_text, write_module
from mwip.errors import ParameterError
from mwip.plant.motor import MOTOR_LAYOUT, MotorParams
from mwip.sim._kernels import encoder_angles, initial_encoders, replay_io
from mwip.sim.inputs import loop_inputs, sense_config
from mwip.sim.result import SimulationResult
from mwip.sim.scenario import SPEED_ESTIMATORS, TILT_ESTIMATORS, Scenario
from mwip.sim.slots import (
    K_PREV_L,
    K_PREV_R,
    K_SIZE,
    RAW_NAMES,
    Z_COMP_A,
    Z_KB0,
    Z_KQA,
    Z_KQB,
    Z_KR,
    Z_LP_A,
    Z_OBS_Q,
    Z_OBS_V0,
)

__all__ = ["check_io", "export_io", "io_replay", "raw_readings"]

_PRECISIONS = ("double", "float")


def check_io(scenario: Scenario, motor_nominal: MotorParams | None = None) -> MotorParams:
    """Return the nominal motor of a scenario that :func:`export_io` can write.

    A scenario it cannot write raises a ParameterError saying why.
    """
    if not isinstance(scenario, Scenario):
        raise ParameterError(f"export_io needs a Scenario, got {type(scenario).__name__}")
    if scenario.imu is None or scenario.estimator is None:
        raise ParameterError(
            "export_io: the scenario has no IMU (Scenario.imu / [imu]); the firmware's "
            "sensing starts from gyro and accelerometer readings"
        )
    if scenario.estimator.tilt == "noise":
        raise ParameterError(
            "export_io: estimator.tilt = 'noise' is the simulator's tilt sensor, not firmware; "
            "choose 'complementary' or 'kalman'"
        )
    if scenario.sensors.encoder_cpr == 0:
        raise ParameterError(
            "export_io: sensors.encoder_cpr = 0 (ideal encoders) has no firmware form; give "
            "the encoder's counts per revolution"
        )
    nominal = motor_nominal if motor_nominal is not None else scenario.motor
    if nominal is None:
        raise ParameterError(
            "export_io: the scenario has no motor (Scenario.motor / [motor]); the torque-to-"
            "duty conversion needs the nominal motor"
        )
    if not isinstance(nominal, MotorParams):
        raise ParameterError(
            f"export_io: motor_nominal must be a MotorParams, got {type(nominal).__name__}"
        )
    return nominal


class _IOConfig:
    """The loop's configuration of one scenario, read through names."""

    def __init__(self, scenario: Scenario, nominal: MotorParams):
        self.scenario = scenario
        self.Z = sense_config(scenario)
        # The loop's nominal motor slots (act[A_NOM:]) are this array.
        self.motor = dict(zip(MOTOR_LAYOUT, nominal.to_array(), strict=True))
        self.nominal = nominal
        estimator, imu = scenario.estimator, scenario.imu
        if estimator is None or imu is None:  # check_io refuses such a scenario
            raise ParameterError("export_io: the scenario has no IMU (Scenario.imu / [imu])")
        self.estimator = estimator
        self.imu = imu
        self.tilt = estimator.tilt
        self.speed = estimator.speed
        p = scenario.params
        self.Ts = scenario.sampling_period
        self.res = scenario.sensors.resolution(p.gear_ratio)
        self.half_track = p.r / (2.0 * p.b)  # the loop's expression, bit for bit
        self.gear_ratio = p.gear_ratio


def _constants(cfg: _IOConfig) -> list[tuple[str, float, str]]:
    """(name, value, comment) of the configuration constants."""
    sc = cfg.scenario
    sens = sc.sensors
    where = "motor shaft" if sens.encoder_on_motor_shaft else "wheel"
    per_rev = f"{sens.encoder_cpr} x N = {sens.encoder_cpr * cfg.gear_ratio:g}" if (
        sens.encoder_on_motor_shaft) else f"{sens.encoder_cpr}"  # fmt: skip
    Z = cfg.Z
    e = cfg.estimator
    imu = cfg.imu
    out = [
        ("ENC_RES", cfg.res,
         f"wheel angle relative to the body per encoder count, rad: 2 pi / ({per_rev} counts "
         f"per wheel revolution), encoder on the {where} (docs/imu.md, section 4)"),
        ("HALF_TRACK", cfg.half_track,
         "r / (2 b), b HALF the wheel distance: alpha = r (phi_r - phi_l) / (2 b)"),
    ]  # fmt: skip
    if cfg.tilt == "complementary":
        out.append(("COMP_A", Z[Z_COMP_A],
                    f"complementary filter a = tau / (tau + Ts), tau = {e.time_constant!r} s "
                    "(docs/imu.md, section 5)"))  # fmt: skip
    else:
        out += [
            ("KF_Q_ANGLE", Z[Z_KQA],
             f"Kalman process variance of the tilt per step (gyro_noise Ts)^2, rad^2; "
             f"gyro_noise = {imu.gyro_noise!r} rad/s"),
            ("KF_Q_BIAS", Z[Z_KQB],
             f"Kalman process variance of the gyro bias per step, walk^2 Ts, (rad/s)^2; "
             f"walk = {imu.gyro_bias_walk!r} rad/s/sqrt(s)"),
            ("KF_R_TILT", Z[Z_KR],
             f"variance of the accelerometer tilt, rad^2 (kalman_tilt_noise = "
             f"{e.kalman_tilt_noise!r} rad)"),
            ("KF_P22_0", Z[Z_KB0], "prior variance of the gyro bias, (rad/s)^2"),
        ]  # fmt: skip
    if cfg.speed == "lowpass":
        out.append(("LP_A", Z[Z_LP_A],
                    f"low-pass exp(-Ts / T), T = {e.speed_time_constant!r} s"))  # fmt: skip
    elif cfg.speed == "observer":
        out += [
            ("OBS_Q", Z[Z_OBS_Q], "observer white-jerk spectral density q, rad^2/s^5"),
            ("OBS_V0", Z[Z_OBS_V0], "observer prior variance of the rate, (rad/s)^2"),
        ]
    m = cfg.motor
    out += [
        ("GEAR_RATIO", cfg.gear_ratio, "gear ratio N: motor shaft speed w = N w_rel"),
        ("MOTOR_R", m["resistance"], "nominal armature resistance R, ohm"),
        ("MOTOR_KT", m["torque_constant"], "nominal torque constant K_t, N m/A"),
        ("MOTOR_KB", m["back_emf_constant"], "nominal back-EMF constant K_b, V s/rad"),
        ("MOTOR_ETA", m["gear_efficiency"], "nominal gear efficiency eta"),
        ("MOTOR_TC", m["coulomb_friction"],
         "nominal Coulomb friction tau_c at the motor shaft, N m"),
        ("MOTOR_WC", m["coulomb_speed"], "speed w_c of the friction's tanh, rad/s (motor shaft)"),
        ("MOTOR_VS", m["supply_voltage"], "nominal supply voltage V_s, V (full duty)"),
        ("MOTOR_VDB", m["deadband_voltage"], "driver deadband V_db, V"),
    ]  # fmt: skip
    return out


# --------------------------------------------------------------------------------------
# C text

_ACCEL_TILT = """\
/* Tilt seen by the accelerometer, atan2(-f_x, f_z): exact at rest (docs/imu.md, section 2);
 * in motion it carries the robot's own acceleration, which the filter removes. */
static real accel_tilt(real f_x, real f_z)
{
    return @atan2@(-f_x, f_z);
}
"""

_COMPLEMENTARY = """\
/* Complementary filter (docs/imu.md, section 5):
 * theta_k = a (theta_{k-1} + Ts w_k) + (1 - a) atan2(-f_x, f_z). */
static real complementary_step(real theta, real gyro, real f_x, real f_z)
{
    return COMP_A * (theta + TS * gyro) + (`1.0` - COMP_A) * accel_tilt(f_x, f_z);
}
"""

_KALMAN = """\
/* Kalman filter on [tilt, gyro bias] (docs/imu.md, section 5): x = {theta (rad),
 * b (rad/s), P11, P12, P22}; theta+ = theta + Ts (w - b), b+ = b, F = [[1, -Ts], [0, 1]];
 * measurement the accelerometer tilt, H = [1, 0]. */
static void tilt_kalman_step(real x[5], real gyro, real f_x, real f_z)
{
    real th = x[0];
    real b = x[1];
    real p11 = x[2];
    real p12 = x[3];
    real p22 = x[4];
    real innov, s, k1, k2;
    /* predict */
    th = th + TS * (gyro - b);
    p11 = p11 - `2.0` * TS * p12 + TS * TS * p22 + KF_Q_ANGLE;
    p12 = p12 - TS * p22;
    p22 = p22 + KF_Q_BIAS;
    /* update with z = accelerometer tilt */
    innov = accel_tilt(f_x, f_z) - th;
    s = p11 + KF_R_TILT;
    k1 = p11 / s;
    k2 = p12 / s;
    th = th + k1 * innov;
    b = b + k2 * innov;
    p22 = p22 - k2 * p12;
    p12 = p12 - k1 * p12;
    p11 = p11 - k1 * p11;
    x[0] = th;
    x[1] = b;
    x[2] = p11;
    x[3] = p12;
    x[4] = p22;
}
"""

_RATE_DIFFERENCE = """\
/* Wheel i's rate relative to the body by backward difference (docs/imu.md, section 5):
 * (phi_k - phi_{k-1}) / Ts, the mean rate over the last period. */
static real wheel_rate(@P@state *st, int i, real angle)
{
    const real rate = (angle - st->prev_angle[i]) / TS;
    st->prev_angle[i] = angle;
    st->rate[i] = rate;
    return rate;
}
"""

_RATE_LOWPASS = """\
/* Wheel i's rate relative to the body: the difference through a first-order low-pass,
 * y_k = c y_{k-1} + (1 - c) x_k, c = exp(-Ts/T) (docs/imu.md, section 5). */
static real wheel_rate(@P@state *st, int i, real angle)
{
    const real prev_rate = (st->count == 0u) ? `0.0` : st->rate[i];
    const real raw = (angle - st->prev_angle[i]) / TS;
    const real rate = LP_A * prev_rate + (`1.0` - LP_A) * raw;
    st->prev_angle[i] = angle;
    st->rate[i] = rate;
    return rate;
}
"""

_RATE_OBSERVER = """\
/* Wheel i's rate relative to the body from a constant-acceleration Kalman filter on the
 * encoder angle (docs/imu.md, section 5): x = {angle, rate, acceleration, P11, P12, P13,
 * P22, P23, P33}, F = [[1, Ts, Ts^2/2], [0, 1, Ts], [0, 0, 1]], white jerk q; the
 * measurement is the count interval's centre, variance res^2 / 12. */
static void observer_step(real x[9], real angle)
{
    const real T = TS;
    const real T2 = T * T;
    const real q = OBS_Q;
    const real p11 = x[3], p12 = x[4], p13 = x[5], p22 = x[6], p23 = x[7], p33 = x[8];
    real a0 = x[0];
    real a1 = x[1];
    real a2 = x[2];
    real f11, f12, f13, f22, f23, f33, q11, q12, q13, q22, q23, q33;
    real z, r, innov, s, k1, k2, k3;
    /* predict */
    a0 = a0 + T * a1 + `0.5` * T2 * a2;
    a1 = a1 + T * a2;
    f11 = p11 + `2.0` * T * p12 + T2 * (p13 + p22) + T2 * T * p23 + `0.25` * T2 * T2 * p33;
    f12 = p12 + T * (p13 + p22) + `1.5` * T2 * p23 + `0.5` * T2 * T * p33;
    f13 = p13 + T * p23 + `0.5` * T2 * p33;
    f22 = p22 + `2.0` * T * p23 + T2 * p33;
    f23 = p23 + T * p33;
    f33 = p33;
    q11 = f11 + q * T2 * T2 * T / `20.0`;
    q12 = f12 + q * T2 * T2 / `8.0`;
    q13 = f13 + q * T2 * T / `6.0`;
    q22 = f22 + q * T2 * T / `3.0`;
    q23 = f23 + q * T2 / `2.0`;
    q33 = f33 + q * T;
    /* update: floor quantisation, the true angle is in [z - res/2, z + res/2) */
    z = angle + `0.5` * ENC_RES;
    r = ENC_RES * ENC_RES / `12.0`;
    innov = z - a0;
    s = q11 + r;
    k1 = q11 / s;
    k2 = q12 / s;
    k3 = q13 / s;
    x[0] = a0 + k1 * innov;
    x[1] = a1 + k2 * innov;
    x[2] = a2 + k3 * innov;
    /* P - K H P, H = [1, 0, 0] */
    x[3] = q11 - k1 * q11;
    x[4] = q12 - k1 * q12;
    x[5] = q13 - k1 * q13;
    x[6] = q22 - k2 * q12;
    x[7] = q23 - k2 * q13;
    x[8] = q33 - k3 * q13;
}

static real wheel_rate(@P@state *st, int i, real angle)
{
    real *x = st->obs[i];
    if (st->count == 0u) { /* prior: the first reading's centre, at rest */
        x[0] = angle + `0.5` * ENC_RES;
        x[1] = `0.0`;
        x[2] = `0.0`;
        x[3] = ENC_RES * ENC_RES / `12.0` + `1e-18`;
        x[4] = `0.0`;
        x[5] = `0.0`;
        x[6] = OBS_V0;
        x[7] = `0.0`;
        x[8] = `100.0` * OBS_V0;
    } else {
        observer_step(x, angle);
    }
    st->prev_angle[i] = angle;
    st->rate[i] = x[1];
    return x[1];
}
"""

_TORQUE_TO_DUTY = """\
/* Firmware torque-to-duty conversion (docs/motor.md, section 5): the duty that makes the
 * NOMINAL motor deliver wheel torque u (N m) at the wheel rate relative to the body w_rel
 * (rad/s): w = N w_rel; tau_in = u / (N eta) when driving (u w >= 0), u eta / N when
 * braking; i = (tau_in + tau_c tanh(w / w_c)) / K_t; v = R i + K_b w;
 * d = v / V_s + sign(v) V_db / V_s, clipped to [-1, 1]. */
static real torque_to_duty(real u, real w_rel)
{
    const real w = GEAR_RATIO * w_rel;
    const real tau_in = (u * w >= `0.0`) ? u / (GEAR_RATIO * MOTOR_ETA)
                                          : u * MOTOR_ETA / GEAR_RATIO;
    const real i = (tau_in + MOTOR_TC * @tanh@(w / MOTOR_WC)) / MOTOR_KT;
    const real v = MOTOR_R * i + MOTOR_KB * w;
    const real db = MOTOR_VDB / MOTOR_VS;
    real d = v / MOTOR_VS;
    if (d > `0.0`) {
        d += db;
    } else if (d < `0.0`) {
        d -= db;
    }
    return d < `-1.0` ? `-1.0` : (d > `1.0` ? `1.0` : d);
}
"""

_API = """\
void @P@reset(@P@state *st, int32_t count_r, int32_t count_l)
{
    int i;
    for (i = 0; i < @NTILT@; ++i) {
        st->tilt[i] = `0.0`;
    }
    for (i = 0; i < 2; ++i) {
        st->rate[i] = `0.0`;
    }
    st->prev_angle[0] = (real)count_r * ENC_RES;
    st->prev_angle[1] = (real)count_l * ENC_RES;
    st->count = 0u;
}

void @P@sense(@P@state *st, real gyro, real accel_x, real accel_z, int32_t count_r,
@sense_indent@int32_t count_l, real y[5])
{
    const real enc_r = (real)count_r * ENC_RES; /* wheel angles relative to the body */
    const real enc_l = (real)count_l * ENC_RES;
    real th, b_est, gyro_est, rate_r, rate_l;
@tilt_code@
    gyro_est = gyro - b_est;
    rate_r = wheel_rate(st, 0, enc_r);
    rate_l = wheel_rate(st, 1, enc_l);
    y[0] = th;
    y[1] = gyro_est;
    y[2] = `0.5` * (rate_r + rate_l) + gyro_est; /* psi_dot = mean phi_i' + theta_dot */
    y[3] = HALF_TRACK * (enc_r - enc_l);
    y[4] = HALF_TRACK * (rate_r - rate_l);
    st->count = (st->count < UINT32_MAX) ? st->count + 1u : st->count;
}

void @P@duty(const @P@state *st, const real torque[2], real duty[2])
{
    duty[0] = torque_to_duty(torque[0], st->rate[0]);
    duty[1] = torque_to_duty(torque[1], st->rate[1]);
}
"""

_TILT_COMPLEMENTARY = """\
    if (st->count == 0u) { /* first sample: the accelerometer's tilt */
        th = accel_tilt(accel_x, accel_z);
    } else {
        th = complementary_step(st->tilt[0], gyro, accel_x, accel_z);
    }
    st->tilt[0] = th;
    b_est = `0.0`; /* the complementary filter estimates no bias */"""

_TILT_KALMAN = """\
    if (st->count == 0u) { /* first sample: the accelerometer's tilt, prior covariance */
        st->tilt[0] = accel_tilt(accel_x, accel_z);
        st->tilt[1] = `0.0`;
        st->tilt[2] = KF_R_TILT;
        st->tilt[3] = `0.0`;
        st->tilt[4] = KF_P22_0;
    } else {
        tilt_kalman_step(st->tilt, gyro, accel_x, accel_z);
    }
    th = st->tilt[0];
    b_est = st->tilt[1];"""

_HEADER = """\

#ifndef @U@H
#define @U@H

#include <stdint.h>

/*
 * Inputs of @P@sense(), once every sampling period (@ts_text@ s), before the controller:
 *   gyro     pitch rate about the axle (body y axis, > 0 tilting forward), rad/s
 *   accel_x  specific force along the body's forward axis, m/s^2 (about -g sin(theta)
 *            at rest)
 *   accel_z  specific force along the body's long axis, up, m/s^2 (about +g at rest)
 *   count_r, count_l  encoder counts of the right and left wheel relative to the body
 *            (> 0 rolling forward), @counts_text@ counts per wheel revolution (encoder on
 *            the @where@); a running count, not reset between samples
 * Output y[5] = {theta, theta_dot, psi_dot, alpha, alpha_dot} (rad, rad/s), the
 * controller's measurement (see the controller's header for the conventions).
 *
 * @P@duty() turns the controller's wheel torques {u_r, u_l} (N m) into PWM duties
 * {d_r, d_l} in [-1, 1] (> 0 drives the wheel forward; |d| = 1 is the full supply
 * voltage) with the nominal motor and the wheel rates estimated by the last sense.
 *
 * Use (@tilt_text@; wheel speed by @speed_text@):
 *
@usage@
 */

/* Scalar type of the whole module (@precision@ precision). */
typedef @precision@ @P@real;

/* Sampling period Ts, s: the estimators are designed for it. */
#define @U@SAMPLING_PERIOD @ts@
/* Tilt filter: 1 complementary filter, 2 Kalman filter on [tilt, gyro bias]. */
#define @U@TILT_FILTER @tilt_kind@
/* Wheel-speed estimator: 0 backward difference, 1 low-pass, 2 observer. */
#define @U@SPEED_ESTIMATOR @speed_kind@

/* Estimator state, carried by the caller from one sample to the next. */
typedef struct {
@fields@
} @P@state;

#ifdef __cplusplus
extern "C" {
#endif

/* Start: the encoder counts one period before the first sense (robot still). */
void @P@reset(@P@state *st, int32_t count_r, int32_t count_l);

/* One sample of raw readings -> the measurement y; updates the estimator state. */
void @P@sense(@P@state *st, @P@real gyro, @P@real accel_x,
@sense_indent@@P@real accel_z, int32_t count_r, int32_t count_l,
@sense_indent@@P@real y[5]);

/* Wheel torques (N m, after the controller's clip) -> PWM duties in [-1, 1]. */
void @P@duty(const @P@state *st, const @P@real torque[2],
@duty_indent@@P@real duty[2]);

#ifdef __cplusplus
}
#endif

#endif /* @U@H */
"""


def _intro(cfg: _IOConfig, name: str, precision: str) -> str:
    from mwip._version import VERSION as __version__

    sc = cfg.scenario
    n = cfg.nominal
    text = [
        f"{name}: sensing and actuation of a mobile wheeled inverted pendulum, in C99.",
        "",
        *textwrap.wrap(
            f"Generated by mwip {__version__} (mwip.codegen.io.export_io) from scenario "
            f"{sc.name!r}; {precision} precision. Do not edit: regenerate. The per-sample "
            "algorithm is that of the simulator's loop: mwip.sim._kernels.estimate (tilt "
            "filter, wheel-speed estimator, the measurement y) and "
            "mwip.plant._kernels.torque_to_duty "
            "(docs/imu.md, docs/motor.md, docs/firmware.md).",
            84,
            break_on_hyphens=False,
        ),
        "",
        f"Sampling period Ts = {cfg.Ts!r} s; tilt: {cfg.tilt}; wheel speed: {cfg.speed}.",
        f"Robot: r = {sc.params.r!r} m, b = {sc.params.b!r} m (HALF the track), gear ratio "
        f"N = {cfg.gear_ratio!r}.",
        *textwrap.wrap(
            f"Nominal motor: V_s {n.supply_voltage!r} V, R {n.resistance!r} ohm, "
            f"K_t {n.torque_constant!r} N m/A, K_b {n.back_emf_constant!r} V s/rad, "
            f"eta {n.gear_efficiency!r}, tau_c {n.coulomb_friction!r} N m, "
            f"w_c {n.coulomb_speed!r} rad/s, V_db {n.deadband_voltage!r} V.",
            84,
            subsequent_indent="  ",
        ),
    ]
    text = [ln.replace("*/", "* /") for ln in text]
    return "\n".join(["/* " + text[0]] + [(" * " + ln).rstrip() for ln in text[1:]] + [" */"])


def _usage(name: str, ctrl: str = "mwip_ctrl") -> str:
    P = f"{name}_"
    rows = [
        f"static {P}state io; static {ctrl}_mem mem;",
        f"{P}real y[5], torque[2], duty[2];",
        f"{P}reset(&io, read_count_r(), read_count_l());   (robot upright and still)",
        "wait_for_next_period();",
        "for (k = 0;; ++k) {",
        f"    {P}sense(&io, gyro, accel_x, accel_z, read_count_r(), read_count_l(), y);",
        f"    if (k == 0) {ctrl}_reset(&mem, y);",
        f"    {ctrl}_step(&mem, &mem, y, torque, 0);",
        f"    {P}duty(&io, torque, duty);",
        "    write_pwm(duty);",
        "    wait_for_next_period();",
        "}",
    ]
    return "\n".join(f" *     {r}" for r in rows)


def _render(cfg: _IOConfig, name: str, precision: str) -> tuple[str, str]:
    fn = {f: f if precision == "double" else f + "f" for f in ("atan2", "tanh")}
    ntilt = 1 if cfg.tilt == "complementary" else 5
    subs = {
        "P": f"{name}_",
        "U": f"{name.upper()}_",
        "NTILT": str(ntilt),
        "sense_indent": " " * len(f"void {name}_sense("),
        "tilt_code": _TILT_COMPLEMENTARY if cfg.tilt == "complementary" else _TILT_KALMAN,
        **fn,
    }
    parts = [_ACCEL_TILT, _COMPLEMENTARY if cfg.tilt == "complementary" else _KALMAN]
    parts.append({"difference": _RATE_DIFFERENCE, "lowpass": _RATE_LOWPASS,
                  "observer": _RATE_OBSERVER}[cfg.speed])  # fmt: skip
    parts += [_TORQUE_TO_DUTY, _API]
    text = "\n".join(parts)
    text = text.replace("@tilt_code@", subs.pop("tilt_code"))
    code = fill(text, subs, precision)
    consts = [
        f"/* sampling period Ts, s */\nstatic const real TS = {name.upper()}_SAMPLING_PERIOD;"
    ]
    for cname, value, comment in _constants(cfg):
        text = "\n * ".join(textwrap.wrap(comment, 84, break_on_hyphens=False))
        consts.append(f"/* {text} */\nstatic const real {cname} = {literal(value, precision)};")
    intro = _intro(cfg, name, precision)
    source = source_text(intro, name, "\n".join(consts), code)
    sens = cfg.scenario.sensors
    fields = [
        (f"{name}_real tilt[{ntilt}];",
         "tilt filter: theta^ (rad)" + ("" if ntilt == 1 else ", bias b^ (rad/s), P")),
        (f"{name}_real prev_angle[2];", "encoder angles of the last sample, rad (right, left)"),
        (f"{name}_real rate[2];", "estimated wheel rates relative to the body, rad/s"),
    ]  # fmt: skip
    if cfg.speed == "observer":
        fields.append((f"{name}_real obs[2][9];", "observer states (angle, rate, acc., P)"))
    fields.append(("uint32_t count;", "samples since reset (saturates)"))
    width = max(len(f) for f, _ in fields) + 1
    per_wheel = 2.0 * math.pi / cfg.res
    hsubs = {
        "P": f"{name}_",
        "U": f"{name.upper()}_",
        "precision": precision,
        "ts": literal(cfg.Ts, precision),
        "ts_text": repr(cfg.Ts),
        "tilt_kind": str(TILT_ESTIMATORS.index(cfg.tilt)),
        "speed_kind": str(SPEED_ESTIMATORS.index(cfg.speed)),
        "fields": "\n".join(f"    {f:<{width}}/* {n} */" for f, n in fields),
        "counts_text": f"{per_wheel:.6g}",
        "where": "motor shaft" if sens.encoder_on_motor_shaft else "wheel",
        "tilt_text": {
            "complementary": "complementary filter",
            "kalman": "Kalman filter with gyro bias",
        }[cfg.tilt],  # fmt: skip
        "speed_text": {
            "difference": "backward difference",
            "lowpass": "low-pass",
            "observer": "observer",
        }[cfg.speed],  # fmt: skip
        "usage": _usage(name),
        "sense_indent": " " * len(f"void {name}_sense("),
        "duty_indent": " " * len(f"void {name}_duty("),
    }
    header = intro + "\n" + _HEADER
    for key, sub in hsubs.items():
        header = header.replace(f"@{key}@", sub)
    return header, source


def export_io(
    scenario: Scenario,
    path_or_dir: str | Path,
    *,
    motor_nominal: MotorParams | None = None,
    name: str | None = None,
    precision: str = "double",
    overwrite: bool = False,
) -> list[Path]:
    """Write the firmware's sensing and actuation for ``scenario`` as a C99 module.

    The module is ``<name>.h`` + ``<name>.c``.

    Parameters
    ----------
    scenario : Scenario
        With an IMU (``imu``), a tilt filter (``estimator.tilt`` ``"complementary"`` or
        ``"kalman"``), encoders (``sensors.encoder_cpr > 0``, on the motor shaft or the
        wheel) and a motor. ``params.r``, ``params.b`` and ``params.gear_ratio`` are the
        robot's geometry, as the loop uses them.
    path_or_dir : str or Path
        A folder, or a ``.h``/``.c`` path whose stem is the default name.
    motor_nominal : MotorParams, optional
        The firmware's model of the motor (default ``scenario.motor``), as in
        :class:`mwip.control.motor_drive.VoltageDrive`.
    name : str, optional
        C prefix and file name (default ``mwip_io``).
    precision : {"double", "float"}
    overwrite : bool

    Returns
    -------
    list of Path
        ``[header, source]``.
    """
    nominal = check_io(scenario, motor_nominal)
    if precision not in _PRECISIONS:
        raise ParameterError(f"precision = {precision!r}: must be 'double' or 'float'")
    folder, name = module_place(path_or_dir, name, "mwip_io")
    header, source = _render(_IOConfig(scenario, nominal), name, precision)
    return write_module(folder, name, header, source, overwrite)


def raw_readings(result: SimulationResult) -> tuple[np.ndarray, np.ndarray]:
    """Return the raw sensor readings of an as-built run, as the firmware receives them.

    Returns ``(raw, counts_before)``: ``raw`` of shape (n, 5), columns
    :data:`mwip.sim.slots.RAW_NAMES` (gyro rad/s, accelerometer x and z m/s^2, encoder
    counts right and left), one row per controller sample; ``counts_before`` the two
    encoder counts one period before t = 0 (what ``<name>_reset`` takes). The run must
    keep every sample (``record_every = 1``).
    """
    sc = result.scenario
    if not result.aux or "gyro_pitch" not in result.aux or sc.imu is None:
        raise ParameterError("raw_readings: the run has no IMU record (Scenario.imu is None)")
    n = len(result.measurement)
    if len(result.state) != n + 1:
        raise ParameterError("raw_readings: the run must keep every sample (record_every = 1)")
    P = sc.params.to_array()
    res = sc.sensors.resolution(sc.params.gear_ratio)
    if res == 0.0:
        raise ParameterError("raw_readings: ideal encoders (encoder_cpr = 0) have no counts")
    raw = np.empty((n, len(RAW_NAMES)))
    raw[:, 0] = result.aux["gyro_pitch"]
    raw[:, 1] = result.aux["accel_x"]
    raw[:, 2] = result.aux["accel_z"]
    for j in range(n):
        phi_r, phi_l = encoder_angles(P, result.state[j])
        raw[j, 3] = math.floor(phi_r / res)  # the loop's reading is this times res
        raw[j, 4] = math.floor(phi_l / res)
    before = initial_encoders(P, result.state[0], res, sc.sampling_period)
    counts_before = np.array([round(v / res) for v in before], dtype=float)
    return raw, counts_before


def io_replay(
    scenario: Scenario,
    raw,
    torque,
    counts_before,
    *,
    motor_nominal: MotorParams | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Run the simulator loop's own sensing and actuation over recorded readings.

    This is what the module of :func:`export_io` must compute.

    Parameters
    ----------
    scenario : Scenario
    raw : array_like, shape (n, 5)
        Rows of :data:`mwip.sim.slots.RAW_NAMES`.
    torque : array_like, shape (n, 2)
        Wheel torque commands after the clip, N m.
    counts_before : array_like, shape (2,)
        Encoder counts one period before the first row.
    motor_nominal : MotorParams, optional

    Returns
    -------
    (y, duty) : ndarrays of shapes (n, 5) and (n, 2)
    """
    nominal = check_io(scenario, motor_nominal)
    r = np.ascontiguousarray(raw, dtype=np.float64)
    u = np.ascontiguousarray(torque, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != len(RAW_NAMES) or u.shape != (r.shape[0], 2):
        raise ParameterError(
            f"io_replay: raw must be (n, {len(RAW_NAMES)}) and torque (n, 2); got "
            f"{r.shape} and {u.shape}"
        )
    sc = scenario if scenario.motor is not None else scenario.replace(motor=nominal)
    L = loop_inputs(sc, 0, 1, motor_nominal=nominal)
    c = np.zeros(K_SIZE)
    before = np.asarray(counts_before, dtype=np.float64)
    c[K_PREV_R] = before[0] * L.enc_res
    c[K_PREV_L] = before[1] * L.enc_res
    ys = np.empty((r.shape[0], 5))
    duties = np.empty((r.shape[0], 2))
    replay_io(L, c, r, u, ys, duties)
    return ys, duties

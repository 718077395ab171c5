"""The models the fit simulates, one per experiment, compiled (numba, ``cache=True``).

- **balance**: the full flat-ground model (1)-(4), integrated by the simulator's own
  :func:`mwip.plant._kernels.rk4_step` with the packed parameters built from the base parameters
  (the kernel reads only m11, m12, m22, m33, Ibl, Gb, Dw, Db, r, b on flat ground).
- **swing** (robot hung by its axle, wheels held by the fixture): the theta row of (1)
  with psi' = psi'' = alpha' = 0, ``m22 theta'' - Gb sin(theta) + 2 Db theta' = -(u_r + u_l)``;
  the psi row is the fixture's reaction and is not used. ``tests/identify/test_identify.py`` checks
  it against :func:`mwip.plant.model.mass_matrix`, ``bias_vector`` and ``friction_vector``.
- **spin** (body held, wheels in the air): (1) does not apply (no rolling constraint).
  Each wheel turns against the body, ``Iwa phi_i'' = u_i - Db phi_i'``, with the bearing
  friction Db of the dissipation function (2) (checked against ``friction_vector``).

Every model is simulated per segment (multiple shooting): from its own initial state,
with the logged torque held over each period (zero-order hold) and ``n_sub`` RK4 steps
per period. Outputs per sample, taken before the step (as the simulator measures):
balance ``[theta, theta_dot, phi_r, phi_l]``, swing ``[theta, theta_dot]``,
spin ``[phi_r, phi_l]``, phi_i = psi_i - theta the motor angles (rad).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mwip.plant._kernels import (
    I_B,
    I_DB,
    I_DW,
    I_GB,
    I_IBL,
    I_M11,
    I_M12,
    I_M22,
    I_M33,
    I_R,
    rk4_step,
)
from mwip.plant.params import PARAM_LAYOUT

__all__ = ["packed_params", "N_STATES", "N_OUTPUTS"]

N_STATES = {"balance": 6, "swing": 2, "spin": 4}
N_OUTPUTS = {"balance": 4, "swing": 2, "spin": 2}
_BAD = 1e3  # output written for a segment that diverged (keeps the residual finite)


def packed_params(base: dict[str, float], r: float, b: float) -> np.ndarray:
    """Build the kernels' parameter array from base parameters and the measured r, b.

    Base parameters ``m11``, ``m12``, ``m22``, ``m33``, ``Ibl``, ``Gb``, ``Dw``, ``Db``;
    r and b in m.
    """
    P = np.zeros(len(PARAM_LAYOUT))
    for index, name in (
        (I_M11, "m11"),
        (I_M12, "m12"),
        (I_M22, "m22"),
        (I_M33, "m33"),
        (I_IBL, "Ibl"),
        (I_GB, "Gb"),
        (I_DW, "Dw"),
        (I_DB, "Db"),
    ):
        P[index] = base[name]
    P[I_R] = r
    P[I_B] = b
    return P


@njit(cache=True)
def balance_outputs(P, X0, starts, lengths, U, n_sub, h, out):
    """Multiple-shooting simulation of the full model; fills ``out`` (N, 4)."""
    k_ = P[I_B] / P[I_R]
    z = (0.0, 0.0, 0.0)
    for seg in range(X0.shape[0]):
        s = (X0[seg, 0], X0[seg, 1], X0[seg, 2], X0[seg, 3], X0[seg, 4], X0[seg, 5], 0.0, 0.0)
        bad = False
        for j in range(lengths[seg]):
            i = starts[seg] + j
            if bad:
                for c in range(4):
                    out[i, c] = _BAD
                continue
            out[i, 0] = s[1]
            out[i, 1] = s[4]
            out[i, 2] = s[0] + k_ * s[2] - s[1]
            out[i, 3] = s[0] - k_ * s[2] - s[1]
            for _ in range(n_sub):
                s = rk4_step(P, 0.0, s, U[i, 0], U[i, 1], z, z, z, h)
            if not (math.isfinite(s[1]) and abs(s[1]) < 10.0 and abs(s[4]) < 1e3):
                bad = True


@njit(cache=True)
def swing_accel(m22, Gb, Db, theta, theta_dot, u_sum):
    """Theta'' of the swing test: the theta row of (1) with the wheels held."""
    return (Gb * math.sin(theta) - 2.0 * Db * theta_dot - u_sum) / m22


@njit(cache=True)
def swing_outputs(m22, Gb, Db, X0, starts, lengths, U, n_sub, h, out):
    """Multiple-shooting simulation of the swing test; fills ``out`` (N, 2)."""
    for seg in range(X0.shape[0]):
        th = X0[seg, 0]
        w = X0[seg, 1]
        for j in range(lengths[seg]):
            i = starts[seg] + j
            out[i, 0] = th
            out[i, 1] = w
            us = U[i, 0] + U[i, 1]
            for _ in range(n_sub):
                a1 = swing_accel(m22, Gb, Db, th, w, us)
                a2 = swing_accel(m22, Gb, Db, th + 0.5 * h * w, w + 0.5 * h * a1, us)
                w2 = w + 0.5 * h * a1
                a3 = swing_accel(m22, Gb, Db, th + 0.5 * h * w2, w + 0.5 * h * a2, us)
                w3 = w + 0.5 * h * a2
                a4 = swing_accel(m22, Gb, Db, th + h * w3, w + h * a3, us)
                w4 = w + h * a3
                th = th + h / 6.0 * (w + 2.0 * w2 + 2.0 * w3 + w4)
                w = w + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)


@njit(cache=True)
def spin_outputs(Iwa, Db, X0, starts, lengths, U, n_sub, h, out):
    """Multiple-shooting simulation of the spin test (exact for a held torque).

    Fills ``out`` (N, 2). X0 rows are ``[phi_r, phi_l, phi_r', phi_l']``.
    """
    tau = Iwa / Db if Db > 0.0 else math.inf
    T = n_sub * h
    for seg in range(X0.shape[0]):
        for wheel in range(2):
            phi = X0[seg, wheel]
            w = X0[seg, 2 + wheel]
            for j in range(lengths[seg]):
                i = starts[seg] + j
                out[i, wheel] = phi
                u = U[i, wheel]
                if Db > 0.0:
                    w_inf = u / Db
                    e = math.exp(-T / tau)
                    phi = phi + w_inf * T + (w - w_inf) * tau * (1.0 - e)
                    w = w_inf + (w - w_inf) * e
                else:
                    a = u / Iwa
                    phi = phi + w * T + 0.5 * a * T * T
                    w = w + a * T


def simulate_segments(kind, values, r, b, g, X0, starts, lengths, U, n_sub, h) -> np.ndarray:
    """Simulate the outputs of experiment ``kind`` for fit values (``m11``, ``mbl``, ...)."""
    n = int(starts[-1] + lengths[-1]) if len(starts) else 0
    out = np.zeros((n, N_OUTPUTS[kind]))
    if kind == "balance":
        base = {
            "m11": values["m11"],
            "m12": values["mbl"] * r,
            "m22": values["m22"],
            "m33": values["m33"],
            "Ibl": values["Ibl"],
            "Gb": values["mbl"] * g,
            "Dw": values["Dw"],
            "Db": values["Db"],
        }
        balance_outputs(packed_params(base, r, b), X0, starts, lengths, U, n_sub, h, out)
    elif kind == "swing":
        swing_outputs(
            values["m22"], values["mbl"] * g, values["Db"], X0, starts, lengths, U, n_sub, h, out
        )
    else:
        spin_outputs(values["Iwa"], values["Db"], X0, starts, lengths, U, n_sub, h, out)
    return out


# --------------------------------------------------------------------------------------
# Simulated spin and swing tests (practice logs with the sensor model of the simulator)


def _sensor_log(name, kind, params, theta, theta_dot, phi, torque, Ts, sensors, seed, masses):
    from types import SimpleNamespace

    from mwip.identify._log import ExperimentLog
    from mwip.sim.inputs import NoiseStream

    n = len(torque)
    noise = NoiseStream(SimpleNamespace(sensors=sensors, seed=seed)).take(n)
    cpr = sensors.encoder_cpr
    res = 2.0 * math.pi / cpr
    return ExperimentLog(
        name=name,
        experiment=kind,
        time=np.arange(n) * Ts,
        torque=np.asarray(torque),
        counts=np.floor(phi / res).astype(np.int64),
        gyro=theta_dot + noise[:, 1],
        tilt=theta + noise[:, 0],
        sampling_period=Ts,
        encoder_cpr=cpr,
        r=params.r,
        b=params.b,
        g=params.g,
        mb=params.mb if masses else None,
        mw=params.mw if masses else None,
    )


def spin_test(
    params, torque, *, sampling_period=0.005, sensors=None, seed=0, with_masses=False, name="spin"
):
    """Simulate a wheels-up spin test; return its :class:`ExperimentLog`.

    The body is held upside down (theta = pi), each wheel driven by ``torque`` (N, 2)
    N m from rest.
    """
    from mwip.sim.scenario import SensorModel

    sensors = sensors or SensorModel()
    U = np.ascontiguousarray(torque, dtype=np.float64)
    n = len(U)
    out = np.zeros((n, 2))
    spin_outputs(
        params.Iwa,
        params.Db,
        np.zeros((1, 4)),
        np.array([0]),
        np.array([n]),
        U,
        1,
        sampling_period,
        out,
    )
    theta = np.full(n, math.pi)
    return _sensor_log(
        name,
        "spin",
        params,
        theta,
        np.zeros(n),
        out,
        U,
        sampling_period,
        sensors,
        seed,
        with_masses,
    )


def swing_test(
    params,
    torque,
    *,
    initial_angle=0.3,
    sampling_period=0.005,
    substep=0.001,
    sensors=None,
    seed=0,
    with_masses=False,
    name="swing",
):
    """Simulate a hanging-pendulum swing test; return its :class:`ExperimentLog`.

    The robot hangs by its axle, wheels held, the body released ``initial_angle`` rad
    from hanging straight down (theta = pi) and driven by the motor torques ``torque``
    (N, 2).
    """
    from mwip.sim.scenario import SensorModel

    sensors = sensors or SensorModel()
    U = np.ascontiguousarray(torque, dtype=np.float64)
    n = len(U)
    n_sub = int(round(sampling_period / substep))
    out = np.zeros((n, 2))
    X0 = np.array([[math.pi + initial_angle, 0.0]])
    swing_outputs(
        params.m22,
        params.Gb,
        params.Db,
        X0,
        np.array([0]),
        np.array([n]),
        U,
        n_sub,
        sampling_period / n_sub,
        out,
    )
    theta, theta_dot = out[:, 0], out[:, 1]
    phi = np.stack([-theta, -theta], axis=1)  # motor angle psi - theta, wheels held at psi = 0
    return _sensor_log(
        name, "swing", params, theta, theta_dot, phi, U, sampling_period, sensors, seed, with_masses
    )

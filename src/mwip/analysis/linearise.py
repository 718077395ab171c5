"""The sampled loop linearised about the upright rest: one linearisation of the loop.

:func:`sampled_loop_jacobian` differentiates one sample of the simulator's own compiled
loop (sensing, the controller with its memory, the actuation, RK4) by central
differences; :func:`sampled_loop_radius` (``mwip design``) and :func:`loop_eigenvalues`
(the tracking controllers, docs/drive.md) are read from it.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from mwip.control.base import CompiledController
from mwip.plant.cases import custom_case
from mwip.plant.params import RobotParams
from mwip.sim.protocol import Protocol

__all__ = ["LoopJacobian", "sampled_loop_jacobian", "sampled_loop_radius", "loop_jacobian",
           "loop_eigenvalues", "spectral_radius"]  # fmt: skip

# |lambda - 1| below this: an integrator mode, left out. The modes at 1 form Jordan
# blocks (an angle and its copy in the encoder and measurement memory), which the
# central differences' round-off splits by about its square root (1e-6 with the IMU
# loop's states); a true mode this close to 1 has a time constant over 500 s at 5 ms.
_ONE = 1e-5


class LoopJacobian(NamedTuple):
    """The Jacobian of one sample of the simulator's loop (:func:`sampled_loop_jacobian`).

    ``J`` on the vector of the loop's carried state entries ``carry`` (slots of
    ``mwip.sim.slots.K_*``) followed by the controller memory entries ``memory`` (slots of
    ``control._kernels.M_*``), in that order.
    """

    J: np.ndarray
    carry: tuple[int, ...]
    memory: tuple[int, ...]


def sampled_loop_jacobian(controller, plant: RobotParams, protocol: Protocol,
                          eps: float = 1e-6) -> LoopJacobian:  # fmt: skip
    """Linearise the sampled loop of a compiled ``controller`` on ``plant``.

    The Jacobian, by central differences, of one sample of the simulator's own compiled
    loop (``mwip.sim._kernels.run_loop``: sensing, the controller with its memory, the
    actuation, RK4) about the upright rest on flat ground (:func:`_rest_loop`).

    This is the one linearisation of the loop: :func:`sampled_loop_radius` (mwip design)
    and :func:`loop_jacobian` (the tracking controllers) are read from it.
    Every carried entry but the estimators' covariances and every memory entry but the
    step counter is perturbed by ``eps``.
    """
    from mwip.control import _kernels as k
    from mwip.sim._kernels import run_loop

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
        run_loop(L, C, None, None, carry, mem, states, ys, us, sigs)
        return np.concatenate([carry[free], mem[mem_idx]])

    J = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        J[:, i] = (step(v0 + e) - step(v0 - e)) / (2 * eps)
    return LoopJacobian(J, tuple(free), tuple(mem_idx))


def sampled_loop_radius(controller, plant: RobotParams, protocol: Protocol,
                        eps: float = 1e-6) -> tuple[float, int]:  # fmt: skip
    """Return the spectral radius of the linearised sampled loop and the modes left out.

    The loop is that of a compiled ``controller`` on ``plant`` (see the module docstring;
    :func:`sampled_loop_jacobian`); the modes left out are those at exactly 1.

    Parameters
    ----------
    controller : CompiledController or VoltageDrive
        Any compiled controller (its per-sample kernel is what is linearised); under a
        protocol with motors, the controller driving them (:meth:`Protocol.motor_drive`).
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
    from mwip.sim.slots import K_OBS_L, K_OBS_R, K_TILT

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
    """Set up one sample of the simulator's loop at upright rest on flat ground.

    Returns its operating point: (loop inputs, controller config, carry, memory).

    Sensors noise-free, encoders differenced over Ts with a quantisation far below any
    perturbation. Without an IMU the operating point is all zeros (the step counter at
    100, past any start-up). With an IMU its biases are 0, its noise draws 0 (the Kalman
    filter keeps the IMU's noise figures as its tuning) and the loop first runs
    ``_SETTLE_SAMPLES`` samples at rest so the filter's covariance is at steady state.
    Motors are taken in the motoring direction (:func:`_motoring_branch`).
    """
    from mwip.control import _kernels as k
    from mwip.sim._kernels import loop_start, run_loop
    from mwip.sim.inputs import loop_inputs
    from mwip.sim.loop import unwrap_drive
    from mwip.sim.scenario import SensorModel
    from mwip.sim.slots import K_SIZE

    sensors = SensorModel(tilt_noise=0.0, gyro_noise=0.0, encoder_cpr=0)
    imu = protocol.imu
    if imu is not None:
        imu = replace(imu, accel_bias=(0.0, 0.0, 0.0), gyro_bias=(0.0, 0.0, 0.0))
    settle = _SETTLE_SAMPLES if imu is not None else 0
    sc = protocol.scenario(custom_case(plant)).replace(
        sensors=sensors, disturbance=(), duration=(settle + 2) * protocol.sampling_period,
        initial_state=(0.0,) * 6, fall_angle=math.pi, imu=imu,
    )  # fmt: skip
    inner, motor_nominal = unwrap_drive(controller, sc)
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
        loop_start(L0, carry)
        states, ys = np.empty((settle + 1, 8)), np.empty((settle, 5))
        us, sigs = np.empty((settle, 2)), np.empty((settle, k.N_SIGNALS_ALL))
        run_loop(L0, C, None, None, carry, mem, states, ys, us, sigs)
    else:
        mem[k.M_COUNT] = 100.0
    # One sample, not the first (no reset).
    return window(max(settle, 1), 1), C, carry, mem


def loop_jacobian(controller: CompiledController, params: RobotParams | None = None, *,
                  eps: float = 1e-6) -> np.ndarray:  # fmt: skip
    """Jacobian of the sampled loop's one-period map at the upright equilibrium.

    The map is the simulator's own loop linearised by
    :func:`mwip.analysis.linearise.sampled_loop_jacobian`
    (encoders differenced over Ts, unquantised; the controller with its memory; RK4 at
    Ts/5, zero-order hold, no delay; flat ground, no noise), read on the plant's 6
    coordinates and rates, the previous encoder readings (2) and the controller memory
    (the other carried entries do not act on these without an actuation delay). The
    modes of absolute wheel angle and heading, which no controller here observes except
    through the memory, appear as eigenvalues at exactly 1 and are removed by
    :func:`loop_eigenvalues`.
    """
    from mwip.sim.slots import K_PREV_L, K_PREV_R

    Ts = controller.sampling_period
    protocol = Protocol(sampling_period=Ts, substep=Ts / 5, pushes=())
    lin = sampled_loop_jacobian(controller, params or RobotParams.reference(), protocol, eps)
    where = {slot: i for i, slot in enumerate(lin.carry)}
    rows = [where[i] for i in (0, 1, 2, 3, 4, 5, K_PREV_R, K_PREV_L)]
    n_carry = len(lin.carry)
    rows += [n_carry + i for i, m in enumerate(lin.memory) if m < controller.memory_size]
    return lin.J[np.ix_(rows, rows)]


def loop_eigenvalues(controller: CompiledController, params: RobotParams | None = None,
                     *, drop_unit: int = 2) -> np.ndarray:  # fmt: skip
    """Return the eigenvalues of :func:`loop_jacobian`, sorted by decreasing magnitude.

    Left out are the memory entries the controller does not use (they map to themselves)
    and the ``drop_unit`` eigenvalues closest to 1 (absolute wheel angle and heading, see
    there).
    """
    J = loop_jacobian(controller, params)
    # Memory entries this controller never uses map to themselves and touch nothing.
    n = J.shape[0]
    idle = [
        j
        for j in range(8, n)
        if np.array_equal(J[:, j], np.eye(n)[j]) and np.array_equal(J[j], np.eye(n)[j])
    ]
    keep = [j for j in range(n) if j not in idle]
    eig = np.linalg.eigvals(J[np.ix_(keep, keep)])
    if drop_unit:
        order = np.argsort(np.abs(eig - 1.0))
        eig = np.delete(eig, order[:drop_unit])
    return eig[np.argsort(-np.abs(eig))]


def spectral_radius(controller: CompiledController, params: RobotParams | None = None) -> float:
    """Largest ``|eigenvalue|`` of the sampled loop (:func:`loop_eigenvalues`)."""
    return float(np.max(np.abs(loop_eigenvalues(controller, params))))

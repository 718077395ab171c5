"""Robots as built: preset robots with their motors, IMU and encoders, sources stated.

Each preset is the rigid robot (:class:`RobotParams`, rotor inertia and gear ratio
included), one :class:`MotorParams` for both wheels, an :class:`IMUParams` and the
encoder. Every number says where it comes from in ``sources``; "assumed" marks the ones
no source gives. ``mwip cases`` prints them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mwip.errors import ParameterError
from mwip.plant.motor import MotorParams
from mwip.plant.params import RobotParams
from mwip.plant.sensors import IMUParams, encoder_resolution

__all__ = ["RobotPreset", "ROBOTS", "get_robot"]


@dataclass(frozen=True)
class RobotPreset:
    """A robot as built.

    Attributes
    ----------
    name, title : str
    params : RobotParams
        The rigid robot with ``rotor_inertia`` and ``gear_ratio``.
    motor : MotorParams
        Each wheel's motor and driver.
    imu : IMUParams
    accelerometer : bool
        Whether the robot has an accelerometer (False: gyro only).
    encoder_cpr : int
        Encoder counts per revolution of the shaft it sits on (after decoding).
    encoder_on_motor_shaft : bool
    sources : tuple of str
        Where each group of numbers comes from.
    """

    name: str
    title: str
    params: RobotParams
    motor: MotorParams
    imu: IMUParams
    accelerometer: bool
    encoder_cpr: int
    encoder_on_motor_shaft: bool
    sources: tuple[str, ...]

    @property
    def encoder_resolution(self) -> float:
        """Wheel angle relative to the body per count (rad)."""
        return encoder_resolution(
            self.encoder_cpr,
            gear_ratio=self.params.gear_ratio,
            on_motor_shaft=self.encoder_on_motor_shaft,
        )

    @property
    def counts_per_wheel_rev(self) -> float:
        """Encoder counts per wheel revolution."""
        return 2.0 * math.pi / self.encoder_resolution

    @property
    def stall_torque(self) -> float:
        """Wheel torque (N m) of each motor at full duty against stalled wheels."""
        return self.motor.stall_torque(self.params.gear_ratio)


def _pololu_37d_30() -> MotorParams:
    """Pololu 30:1 Metal Gearmotor 37Dx68L mm 12 V with 64 CPR encoder (item #4752).

    Datasheet values at 12 V: no-load 330 rpm and 0.2 A, stall 5.5 A and 14 kg cm
    (1.373 N m). Derived: R = 12 / 5.5; K_b from the no-load point,
    (12 - R 0.2) / (330 rpm x 30) = 0.01115 V s/rad, K_t = K_b (SI); Coulomb friction
    K_t x 0.2 A at the motor shaft; gear efficiency = stall torque / (30 K_t 5.5 A) = 0.75.
    """
    V = 12.0
    R = V / 5.5
    w_no_load = 330.0 * 30.0 * 2.0 * math.pi / 60.0  # motor shaft, rad/s
    Kb = (V - R * 0.2) / w_no_load
    stall_torque = 14.0 * 9.80665 / 100.0  # kg cm -> N m
    return MotorParams(
        supply_voltage=V,
        resistance=R,
        torque_constant=Kb,
        back_emf_constant=Kb,
        inductance=0.0,
        gear_efficiency=stall_torque / (30.0 * Kb * 5.5),
        coulomb_friction=Kb * 0.2,
        coulomb_speed=5.0,
        supply_resistance=0.05,
    )


def _presets() -> dict[str, RobotPreset]:
    ref = RobotParams.reference().replace(rotor_inertia=3.0e-6, gear_ratio=30.0)
    reference = RobotPreset(
        name="reference-gearmotor",
        title="Reference robot with 12 V 30:1 gearmotors and an MPU-6050-class IMU",
        params=ref,
        motor=_pololu_37d_30(),
        imu=IMUParams(
            position=(0.0, 0.0, 0.10),
            accel_noise=0.039,
            accel_bias=(0.05, 0.0, 0.0),
            gyro_noise=8.7e-4,
            gyro_bias=(0.0, 0.005, 0.0),
            gyro_bias_walk=1e-4,
        ),
        accelerometer=True,
        encoder_cpr=64,
        encoder_on_motor_shaft=True,
        sources=(
            "robot: RobotParams.reference() (the project's reference robot, Case 0)",
            "motor: Pololu 30:1 Metal Gearmotor 37Dx68L mm 12V with 64 CPR Encoder (#4752) "
            "product page: 330 rpm and 0.2 A no load, 5.5 A and 14 kg cm stall at 12 V; "
            "R, K_t = K_b, Coulomb friction (K_t x no-load current) and gear efficiency "
            "(0.75) derived from them (mwip.plant.robots._pololu_37d_30)",
            "rotor_inertia 3e-6 kg m^2: assumed (Pololu publishes none): steel cylinder "
            "22 mm x 25 mm, m r^2/2 = 4.5e-6, reduced for the slots; order of magnitude only",
            "inductance 0 (algebraic current): assumed; L/R of a motor this size is well "
            "below the 5 ms period",
            "supply_resistance 0.05 ohm: assumed (a small 12 V pack)",
            "encoder: 64 counts per motor revolution (both edges of both channels), "
            "x 30 = 1920 per wheel revolution (same product page)",
            "IMU: InvenSense MPU-6000/6050 product specification rev. 3.4: gyro total "
            "RMS noise 0.05 deg/s at 100 Hz bandwidth (8.7e-4 rad/s), accelerometer noise "
            "density 400 ug/sqrt(Hz) x sqrt(100 Hz) = 0.039 m/s^2; residual biases after a "
            "level calibration (0.05 m/s^2 forward, 0.005 rad/s pitch) and the bias walk "
            "1e-4 rad/s/sqrt(s): assumed; mounted 0.10 m up the body axis: assumed",
        ),
    )
    # NXTway-GS (Yamamoto, "NXTway-GS ... Controller Design", 2008): W body width = wheel
    # distance, D depth, H height, L = H / 2 the CoM height, Jpsi = M L^2 / 3,
    # Jphi = M (W^2 + D^2) / 12, Jw = m R^2 / 2.
    M, m, R, W, D, H = 0.6, 0.03, 0.04, 0.14, 0.04, 0.144
    L = H / 2.0
    nxt = RobotParams(
        mb=M, mw=m, r=R, b=W / 2.0, l=L, g=9.81,
        Ixx=M * (W**2 + H**2) / 12.0,
        Iyy=M * L**2 / 3.0,
        Izz=M * (W**2 + D**2) / 12.0,
        Iwa=m * R**2 / 2.0,
        Iwd=m * R**2 / 4.0,
        Dw=0.0, Db=0.0022,
        rotor_inertia=1e-5, gear_ratio=1.0,
    )  # fmt: skip
    nxtway = RobotPreset(
        name="nxtway-gs",
        title="LEGO NXTway-GS (Yamamoto's model document)",
        params=nxt,
        motor=MotorParams(
            supply_voltage=1.089 * 8.0 - 0.625,
            resistance=6.69,
            torque_constant=0.317,
            back_emf_constant=0.468,
        ),
        imu=IMUParams(position=(0.0, 0.0, 0.1), gyro_noise=0.005),
        accelerometer=False,
        encoder_cpr=360,
        encoder_on_motor_shaft=False,
        sources=(
            "Yorihisa Yamamoto, NXTway-GS (Self-Balancing Two-Wheeled Robot) Controller "
            "Design, MathWorks/Cybernet, 2008: wheel m = 0.03 kg, R = 0.04 m, "
            "Jw = m R^2/2; body M = 0.6 kg, W = 0.14 m (wheel distance: b = W/2), "
            "D = 0.04 m, H = 0.144 m (body height; the CoM is at L = H/2 = 0.072 m), "
            "Jpsi = M L^2/3 (Iyy), Jphi = M (W^2 + D^2)/12 (Izz); motor Jm = 1e-5 kg m^2, "
            "Rm = 6.69 ohm, Kb = 0.468 V s/rad, Kt = 0.317 N m/A, n = 1; fm = 0.0022 "
            "(viscous body-motor friction: Db), fw = 0 (Dw); encoder 360 counts/rev on "
            "the motor output (the wheel)",
            "Ixx = M (W^2 + H^2)/12 (a solid box) and Iwd = m R^2/4 (thin disc): assumed, "
            "not in the source (its model has no roll)",
            "supply_voltage 8.087 V: the document's PWM-to-voltage relation "
            "0.001089 V_B - 0.625 V at an 8 V battery (V_B in mV), as reproduced in public "
            "implementations; gear efficiency 1, no Coulomb friction, L = 0: the source's "
            "lumped Kt and fm carry them",
            "gyro: HiTechnic gyro sensor (pitch only), noise 0.005 rad/s assumed; no "
            "accelerometer (the source integrates the gyro with an offset tracker)",
            "the source's rotor energy is 1/2 n^2 Jm (psi' - theta')^2; mwip uses the "
            "exact 1/2 Jm (theta' + n (psi' - theta'))^2 (docs/rotor.md)",
        ),
    )
    return {p.name: p for p in (reference, nxtway)}


#: The preset robots by name.
ROBOTS: dict[str, RobotPreset] = _presets()


def get_robot(name: str) -> RobotPreset:
    """Return the preset called ``name`` (see :data:`ROBOTS`).

    Parameters
    ----------
    name : str
        The preset's name, a key of :data:`ROBOTS`.

    Returns
    -------
    RobotPreset
        The preset.
    """
    try:
        return ROBOTS[name]
    except KeyError:
        raise ParameterError(
            f"unknown robot {name!r}; choose one of: {', '.join(ROBOTS)}"
        ) from None

"""The robot in MuJoCo (extra ``mwip[mujoco]``).

MJCF generated from :class:`~mwip.RobotParams`, and the sampled-data loop of
:func:`mwip.simulate` run on it.

MuJoCo is an independent engine: it integrates Newton-Euler dynamics of three rigid
bodies (body on a free joint, two wheels on hinges) with contacts against the ground,
where :mod:`mwip.plant.model` integrates the paper's reduced 3-DOF equations (1)-(4) with the
rolling constraints built in. Agreement between the two checks the model's derivation
(and the slope extension of ``docs/slope.md``); what MuJoCo adds is what the paper's
model leaves out: a roll degree of freedom held by two soft contacts, contact
compliance and (with a finite friction coefficient) wheel slip.

The generated model (``mjcf``):

- ``chassis``: a free body whose frame origin is the axle midpoint, x forward, y the
  axle (left), z up along the body; CoM ``l`` above the axle, mass ``mb``, principal
  inertias ``Ixx, Iyy, Izz`` about the CoM (``<inertial>``, never inferred from geoms).
- ``wheel_r`` at ``y = -b``, ``wheel_l`` at ``y = +b``: hinges about y with damping
  ``Db`` (the body-wheel bearing of (2)), mass ``mw``, inertia ``Iwa`` about the axle
  and ``Iwd`` about a diameter. The collision geom is a sphere of radius ``r``: its one
  contact lies straight below the wheel centre along the ground normal, at distance
  ``b`` from the midpoint, as for the paper's thin wheels; a cylinder would touch along
  a line, with two or more contacts that scrub when the robot turns. The cylinders
  drawn are visual only.
- motors ``u_r``, ``u_l`` on the hinges: torque on the wheel, its reaction on the body.
- with ``rotor_inertia`` J_m > 0 (docs/rotor.md), a motor rotor per wheel: ``rotor_r``,
  ``rotor_l`` on hinges about the body's y axis, coupled to the wheel hinges by a joint
  equality ``rotor angle = N x hinge angle`` (the gearbox; N = ``gear_ratio``), inertia
  J_m about the spin axis. Their frames sit at the body's CoM, so the rotors' mass and
  transverse inertias (which docs/rotor.md counts in ``mb``, ``Ixx``, ``Izz``) are taken
  off the body's: mass ``ROTOR_MASS_FRACTION x mb`` each, transverse inertia J_m / 2
  (the least a real body may have, A + B >= C), so the robot's total mass, CoM and
  inertia stay ``RobotParams``'. The wheel torque ``u`` is still applied on the hinge:
  its virtual work is the model's ``u d(psi_i - theta)``; the gear passes it to the
  rotor without work. The rotor's spin energy ``1/2 J_m (phi' + N (psi_i' - theta'))^2``
  is then MuJoCo's own, an independent check of docs/rotor.md's terms
  (``tests/mujoco/test_mujoco_plant.py``).
- the ground: a plane through the origin, tilted by ``slope`` about the world y axis
  (rising along +x); condim 3 (Coulomb friction in the tangent plane, no torsional or
  rolling friction: the paper's point contact).
- ``Dw`` (wheel-ground viscous friction of (2)) acts on each wheel's spin relative to
  the heading frame, which is its inertial angular velocity about the axle: an actuator
  with a site transmission on the axle (its velocity is exactly that rate) and an affine
  bias ``-Dw x velocity``, so MuJoCo evaluates it at every integrator stage (a force set
  once per step would make the integration first order).
- pushes (``tau_ext`` on the rows of (1)) as forces with the same virtual work on any
  rolling motion: ``tau_psi / 2`` on each hinge, ``tau_psi + tau_theta`` about the axle
  on the body (actuator ``push_pitch``), ``tau_alpha - delta'(alpha)(tau_psi +
  tau_theta)`` about the ground normal on the body.

Contact and integration settings (``MujocoOptions``; reasons from the MuJoCo XML
reference and Computation chapter, measured in ``docs/mujoco.md``): MuJoCo's constraints
are soft, so a contact below its friction limit still creeps and the wheel sinks a
little into the ground. ``solref`` time constant at twice the timestep (the smallest
MuJoCo's ``refsafe`` flag allows) with critical damping makes the contact as stiff as the
step permits: penetration of micrometres, and a residual against the model that shrinks
with the step. ``cone="elliptic"`` with ``impratio = 10`` makes the friction rows
"harder" than the normal one (the reference's advice against slip; not recommended with
pyramidal cones). ``friction = 1`` (rubber on a floor). ``integrator="RK4"`` at 0.5 ms:
with the friction inside MuJoCo's force evaluation, RK4 converges at about second order
(Euler: first). The residuals are bounded by ``tests/mujoco/test_mujoco_plant.py``.

State mapping (conventions of :mod:`mwip.plant.model`): the plane frame P has P.x uphill,
P.y across, P.z the normal; the heading h = axle x normal; ``alpha`` is the angle of h
from P.x about the normal (unwrapped), ``phi`` the body's pitch from the normal in the
pitch plane, ``theta = phi - delta(alpha)``, ``psi = mean hinge angle + theta`` (the
hinge angle is the motor angle ``psi_i - theta`` that the encoders read), ``x, y`` the
axle midpoint in P.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from mwip._validate import real_number, whole_number
from mwip.errors import ControllerError, ParameterError
from mwip.plant._kernels import slope_terms
from mwip.plant.model import STATE_NAMES
from mwip.plant.params import RobotParams
from mwip.sim.loop import register_plant

__all__ = [
    "MujocoOptions",
    "mjcf",
    "MujocoPlant",
    "simulate_mujoco",
    "open_loop",
    "open_loop_residual",
    "OpenLoopResidual",
    "require_mujoco",
]

_PUSH = 4  # index of the push_pitch actuator in ctrl
#: Mass of each motor rotor body in the MJCF, as a fraction of ``mb`` (taken off the
#: body's; MuJoCo needs a moving body to have mass, its value does not matter).
ROTOR_MASS_FRACTION = 1e-3
_INSTALL = "pip install 'mwip[mujoco]' (or: pip install mujoco)"


def require_mujoco():
    """Return the ``mujoco`` module, or raise an ImportError that names the extra to install."""
    try:
        import mujoco
    except ImportError as exc:
        raise ImportError(f"the MuJoCo plant needs the mujoco package: {_INSTALL}") from exc
    return mujoco


_INTEGRATORS = ("Euler", "implicitfast", "implicit", "RK4")


@dataclass(frozen=True)
class MujocoOptions:
    """MuJoCo settings of the generated model (see the module docstring for why).

    Parameters
    ----------
    timestep : float
        MuJoCo step (s); must divide the scenario's ``substep``.
    friction : float
        Coulomb coefficient between wheel and ground (sliding; > 0).
    impratio : float
        Ratio of frictional to normal constraint impedance (elliptic cone), >= 1.
    contact_timeconst : float or None
        ``solref`` time constant of the wheel contacts (s); None: twice the timestep.
    noslip_iterations : int
        Iterations of MuJoCo's no-slip post-processing (0: off).
    integrator : str
        One of ``Euler``, ``implicitfast``, ``implicit`` (``RK4`` is refused: the loop
        applies forces between ``mj_step1`` and ``mj_step2``, which RK4 does not use).
    """

    timestep: float = 0.0005
    friction: float = 1.0
    impratio: float = 10.0
    contact_timeconst: float | None = None
    noslip_iterations: int = 0
    integrator: str = "RK4"

    def __post_init__(self) -> None:
        o = "MujocoOptions"
        real_number(o, "timestep", self.timestep, lo=0.0, lo_open=True, unit="s")
        real_number(o, "friction", self.friction, lo=0.0, lo_open=True)
        real_number(o, "impratio", self.impratio, lo=1.0)
        tc = self.contact_timeconst
        if tc is not None:
            real_number(o, "contact_timeconst", tc, lo=0.0, lo_open=True, unit="s", why="or None")
            if tc < 2.0 * self.timestep * (1 - 1e-9):
                raise ParameterError(
                    f"MujocoOptions.contact_timeconst = {tc!r}: must be >= 2 x timestep = "
                    f"{2 * self.timestep!r} s (or None)"
                )
        whole_number(o, "noslip_iterations", self.noslip_iterations, minimum=0)
        if self.integrator not in _INTEGRATORS:
            raise ParameterError(
                f"MujocoOptions.integrator = {self.integrator!r}: choose one of "
                f"{', '.join(_INTEGRATORS)}"
            )

    @property
    def timeconst(self) -> float:
        """The wheel contacts' ``solref`` time constant (s): the option, or twice the step."""
        return self.contact_timeconst if self.contact_timeconst is not None else 2 * self.timestep

    def replace(self, **changes) -> MujocoOptions:
        """Return a copy with some fields changed (validated again)."""
        allowed = {f.name for f in fields(self)}
        unknown = set(changes) - allowed
        if unknown:
            raise ParameterError(
                f"MujocoOptions has no field(s) {sorted(unknown)}; allowed: {', '.join(allowed)}"
            )
        return replace(self, **changes)


def _plane_frame(slope: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return P.x (uphill), P.y (across), P.z (normal) in world coordinates.

    The frame P is E turned by -slope about E.y (docs/slope.md, section 1).
    """
    s, c = math.sin(slope), math.cos(slope)
    return np.array([c, 0.0, s]), np.array([0.0, 1.0, 0.0]), np.array([-s, 0.0, c])


def _f(value: float) -> str:
    return f"{value:.17g}"


def _vec(v) -> str:
    return " ".join(_f(float(x)) for x in v)


def mjcf(params: RobotParams, slope: float = 0.0, *, options: MujocoOptions | None = None) -> str:
    """Write the robot and the ground as an MJCF document (text).

    Parameters
    ----------
    params : RobotParams
        Physical parameters (SI units).
    slope : float
        Ground inclination (rad), rising along world +x; ``|slope|`` < pi/2.
    options : MujocoOptions, optional

    Returns
    -------
    str
        MJCF that ``mujoco.MjModel.from_xml_string`` compiles. The robot stands upright
        at the origin; :class:`MujocoPlant` places it at a state.
    """
    if not isinstance(params, RobotParams):
        raise ParameterError(f"params must be a RobotParams, got {type(params).__name__}")
    if not abs(real_number("", "slope", slope, unit="rad")) < math.pi / 2:
        raise ParameterError(f"slope = {slope!r}: must be a finite angle in (-pi/2, pi/2) rad")
    o = options or MujocoOptions()
    p = params
    _, _, normal = _plane_frame(float(slope))
    # Drawn sizes only (no mass, no contact): a body box reaching 2 l, thin wheels.
    half_w = 0.75 * p.b
    half_depth = max(0.25 * p.l, 0.4 * p.r)
    wheel_half_width = min(0.15 * p.r, 0.2 * p.b)
    contact = (
        f'condim="3" friction="{_f(o.friction)} 0 0" solref="{_f(o.timeconst)} 1" '
        'solimp="0.9 0.95 0.001 0.5 2"'
    )
    wheels = []
    for name, side in (("wheel_r", -1.0), ("wheel_l", 1.0)):
        wheels.append(
            f"""      <body name="{name}" pos="0 {_f(side * p.b)} 0">
        <joint name="{name}" type="hinge" axis="0 1 0" damping="{_f(p.Db)}"/>
        <inertial pos="0 0 0" mass="{_f(p.mw)}" diaginertia="{_vec((p.Iwd, p.Iwa, p.Iwd))}"/>
        <site name="{name}_axle" pos="0 0 0" size="{_f(0.2 * p.r)}" group="4"/>
        <geom name="{name}_contact" type="sphere" size="{_f(p.r)}" {contact}
              group="3" rgba="0 0 0 0"/>
        <geom name="{name}_tyre" type="cylinder" size="{_f(p.r)} {_f(wheel_half_width)}"
              zaxis="0 1 0" contype="0" conaffinity="0" rgba="0.15 0.15 0.15 1"/>
        <geom name="{name}_spoke" type="box" size="{_f(0.8 * p.r)} {_f(wheel_half_width * 1.05)}
              {_f(0.08 * p.r)}" contype="0" conaffinity="0" rgba="0.85 0.85 0.85 1"/>
      </body>"""
        )
    wheel_xml = "\n".join(wheels)
    body_mass, body_inertia, rotor_xml, gear_xml = _rotors(p, contact_timeconst=o.timeconst)
    return f"""<mujoco model="mwip">
  <!-- Generated by mwip.mujoco.plant.mjcf from RobotParams; SI units, radians. -->
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{_f(o.timestep)}" gravity="0 0 {_f(-p.g)}" integrator="{o.integrator}"
          cone="elliptic" impratio="{_f(o.impratio)}" noslip_iterations="{o.noslip_iterations}"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="plane" size="0 0 1" zaxis="{_vec(normal)}" {contact}
          rgba="0.8 0.8 0.75 1"/>
    <body name="chassis" pos="0 0 {_f(p.r)}">
      <freejoint name="root"/>
      <site name="chassis_axle" pos="0 0 0" size="{_f(0.2 * p.r)}" group="4"/>
      <inertial pos="0 0 {_f(p.l)}" mass="{_f(body_mass)}" diaginertia="{_vec(body_inertia)}"/>
      <geom name="body" type="box" size="{_f(half_depth)} {_f(half_w)} {_f(p.l)}"
            pos="0 0 {_f(p.l)}" contype="0" conaffinity="0" rgba="0.2 0.45 0.8 1"/>
{wheel_xml}{rotor_xml}
    </body>
  </worldbody>{gear_xml}
  <actuator>
    <motor name="u_r" joint="wheel_r" gear="1"/>
    <motor name="u_l" joint="wheel_l" gear="1"/>
    <!-- Dw: torque -Dw w about each axle, w = the wheel's inertial angular velocity about
         its axle (a site transmission's velocity), re-evaluated at every integrator stage. -->
    <general name="Dw_r" site="wheel_r_axle" gear="0 0 0 0 1 0" gainprm="0" biastype="affine"
             biasprm="0 0 {_f(-p.Dw)}"/>
    <general name="Dw_l" site="wheel_l_axle" gear="0 0 0 0 1 0" gainprm="0" biastype="affine"
             biasprm="0 0 {_f(-p.Dw)}"/>
    <!-- Pushes: torque about the body's own axle (the pitch part of tau_ext). -->
    <general name="push_pitch" site="chassis_axle" gear="0 0 0 0 1 0"/>
  </actuator>
</mujoco>
"""


def _rotors(p: RobotParams, *, contact_timeconst: float):
    """Split the rotors off the body: (body mass, body inertia, rotor bodies, gear equalities).

    The body's mass and inertia without the rotors, and the MJCF of the rotor bodies and
    of the gear equalities (empty without rotor inertia); see the module docstring.
    """
    if p.rotor_inertia == 0.0:
        return p.mb, (p.Ixx, p.Iyy, p.Izz), "", ""
    jm = p.rotor_inertia
    jt = 0.5 * jm
    m_rotor = ROTOR_MASS_FRACTION * p.mb
    inertia = (p.Ixx - 2.0 * jt, p.Iyy, p.Izz - 2.0 * jt)
    a, b, c = inertia
    if min(inertia) <= 0.0 or a + b < c or a + c < b or b + c < a:
        raise ParameterError(
            f"rotor_inertia = {jm!r}: the MuJoCo model takes the rotors' transverse inertia "
            f"(J_m / 2 each) off Ixx and Izz, which leaves ({a:.4g}, {b:.4g}, {c:.4g}) kg m^2, "
            "not a rigid body's; the rotors cannot be this large for this body"
        )
    rotors, gears = [], []
    for name in ("r", "l"):
        rotors.append(
            f"""
      <body name="rotor_{name}" pos="0 0 {_f(p.l)}">
        <joint name="rotor_{name}" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="{_f(m_rotor)}" diaginertia="{_vec((jt, jm, jt))}"/>
      </body>"""
        )
        gears.append(
            f"""
    <joint name="gear_{name}" joint1="rotor_{name}" joint2="wheel_{name}"
           polycoef="0 {_f(p.gear_ratio)} 0 0 0" solref="{_f(contact_timeconst)} 1"
           solimp="0.99 0.999 0.001 0.5 2"/>"""
        )
    gear_xml = "\n  <equality>" + "".join(gears) + "\n  </equality>"
    return p.mb - 2.0 * m_rotor, inertia, "".join(rotors), gear_xml


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class MujocoPlant:
    """A MuJoCo model of the robot.

    With the state, input and sensor mapping of :mod:`mwip.plant.model`.

    Parameters
    ----------
    params : RobotParams
    slope : float
        Ground inclination (rad).
    options : MujocoOptions, optional
    """

    def __init__(
        self, params: RobotParams, slope: float = 0.0, *, options: MujocoOptions | None = None
    ):
        mujoco = require_mujoco()
        self._mj = mujoco
        self.params = params
        self.slope = float(slope)
        self.options = options or MujocoOptions()
        self.xml = mjcf(params, self.slope, options=self.options)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")
        self._wheels = tuple(
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("wheel_r", "wheel_l")
        )
        joints = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ("wheel_r", "wheel_l")
        ]
        self._qpos_h = np.array([m.jnt_qposadr[j] for j in joints])
        self._qvel_h = np.array([m.jnt_dofadr[j] for j in joints])
        rotors = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ("rotor_r", "rotor_l")
        ]
        have_rotors = rotors[0] >= 0
        self._qpos_rotor = np.array([m.jnt_qposadr[j] for j in rotors] if have_rotors else [])
        self._qvel_rotor = np.array([m.jnt_dofadr[j] for j in rotors] if have_rotors else [])
        self._qpos_rotor = self._qpos_rotor.astype(int)
        self._qvel_rotor = self._qvel_rotor.astype(int)
        self._ex, self._ey, self._n = _plane_frame(self.slope)
        self._plane = np.column_stack([self._ex, self._ey, self._n])
        self._alpha = 0.0
        self._pushed = False
        self._k = params.b / params.r

    @property
    def time(self) -> float:
        """MuJoCo's simulated time (s) since :meth:`set_state`."""
        return float(self.data.time)

    # --- state ------------------------------------------------------------------------
    def set_state(self, state) -> None:
        """Place the robot at the 6- or 8-entry state of :mod:`mwip.plant.model`, time 0.

        Rolling without slip, both wheels on the ground, no roll.
        """
        s = np.zeros(8)
        given = np.asarray(state, dtype=np.float64)
        s[: given.size] = given
        psi, theta, alpha, psi_d, theta_d, alpha_d, x, y = s
        p = self.params
        delta, d1, _ = slope_terms(self.slope, alpha)
        phi = theta + delta
        heading = self._plane @ _rot_z(alpha)
        R = heading @ _rot_y(phi)
        axle = heading[:, 1]
        mj = self._mj
        d = self.data
        mj.mj_resetData(self.model, d)
        quat = np.empty(4)
        mj.mju_mat2Quat(quat, R.ravel())
        d.qpos[0:3] = x * self._ex + y * self._ey + p.r * self._n
        d.qpos[3:7] = quat
        k = self._k
        d.qpos[self._qpos_h] = (psi + k * alpha - theta, psi - k * alpha - theta)
        d.qvel[0:3] = p.r * (psi_d + d1 * alpha_d) * heading[:, 0]
        omega = alpha_d * self._n + (theta_d + d1 * alpha_d) * axle
        d.qvel[3:6] = R.T @ omega
        d.qvel[self._qvel_h] = (psi_d + k * alpha_d - theta_d, psi_d - k * alpha_d - theta_d)
        if self._qpos_rotor.size:  # the gears: rotor = N x hinge
            n_gear = p.gear_ratio
            d.qpos[self._qpos_rotor] = n_gear * d.qpos[self._qpos_h]
            d.qvel[self._qvel_rotor] = n_gear * d.qvel[self._qvel_h]
        self._alpha = alpha
        mj.mj_forward(self.model, d)

    def _frame(self):
        R = np.empty(9)
        self._mj.mju_quat2Mat(R, self.data.qpos[3:7])
        return R.reshape(3, 3)

    def state(self) -> np.ndarray:
        """Return the 8-state of :mod:`mwip.plant.model` read from MuJoCo's qpos/qvel."""
        d = self.data
        R = self._frame()
        axle, up = R[:, 1], R[:, 2]
        n = self._n
        h = np.cross(axle, n)
        h /= np.linalg.norm(h)
        wrapped = math.atan2(h @ self._ey, h @ self._ex)
        turns = round((self._alpha - wrapped) / (2 * math.pi))
        alpha = wrapped + 2 * math.pi * turns
        self._alpha = alpha
        phi = math.atan2(up @ h, up @ n)
        delta, d1, _ = slope_terms(self.slope, alpha)
        theta = phi - delta
        omega = R @ d.qvel[3:6]
        alpha_d = float(omega @ n)
        theta_d = float(omega @ axle) - d1 * alpha_d
        qh = d.qpos[self._qpos_h]
        vh = d.qvel[self._qvel_h]
        pos = d.qpos[0:3]
        return np.array(
            [
                0.5 * (qh[0] + qh[1]) + theta,
                theta,
                alpha,
                0.5 * (vh[0] + vh[1]) + theta_d,
                theta_d,
                alpha_d,
                float(pos @ self._ex),
                float(pos @ self._ey),
            ]
        )

    def sensor_state(self) -> np.ndarray:
        """Return the 8-state whose sensor readings (``mwip.sim._kernels.measure``) are MuJoCo's.

        The encoders read the hinge angles and the gyro the body's pitch rate about the
        axle. With slip, the hinge difference is not ``2 (b/r) alpha``; this state has
        ``alpha`` from the hinges (what the robot's odometry sees), ``psi`` the mean
        hinge plus tilt, and the pitch rate kept.
        """
        s = self.state()
        d = self.data
        qh = d.qpos[self._qpos_h]
        vh = d.qvel[self._qvel_h]
        k = self._k
        R = self._frame()
        pitch_rate = float((R @ d.qvel[3:6]) @ R[:, 1])
        alpha_enc = (qh[0] - qh[1]) / (2 * k)
        alpha_enc_d = (vh[0] - vh[1]) / (2 * k)
        _, d1, _ = slope_terms(self.slope, alpha_enc)
        theta_d = pitch_rate - d1 * alpha_enc_d
        out = s.copy()
        out[0] = 0.5 * (qh[0] + qh[1]) + s[1]
        out[2] = alpha_enc
        out[3] = 0.5 * (vh[0] + vh[1]) + theta_d
        out[4] = theta_d
        out[5] = alpha_enc_d
        return out

    # --- dynamics ---------------------------------------------------------------------
    def step(self, torque, tau_ext=(0.0, 0.0, 0.0)) -> None:
        """Advance one MuJoCo step with motor torques ``[u_r, u_l]`` (N m).

        ``tau_ext``: external generalised torques (N m, on the psi, theta, alpha rows of
        (1)).
        """
        mj = self._mj
        m, d = self.model, self.data
        d.ctrl[0] = torque[0]
        d.ctrl[1] = torque[1]
        t1, t2, t3 = tau_ext
        if t1 or t2 or t3 or self._pushed:
            # Forces whose virtual work on any rolling motion is t1 dpsi + t2 dtheta +
            # t3 dalpha, with psi = mean hinge + theta and theta = phi - delta(alpha).
            _, d1, _ = slope_terms(self.slope, self._alpha)
            d.qfrc_applied[self._qvel_h] = 0.5 * t1
            d.ctrl[_PUSH] = t1 + t2
            d.xfrc_applied[self._body, 3:6] = (t3 - d1 * (t1 + t2)) * self._n
            self._pushed = bool(t1 or t2 or t3)
        mj.mj_step(m, d)

    def contact_slip(self) -> np.ndarray:
        """Speed (m/s) of each wheel's contact point over the ground, [right, left]."""
        mj = self._mj
        out = np.zeros(2)
        vel = np.zeros(6)
        for i, body in enumerate(self._wheels):
            mj.mj_objectVelocity(self.model, self.data, mj.mjtObj.mjOBJ_BODY, body, vel, 0)
            omega, v = vel[:3], vel[3:]
            out[i] = np.linalg.norm(v + np.cross(omega, -self.params.r * self._n))
        return out


def open_loop(
    params: RobotParams,
    state,
    torque=(0.0, 0.0),
    *,
    duration: float = 0.5,
    slope: float = 0.0,
    options: MujocoOptions | None = None,
    sample_period: float = 0.005,
) -> tuple[np.ndarray, np.ndarray]:
    """Run MuJoCo from ``state`` with constant motor torques (no controller).

    Returns
    -------
    time : ndarray (s), state : ndarray (n, 8) in the conventions of :mod:`mwip.plant.model`.
    """
    plant = MujocoPlant(params, slope, options=options)
    plant.set_state(state)
    dt = plant.options.timestep
    per = _whole(sample_period, dt, "sample_period", "MujocoOptions.timestep")
    n = int(round(duration / sample_period))
    states = [plant.state()]
    for _ in range(n):
        for _ in range(per):
            plant.step(torque)
        states.append(plant.state())
    return np.arange(n + 1) * sample_period, np.array(states)


@dataclass(frozen=True)
class OpenLoopResidual:
    """Largest difference between MuJoCo and :mod:`mwip.plant.model` over an open-loop run.

    ``horizon`` (s) is where the comparison stopped: the run's duration, or the first
    sample at which the model's tilt passed ``fall_angle`` (beyond it the wheels may
    leave the ground in MuJoCo, which the model does not allow). ``error`` maps each
    state name to the largest absolute difference (rad, rad/s, m).
    """

    horizon: float
    error: dict[str, float]
    peak_tilt: float


def open_loop_residual(
    params: RobotParams,
    state,
    torque=(0.0, 0.0),
    *,
    duration: float = 0.5,
    slope: float = 0.0,
    fall_angle: float = math.radians(60.0),
    options: MujocoOptions | None = None,
    sample_period: float = 0.005,
) -> OpenLoopResidual:
    """Run MuJoCo and the model (1)-(4) from ``state`` with constant motor torques.

    The two are compared at every ``sample_period``.

    The model side is integrated by scipy's DOP853 at rtol 1e-11 (an integrator
    independent of both the simulator's RK4 and MuJoCo's).
    """
    from scipy.integrate import solve_ivp

    from mwip.plant.model import state_derivative

    s0 = np.zeros(8)
    given = np.asarray(state, dtype=np.float64)
    s0[: given.size] = given
    t, mj_states = open_loop(
        params, s0, torque, duration=duration, slope=slope, options=options,
        sample_period=sample_period,
    )  # fmt: skip
    sol = solve_ivp(
        lambda _t, s: state_derivative(params, s, torque, slope=slope),
        (0.0, float(t[-1])), s0, t_eval=t, method="DOP853", rtol=1e-11, atol=1e-12,
    )  # fmt: skip
    ref = sol.y.T
    beyond = np.nonzero(np.abs(ref[:, 1]) > fall_angle)[0]
    n = int(beyond[0]) if beyond.size else len(t)
    diff = np.abs(mj_states[:n] - ref[:n]).max(axis=0)
    return OpenLoopResidual(
        horizon=float(t[n - 1]),
        error=dict(zip(STATE_NAMES, (float(v) for v in diff), strict=True)),
        peak_tilt=float(np.abs(ref[:n, 1]).max()),
    )


def _whole(long: float, short: float, long_name: str, short_name: str) -> int:
    ratio = long / short
    if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
        raise ParameterError(
            f"{short_name} = {short!r} s must divide {long_name} = {long!r} s a whole number "
            "of times"
        )
    return int(round(ratio))


def simulate_mujoco(
    controller, scenario=None, /, *, options: MujocoOptions | None = None, **changes
):
    """Run ``controller`` in the sampled-data loop of :func:`mwip.simulate` on MuJoCo.

    Same protocol as :func:`mwip.simulate`: sensors (noise from the scenario's seed,
    quantised encoders on the hinge angles, gyro on the body's pitch rate), torque
    limit, actuation delay, pushes (as generalised torques on the rows of (1)), fall and
    divergence detection; the result has the same fields and state conventions.

    Parameters
    ----------
    controller
        Any controller :func:`mwip.simulate` accepts.
    scenario : Scenario, optional
    options : MujocoOptions, optional
        ``timestep`` must divide ``scenario.substep``.
    **changes
        Fields of :class:`~mwip.Scenario` to override.

    Returns
    -------
    SimulationResult
        As :func:`mwip.simulate`'s; ``signals`` also holds ``wheel_slip_r`` and
        ``wheel_slip_l``, the speed (m/s) of each wheel's contact point over the ground
        at the sample instants (0 for rolling without slip).
    """
    from mwip.sim import _kernels as loop_kernels
    from mwip.sim.inputs import NoiseStream
    from mwip.sim.result import SimulationResult, status_message
    from mwip.sim.scenario import Scenario, delay_split, require_exact_grid, sample_disturbance
    from mwip.sim.slots import CODE_COMPLETED, CODE_DIVERGED, CODE_FELL, STATUS_NAMES

    scenario = scenario or Scenario()
    if changes:
        scenario = scenario.replace(**changes)
    require_exact_grid(scenario, "the MuJoCo plant")
    ts = getattr(controller, "sampling_period", None)
    if ts is not None and not math.isclose(ts, scenario.sampling_period, rel_tol=1e-9):
        raise ParameterError(
            f"controller {getattr(controller, 'name', controller)!r} was built for a sampling "
            f"period of {ts!r} s but the scenario samples every {scenario.sampling_period!r} s"
        )
    for attr in ("reset", "step"):
        if not callable(getattr(controller, attr, None)):
            raise ParameterError(
                f"controller {controller!r} has no {attr}() method; a controller needs "
                "reset(y0) -> memory and step(memory, y) -> (torque, memory)"
            )
    options = options or MujocoOptions()
    dt = options.timestep
    _whole(scenario.substep, dt, "Scenario.substep", "MujocoOptions.timestep")
    per = _whole(scenario.sampling_period, dt, "Scenario.sampling_period", "MujocoOptions.timestep")
    periods, rest = delay_split(int(round(scenario.actuation_delay / dt)), per)
    plant = MujocoPlant(scenario.params, scenario.slope, options=options)
    plant.set_state(scenario.initial_state)

    P = scenario.params.to_array()
    Ts = scenario.sampling_period
    n_steps = scenario.n_steps
    cpr = scenario.sensors.encoder_cpr
    res = 2.0 * math.pi / cpr if cpr > 0 else 0.0
    noise = NoiseStream(scenario).take(n_steps)  # the same draws as simulate()
    t_mid = (np.arange(n_steps * per) + 0.5) * dt
    D = sample_disturbance(scenario.disturbance, t_mid)
    limit = scenario.torque_limit

    states = np.full((n_steps + 1, 8), np.nan)
    ys = np.full((n_steps, 5), np.nan)
    us = np.full((n_steps, 2), np.nan)
    states[0] = plant.state()
    sensed = tuple(plant.sensor_state())
    prev_r, prev_l = loop_kernels.initial_encoders(P, sensed, res, Ts)
    applied = getattr(controller, "applied", None)
    names = tuple(getattr(controller, "signal_names", ()))
    signals: dict[str, list] = {n: [] for n in names}
    slip = np.full((n_steps, 2), np.nan)
    memory = None
    # The torques commanded 1 .. periods + 1 samples ago, oldest first (zero before the
    # run's first command): the delayed hold of mwip.sim.scenario.delay_split.
    sent = [np.zeros(2)] * (periods + 1)
    n_done, status = n_steps, CODE_COMPLETED
    for step in range(n_steps):
        y = ys[step]
        slip[step] = plant.contact_slip()
        sensed = tuple(plant.sensor_state())
        prev_r, prev_l = loop_kernels.measure(
            P, scenario.slope, sensed, res, Ts, noise[step, 0], noise[step, 1], prev_r, prev_l, y
        )
        y_view = y.copy()
        if step == 0:
            memory = controller.reset(y_view)
        if names:
            for n, v in controller.signals(memory, y_view).items():
                signals[n].append(v)
        torque, memory = controller.step(memory, y_view)
        u = np.clip(np.asarray(torque, dtype=np.float64).reshape(2), -limit, limit)
        if not np.all(np.isfinite(u)):
            raise ControllerError(
                f"controller returned a non-finite torque {torque!r} at step {step}"
            )
        if applied is not None:
            memory = applied(memory, u)
        us[step] = u
        base = step * per
        then = u if periods == 0 else sent[1]
        for j in range(per):
            plant.step(sent[0] if j < rest else then, D[base + j])
        sent = [*sent[1:], u]
        s = plant.state()
        states[step + 1] = s
        if not np.all(np.isfinite(s)):
            n_done, status = step + 1, CODE_DIVERGED
            break
        if abs(s[1]) > scenario.fall_angle:
            n_done, status = step + 1, CODE_FELL
            break
    name = getattr(controller, "name", type(controller).__name__)
    return SimulationResult(
        time=np.arange(n_done + 1) * Ts,
        state=states[: n_done + 1].copy(),
        measurement=ys[:n_done].copy(),
        torque=us[:n_done].copy(),
        signals={
            **{n: np.asarray(v) for n, v in signals.items()},
            "wheel_slip_r": slip[:n_done, 0].copy(),
            "wheel_slip_l": slip[:n_done, 1].copy(),
        },
        status=STATUS_NAMES[status],
        message=status_message(status, n_done, scenario, states[n_done]) + " (MuJoCo plant)",
        scenario=scenario,
        controller=str(name),
    )


register_plant("mujoco", simulate_mujoco)

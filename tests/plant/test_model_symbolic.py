"""An independent derivation of the MWIP dynamics, compared with :mod:`mwip.plant.model`.

The robot is built here from rigid bodies with ``sympy.physics.mechanics`` and Kane's
method, without using any formula from the model module:

- ``E`` is the inertial frame, ``E.z`` up. The ground plane ``P`` is ``E`` turned by
  ``-slope`` about ``E.y``, so ``P.x`` runs uphill and ``P.z`` is the plane normal.
- ``A`` is the heading frame, ``P`` turned by ``alpha`` about ``P.z``: ``A.x`` forward,
  ``A.y`` along the axle to the left.
- Tilt convention: the body frame ``B`` is ``A`` turned about ``A.y`` by ``theta + delta``,
  where ``delta`` is the angle of the gravity vertical projected on the pitch plane,
  measured from the plane normal, computed here from the geometry as
  ``atan2(E.z . A.x, E.z . A.z)``. The wheels turn about ``A.y`` by ``psi_i + delta``
  (their angles are also measured against the projected vertical).
- Body: mass ``mb`` at ``l B.z`` above the axle midpoint, inertia diag(Ixx, Iyy, Izz)
  in ``B`` about its CoM. Wheels: mass ``mw`` at ``-/+ b A.y``, inertia ``Iwa`` about
  the axle, ``Iwd`` about a diameter.
- Rolling without slip is three NONHOLONOMIC velocity constraints: the material contact
  point of each wheel (``r`` below its centre along the plane normal) has zero velocity
  along ``A.x`` (both wheels) and ``A.y``. The coordinates ``[x, y, alpha, theta, psi_r,
  psi_l]`` stay unconstrained; the speeds ``[u_x, u_y, u_yaw]`` are dependent on the
  independent speeds ``[psi', theta', alpha']`` (``psi_r,l' = psi' +- (b/r) alpha'``), and
  Kane's method eliminates the constraint forces. Nothing is substituted into a
  Lagrangian.
- Rotors (docs/rotor.md): one per motor, a rigid body whose frame is ``B`` turned about
  ``B.y`` (parallel to the axle) by ``N (psi_i - theta)``, the gearbox's kinematics; its
  inertia is ``J_m`` about that axis and nothing else (its mass and transverse inertia
  belong to the body). The gear contact forces are therefore workless constraints.
- Loads: gravity ``-m g E.z`` on every body; the motor torque ``u_i / N`` on rotor ``i``
  about ``B.y`` and its reaction on the body (so ``u_i`` is the torque at the wheel only
  through the gearbox kinematics, not by assumption); wheel-ground friction
  ``-Dw w_i A.y`` on wheel ``i`` with ``w_i`` its spin rate over the ground; bearing
  friction ``Db`` times the body's rate relative to each wheel, on the wheel and
  (opposite) on the body. These are the loads whose generalised forces are the Rayleigh
  dissipation (2). External generalised torques ``tau_ext`` add to the three
  independent-speed rows, since their power is ``tau_ext . [psi', theta', alpha']``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from types import SimpleNamespace

import numpy as np
import pytest
import sympy as sp
from sympy.physics.mechanics import (
    KanesMethod,
    Point,
    ReferenceFrame,
    RigidBody,
    dynamicsymbols,
    inertia,
)

from mwip.plant import model
from mwip.plant.params import RobotParams

PARAM_NAMES = tuple(f.name for f in fields(RobotParams))
SLOPES = (0.0, math.radians(5.0), math.radians(15.0), math.radians(-10.0))
TOL = 1e-12  # relative, on the whole derivative vector


def _derive():
    """Kane's equations of the MWIP on an inclined plane; returns the symbolic pieces."""
    t = dynamicsymbols._t
    psyms = sp.symbols(PARAM_NAMES, real=True)
    p = dict(zip(PARAM_NAMES, psyms, strict=True))
    mb, mw, r, b, l, g = (p[n] for n in ("mb", "mw", "r", "b", "l", "g"))
    Dw, Db = p["Dw"], p["Db"]
    Jm, Ng = p["rotor_inertia"], p["gear_ratio"]
    slope = sp.Symbol("slope", real=True)
    u_r, u_l = sp.symbols("u_r u_l", real=True)

    x, y, alpha, theta, psi_r, psi_l = dynamicsymbols("x y alpha theta psi_r psi_l")
    u_psi, u_theta, u_alpha = dynamicsymbols("u_psi u_theta u_alpha")
    u_x, u_y, u_yaw = dynamicsymbols("u_x u_y u_yaw")
    coords = [x, y, alpha, theta, psi_r, psi_l]
    u_ind = [u_psi, u_theta, u_alpha]
    u_dep = [u_x, u_y, u_yaw]

    E = ReferenceFrame("E")
    P = E.orientnew("P", "Axis", (-slope, E.y))
    A = P.orientnew("A", "Axis", (alpha, P.z))
    delta = sp.atan2(E.z.dot(A.x), E.z.dot(A.z))
    B = A.orientnew("B", "Axis", (theta + delta, A.y))
    WR = A.orientnew("WR", "Axis", (psi_r + delta, A.y))
    WL = A.orientnew("WL", "Axis", (psi_l + delta, A.y))
    RR = B.orientnew("RR", "Axis", (Ng * (psi_r - theta), B.y))
    RL = B.orientnew("RL", "Axis", (Ng * (psi_l - theta), B.y))

    origin = Point("O")
    origin.set_vel(P, 0)
    axle = origin.locatenew("axle", x * P.x + y * P.y)
    axle.set_vel(P, x.diff(t) * P.x + y.diff(t) * P.y)
    right = axle.locatenew("right", -b * A.y)
    left = axle.locatenew("left", b * A.y)
    com = axle.locatenew("com", l * B.z)
    right.v2pt_theory(axle, P, A)
    left.v2pt_theory(axle, P, A)
    com.v2pt_theory(axle, P, B)
    contact_r = right.locatenew("contact_r", -r * P.z)
    contact_l = left.locatenew("contact_l", -r * P.z)
    contact_r.v2pt_theory(right, P, WR)
    contact_l.v2pt_theory(left, P, WL)

    k = b / r
    kd = [
        x.diff(t) - u_x,
        y.diff(t) - u_y,
        alpha.diff(t) - u_yaw,
        theta.diff(t) - u_theta,
        psi_r.diff(t) - (u_psi + k * u_alpha),
        psi_l.diff(t) - (u_psi - k * u_alpha),
    ]
    qdot_map = sp.solve(kd, [c.diff(t) for c in coords], dict=True)[0]
    # Zero slip of both contact points, combined as: mean contact velocity along P.x and
    # P.y, and the difference along A.x (equivalent to the three independent components
    # along A.x and A.y, but solving for the dependent speeds needs no division by
    # cos(alpha), which would cost digits near alpha = +-pi/2).
    v_r = contact_r.vel(P).subs(qdot_map)
    v_l = contact_l.vel(P).subs(qdot_map)
    constraints = [
        ((v_r + v_l) / 2).dot(P.x),
        ((v_r + v_l) / 2).dot(P.y),
        (v_r - v_l).dot(A.x),
    ]

    body = RigidBody("body", com, B, mb, (inertia(B, p["Ixx"], p["Iyy"], p["Izz"]), com))
    wheel_r = RigidBody(
        "wheel_r", right, WR, mw, (inertia(WR, p["Iwd"], p["Iwa"], p["Iwd"]), right)
    )
    wheel_l = RigidBody("wheel_l", left, WL, mw, (inertia(WL, p["Iwd"], p["Iwa"], p["Iwd"]), left))
    rotor_r = RigidBody("rotor_r", com, RR, 0, (inertia(RR, 0, Jm, 0), com))
    rotor_l = RigidBody("rotor_l", com, RL, 0, (inertia(RL, 0, Jm, 0), com))
    motor_r = u_r / Ng  # motor torque; the gearbox makes it u_r at the wheel
    motor_l = u_l / Ng
    spin_r = WR.ang_vel_in(P).dot(A.y)  # wheel spin over the ground
    spin_l = WL.ang_vel_in(P).dot(A.y)
    rel_r = B.ang_vel_in(WR).dot(A.y)  # body rate relative to the wheel
    rel_l = B.ang_vel_in(WL).dot(A.y)
    loads = [
        (com, -mb * g * E.z),
        (right, -mw * g * E.z),
        (left, -mw * g * E.z),
        (WR, (-Dw * spin_r + Db * rel_r) * A.y),
        (WL, (-Dw * spin_l + Db * rel_l) * A.y),
        (RR, motor_r * B.y),
        (RL, motor_l * B.y),
        (B, (-motor_r - motor_l - Db * rel_r - Db * rel_l) * A.y),
    ]
    kane = KanesMethod(
        P, q_ind=coords, u_ind=u_ind, u_dependent=u_dep, kd_eqs=kd,
        velocity_constraints=constraints,
    )  # fmt: skip
    bodies = [body, wheel_r, wheel_l, rotor_r, rotor_l]
    kane.kanes_equations(bodies, loads)
    dep_solution = sp.solve(constraints, u_dep, dict=True)[0]
    dep = sp.Matrix([dep_solution[d] for d in u_dep])

    speeds = u_ind + u_dep
    kinetic = sum(bd.kinetic_energy(P) for bd in bodies)
    kinetic = kinetic.subs(qdot_map)
    height = {pt: pt.pos_from(origin).dot(E.z) for pt in (com, right, left)}
    potential = g * (mb * height[com] + mw * height[right] + mw * height[left])
    # Electrical-to-mechanical power of the motors: motor torque times rotor rate
    # relative to the stator (the body).
    input_power = (motor_r * RR.ang_vel_in(B).dot(B.y) + motor_l * RL.ang_vel_in(B).dot(B.y)).subs(
        qdot_map
    )
    friction_power = (Dw * spin_r**2 + Dw * spin_l**2 + Db * rel_r**2 + Db * rel_l**2).subs(
        qdot_map
    )
    return SimpleNamespace(
        t=t, params=psyms, p=p, slope=slope, torque=(u_r, u_l), coords=coords,
        u_ind=u_ind, u_dep=u_dep, speeds=speeds, qdot_map=qdot_map, dep=dep, kane=kane,
        mass=kane.mass_matrix, forcing=kane.forcing, kinetic=kinetic, potential=potential,
        input_power=input_power, friction_power=friction_power,
    )  # fmt: skip


@dataclass
class Numeric:
    """The derivation lambdified once: ``args = (params, slope, q, speeds, torque)``."""

    mass: object
    forcing: object
    dep: object
    kinetic: object
    potential: object
    input_power: object
    friction_power: object

    @staticmethod
    def coords(params: RobotParams, state: np.ndarray) -> list[float]:
        k = params.b / params.r
        psi, theta, alpha = state[:3]
        return [state[6], state[7], alpha, theta, psi + k * alpha, psi - k * alpha]

    def speeds(self, params, slope, state):
        pv = [getattr(params, n) for n in PARAM_NAMES]
        q = self.coords(params, state)
        ind = list(state[3:6])
        dep = np.asarray(self.dep(pv, slope, q, ind + [0.0, 0.0, 0.0], (0.0, 0.0)), float)
        return pv, q, ind + list(dep.ravel())

    def derivative(self, params, state, torque, tau_ext, slope) -> np.ndarray:
        """The 8-state derivative from Kane's equations (dependent speeds included)."""
        pv, q, u = self.speeds(params, slope, state)
        M = np.asarray(self.mass(pv, slope, q, u, torque), float)
        f = np.asarray(self.forcing(pv, slope, q, u, torque), float).ravel()
        f[:3] += tau_ext
        udot = np.linalg.solve(M, f)
        return np.concatenate([state[3:6], udot[:3], u[3:5]])

    def energy(self, params, state, slope) -> float:
        pv, q, u = self.speeds(params, slope, state)
        args = (pv, slope, q, u, (0.0, 0.0))
        return float(self.kinetic(*args)) + float(self.potential(*args))

    def powers(self, params, state, torque, slope) -> tuple[float, float]:
        pv, q, u = self.speeds(params, slope, state)
        args = (pv, slope, q, u, torque)
        return float(self.input_power(*args)), float(self.friction_power(*args))


def _plain(d, exprs):
    """Replace the dynamic symbols (and their first derivatives) by plain symbols."""
    subs = {}
    for i, c in enumerate(d.coords):
        subs[c] = sp.Symbol(f"q{i}")
    for i, s in enumerate(d.speeds):
        subs[s] = sp.Symbol(f"w{i}")
    return exprs.xreplace(subs), [subs[c] for c in d.coords], [subs[s] for s in d.speeds]


@pytest.fixture(scope="module")
def derivation():
    return _derive()


@pytest.fixture(scope="module")
def numeric(derivation):
    d = derivation
    built = {}
    for name in ("mass", "forcing", "dep", "kinetic", "potential", "input_power",
                 "friction_power"):  # fmt: skip
        expr, q, w = _plain(d, sp.sympify(getattr(d, name)))
        built[name] = sp.lambdify([d.params, d.slope, q, w, d.torque], expr, cse=True)
    return Numeric(**built)


RIGID_NAMES = tuple(n for n in PARAM_NAMES if n not in ("rotor_inertia", "gear_ratio"))


def _random_params(rng: np.random.Generator) -> RobotParams:
    """A valid robot with every field changed; inertias from random second moments
    (Ixx = Y + Z, Iyy = X + Z, Izz = X + Y) so they form a rigid body; rotors with
    J_m in [1e-7, 2e-5] kg m^2 and N in [0.5, 60]."""
    ref = RobotParams.reference()
    scaled = {n: getattr(ref, n) * rng.uniform(0.5, 2.0) for n in RIGID_NAMES}
    X, Y, Z = rng.uniform(0.2e-3, 6e-3, 3)
    scaled.update(Ixx=Y + Z, Iyy=X + Z, Izz=X + Y)
    scaled.update(rotor_inertia=rng.uniform(1e-7, 2e-5), gear_ratio=rng.uniform(0.5, 60.0))
    return RobotParams(**scaled)


def _param_sets():
    rng = np.random.default_rng(20150217)
    ref = RobotParams.reference()
    # Izz = 0 forces Ixx = Iyy (a rod along the long axis); Izz > Ixx + mb l^2 makes Ibl < 0.
    rod = ref.replace(Ixx=5e-3, Iyy=5e-3, Izz=0.0)
    flat_disc = ref.replace(Ixx=3e-3, Iyy=9e-3, Izz=11e-3, l=0.02)
    # Rotors: a 30:1 gearmotor (reflected N^2 J_m = 7 Iwa), and direct drive (N = 1,
    # where the constant coupling vanishes).
    geared = ref.replace(rotor_inertia=1.5e-6, gear_ratio=30.0)
    direct = ref.replace(rotor_inertia=1e-4, gear_ratio=1.0)
    overdrive = flat_disc.replace(rotor_inertia=2e-4, gear_ratio=0.5)
    randoms = [_random_params(rng) for _ in range(3)]
    return [ref, rod, flat_disc, *randoms, geared, direct, overdrive]


PARAM_SETS = _param_sets()


def _random_state(rng):
    theta = rng.uniform(-math.pi / 3, math.pi / 3)
    alpha = rng.uniform(-math.pi, math.pi)
    return np.array(
        [
            rng.uniform(-3, 3), theta, alpha, rng.uniform(-8, 8), rng.uniform(-6, 6),
            rng.uniform(-10, 10), rng.uniform(-2, 2), rng.uniform(-2, 2),
        ]
    )  # fmt: skip


def test_param_sets_cover_negative_ibl_and_zero_izz():
    assert PARAM_SETS[1].Izz == 0.0
    assert PARAM_SETS[2].Ibl < 0.0


def test_param_sets_cover_rotors():
    """Robots without rotors, with a constant coupling of either sign, and with N = 1."""
    assert PARAM_SETS[0].rotor_inertia == 0.0
    m12c = [p.m12c for p in PARAM_SETS]
    assert min(m12c) < -1e-3 * PARAM_SETS[0].m12  # N > 1
    assert any(p.rotor_inertia > 0 and p.gear_ratio < 1.0 for p in PARAM_SETS)  # m12c > 0
    assert any(p.rotor_inertia > 0 and p.gear_ratio == 1.0 for p in PARAM_SETS)
    geared = PARAM_SETS[6]
    assert geared.rotor_inertia * geared.gear_ratio**2 > 5.0 * geared.Iwa


@pytest.mark.parametrize("slope", SLOPES, ids=lambda s: f"slope{math.degrees(s):g}deg")
@pytest.mark.parametrize("pi", range(len(PARAM_SETS)), ids=lambda i: f"params{i}")
def test_state_derivative_matches_kane(numeric, pi, slope):
    params = PARAM_SETS[pi]
    rng = np.random.default_rng(1000 * pi + int(round(math.degrees(slope))) + 50)
    worst = 0.0
    for _ in range(40):
        state = _random_state(rng)
        torque = rng.uniform(-1.5, 1.5, 2)
        tau = rng.uniform(-0.5, 0.5, 3)
        expected = numeric.derivative(params, state, torque, tau, slope)
        got = model.state_derivative(params, state, torque, tau_ext=tau, slope=slope)
        err = np.max(np.abs(got - expected)) / np.max(np.abs(expected))
        worst = max(worst, err)
        # The 6-entry state gives the same first six entries.
        got6 = model.state_derivative(params, state[:6], torque, tau_ext=tau, slope=slope)
        np.testing.assert_array_equal(got6, got[:6])
    assert worst < TOL


def test_kane_terms_that_flat_model_lacks_matter(numeric):
    """Guard against a vacuous comparison: on a slope with a heading off the fall line the
    derivative differs clearly from the flat-ground one, and the difference is matched."""
    params = RobotParams.reference()
    state = np.array([0.0, 0.4, 0.9, 2.0, -1.0, 3.0, 0.0, 0.0])
    slope = math.radians(15.0)
    flat = model.state_derivative(params, state, (0.1, -0.2))
    sloped = model.state_derivative(params, state, (0.1, -0.2), slope=slope)
    expected = numeric.derivative(params, state, np.array([0.1, -0.2]), np.zeros(3), slope)
    assert np.max(np.abs(sloped - flat)) > 1.0
    np.testing.assert_allclose(sloped, expected, rtol=0, atol=TOL * np.max(np.abs(expected)))


@pytest.mark.parametrize("slope", SLOPES, ids=lambda s: f"slope{math.degrees(s):g}deg")
def test_energy_matches_kane(numeric, slope):
    rng = np.random.default_rng(7)
    for params in PARAM_SETS:
        for _ in range(20):
            state = _random_state(rng)
            expected = numeric.energy(params, state, slope)
            got = model.energy(params, state, slope=slope)
            assert got == pytest.approx(expected, rel=TOL, abs=TOL * params.Gb)


@pytest.mark.parametrize("slope", SLOPES, ids=lambda s: f"slope{math.degrees(s):g}deg")
def test_power_balance_matches_kane_loads(numeric, slope):
    """Motor power u_i (wheel rate - body rate) and the friction loads' dissipation,
    from the physical loads of the derivation, against ``power_balance``."""
    rng = np.random.default_rng(11)
    for params in PARAM_SETS:
        for _ in range(20):
            state = _random_state(rng)
            torque = rng.uniform(-1.5, 1.5, 2)
            tau = rng.uniform(-0.5, 0.5, 3)
            motor, friction = numeric.powers(params, state, torque, slope)
            got_in, got_fr = model.power_balance(params, state, torque, tau_ext=tau, slope=slope)
            expected_in = motor + float(tau @ state[3:6])
            scale = abs(motor) + abs(friction) + float(np.abs(tau) @ np.abs(state[3:6]))
            assert got_in == pytest.approx(expected_in, rel=0, abs=TOL * scale)
            assert got_fr == pytest.approx(friction, rel=TOL)
            assert friction > 0.0


# --- flat ground, symbolically ---------------------------------------------------------


@pytest.fixture(scope="module")
def flat(derivation):
    """The reduced flat-ground equations M q'' = f in q = [psi, theta, alpha] (all of
    Kane's rows for the independent speeds, dependent accelerations eliminated)."""
    d = derivation
    t = d.t
    mass = d.mass.subs(d.slope, 0)
    forcing = d.forcing.subs(d.slope, 0)
    dep = sp.simplify(d.dep.subs(d.slope, 0))
    A_rs = dep.jacobian(d.u_ind)
    dep_dot = dep.diff(t).subs({u.diff(t): 0 for u in d.u_ind}).subs(d.qdot_map)
    dep_map = dict(zip(d.u_dep, dep, strict=True))
    dep_dot = dep_dot.subs(dep_map)
    M = mass[:3, :3] + mass[:3, 3:] * A_rs
    f = (forcing[:3, 0] - mass[:3, 3:] * dep_dot).subs(dep_map)
    theta = sp.Symbol("theta")
    q_dot = sp.symbols("psi_dot theta_dot alpha_dot")
    plain = {d.coords[3]: theta, **dict(zip(d.u_ind, q_dot, strict=True))}
    M = sp.simplify(M.xreplace(plain))
    f = sp.simplify(f.xreplace(plain))
    # Only theta and the rates are left: no time-dependent symbol remains.
    assert d.t not in M.free_symbols | f.free_symbols
    p = d.p
    zero_friction = {p["Dw"]: 0, p["Db"]: 0}
    zero_torque = dict.fromkeys(d.torque, 0)
    Eu = f.jacobian(list(d.torque))
    F = sp.simplify(-(f - f.subs(zero_friction)))
    N = sp.simplify(-f.subs(zero_friction).subs(zero_torque))
    return SimpleNamespace(M=M, N=N, F=F, Eu=Eu, f=f, theta=theta, q_dot=q_dot, p=p, d=d)


def _paper_matrices(p, theta, q_dot, *, Ibl, m33, rotors=False):
    """M, N, F, Eu of (4) as printed in docs/equations.md, with given Ibl and m33; with
    ``rotors`` the constant rotor terms of docs/rotor.md added to M."""
    mb, mw, r, b, l, g = (p[n] for n in ("mb", "mw", "r", "b", "l", "g"))
    Dw, Db = p["Dw"], p["Db"]
    m11 = (mb + 2 * mw) * r**2 + 2 * p["Iwa"]
    m12 = mb * l * r
    m22 = mb * l**2 + p["Iyy"]
    Gb = mb * g * l
    pd, td, ad = q_dot
    s, c = sp.sin(theta), sp.cos(theta)
    M = sp.Matrix([[m11, m12 * c, 0], [m12 * c, m22, 0], [0, 0, Ibl * s**2 + m33]])
    if rotors:
        Jm, Ng = p["rotor_inertia"], p["gear_ratio"]
        M += 2 * Jm * sp.Matrix(
            [[Ng**2, Ng * (1 - Ng), 0], [Ng * (1 - Ng), (1 - Ng) ** 2, 0],
             [0, 0, Ng**2 * b**2 / r**2]]
        )  # fmt: skip
    N = sp.Matrix(
        [
            -m12 * s * (td**2 + ad**2),
            -Ibl * s * c * ad**2 - Gb * s,
            2 * Ibl * s * c * ad * td + m12 * s * ad * pd,
        ]
    )
    F = sp.Matrix(
        [2 * Dw * pd - 2 * Db * (td - pd), 2 * Db * (td - pd), 2 * b**2 / r**2 * (Dw + Db) * ad]
    )
    Eu = sp.Matrix([[1, 1], [-1, -1], [b / r, -b / r]])
    return M, N, F, Eu


def _is_zero(expr) -> bool:
    return all(sp.simplify(sp.expand_trig(e)) == 0 for e in expr)


def test_flat_ground_equals_general_inertia_form_symbolically(flat):
    p = flat.p
    mb, mw, r, b, l = (p[n] for n in ("mb", "mw", "r", "b", "l"))
    Ibl = p["Ixx"] - p["Izz"] + mb * l**2
    m33 = 2 * p["Iwd"] + 2 * b**2 / r**2 * (p["Iwa"] + mw * r**2) + p["Izz"]
    M, N, F, Eu = _paper_matrices(p, flat.theta, flat.q_dot, Ibl=Ibl, m33=m33, rotors=True)
    assert _is_zero(flat.M - M)
    assert _is_zero(flat.N - N)
    assert _is_zero(flat.F - F)
    assert _is_zero(flat.Eu - Eu)
    # The nonholonomic terms are there (lost if the constraints were substituted into the
    # Lagrangian): m12 sin(th) al'^2 in row 1 and m12 sin(th) al' psi' in row 3.
    ad, pd = flat.q_dot[2], flat.q_dot[0]
    assert sp.simplify(flat.N[0].diff(ad, 2) / 2 + mb * l * r * sp.sin(flat.theta)) == 0
    assert sp.simplify(flat.N[2].diff(ad).diff(pd) - mb * l * r * sp.sin(flat.theta)) == 0


def test_izz_zero_gives_paper_constants_symbolically(flat):
    """With Izz = 0 and no rotor inertia the derivation gives the paper's printed
    constants (3), its Izzb being the roll inertia Ixx."""
    p = flat.p
    mb, mw, r, b, l = (p[n] for n in ("mb", "mw", "r", "b", "l"))
    Izzb = sp.Symbol("Izzb")
    printed = _paper_matrices(
        p, flat.theta, flat.q_dot,
        Ibl=Izzb + mb * l**2, m33=2 * p["Iwd"] + 2 * b**2 / r**2 * (p["Iwa"] + mw * r**2),
    )  # fmt: skip
    sub = {p["Izz"]: 0, p["Ixx"]: Izzb, p["rotor_inertia"]: 0}
    for derived, paper in zip((flat.M, flat.N, flat.F, flat.Eu), printed, strict=True):
        assert _is_zero(derived.subs(sub) - paper)


def test_izz_zero_params_give_paper_constants():
    ref = RobotParams.reference()
    p = ref.replace(Ixx=6e-3, Iyy=6e-3, Izz=0.0)
    assert p.m11 == (p.mb + 2 * p.mw) * p.r**2 + 2 * p.Iwa
    assert p.m12 == p.mb * p.l * p.r
    assert p.m22 == p.mb * p.l**2 + p.Iyy
    assert p.Gb == p.mb * p.g * p.l
    assert p.Ibl == pytest.approx(p.Ixx + p.mb * p.l**2, rel=1e-15)
    assert p.m33 == pytest.approx(
        2 * p.Iwd + 2 * p.b**2 / p.r**2 * (p.Iwa + p.mw * p.r**2), rel=1e-15
    )
    # And the reference body (Izz > 0) differs from the printed form by exactly Izz.
    assert ref.Ibl == pytest.approx(ref.Ixx + ref.mb * ref.l**2 - ref.Izz, rel=1e-15)
    printed_m33 = 2 * ref.Iwd + 2 * ref.b**2 / ref.r**2 * (ref.Iwa + ref.mw * ref.r**2)
    assert ref.m33 - printed_m33 == pytest.approx(ref.Izz, rel=1e-12)


def test_flat_matrices_match_model_functions(flat):
    d = flat.d
    args = [d.params, flat.theta, flat.q_dot, d.torque]
    fM, fN, fF, fEu = (
        sp.lambdify(args, expr, cse=True) for expr in (flat.M, flat.N, flat.F, flat.Eu)
    )
    rng = np.random.default_rng(3)
    for params in PARAM_SETS:
        pv = [getattr(params, n) for n in PARAM_NAMES]
        for _ in range(25):
            theta = rng.uniform(-math.pi / 3, math.pi / 3)
            q_dot = rng.uniform(-8, 8, 3)
            u = (0.0, 0.0)
            M = np.asarray(fM(pv, theta, q_dot, u), float)
            N = np.asarray(fN(pv, theta, q_dot, u), float).ravel()
            F = np.asarray(fF(pv, theta, q_dot, u), float).ravel()
            Eu = np.asarray(fEu(pv, theta, q_dot, u), float)
            np.testing.assert_allclose(
                model.mass_matrix(params, theta), M, rtol=TOL, atol=TOL * np.abs(M).max()
            )
            np.testing.assert_allclose(
                model.bias_vector(params, theta, q_dot), N, rtol=0, atol=TOL * np.abs(N).max()
            )
            np.testing.assert_allclose(
                model.friction_vector(params, q_dot), F, rtol=0, atol=TOL * np.abs(F).max()
            )
            np.testing.assert_allclose(model.input_matrix(params), Eu, rtol=TOL, atol=0)

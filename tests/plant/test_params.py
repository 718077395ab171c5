"""Validation of RobotParams, BodyPart and the parallel-axis arithmetic of body parts."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from mwip.plant.params import PARAM_LAYOUT, REFERENCE_LOAD, BodyPart, RobotParams, body_from_parts

REF = RobotParams.reference()
NAMES = tuple(f.name for f in fields(RobotParams))
POSITIVE = ("mb", "mw", "r", "b", "l", "g", "Ixx", "Iyy", "Iwa", "Iwd", "gear_ratio")
NON_NEGATIVE = ("Izz", "Dw", "Db", "rotor_inertia")


def _build(**changes):
    values = REF.as_dict()
    values.update(changes)
    return RobotParams(**values)


def _assert_names(excinfo, field: str, value) -> None:
    message = str(excinfo.value)
    assert f"RobotParams.{field}" in message
    assert repr(value) in message


def test_field_groups_cover_every_field():
    assert sorted(POSITIVE + NON_NEGATIVE) == sorted(NAMES)


@pytest.mark.parametrize("field", NAMES)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_non_finite_rejected(field, value):
    with pytest.raises(ValueError, match="finite") as excinfo:
        _build(**{field: value})
    _assert_names(excinfo, field, value)


@pytest.mark.parametrize("field", NAMES)
@pytest.mark.parametrize("value", ["1.0", None, True, 1 + 0j, [1.0]], ids=repr)
def test_non_numbers_rejected(field, value):
    with pytest.raises(ValueError, match="real number") as excinfo:
        _build(**{field: value})
    _assert_names(excinfo, field, value)


@pytest.mark.parametrize("field", POSITIVE)
@pytest.mark.parametrize("value", [0.0, -1e-3])
def test_positive_fields_reject_zero_and_negative(field, value):
    with pytest.raises(ValueError, match="> 0") as excinfo:
        _build(**{field: value})
    _assert_names(excinfo, field, value)


@pytest.mark.parametrize("field", NON_NEGATIVE)
def test_non_negative_fields(field):
    with pytest.raises(ValueError, match=">= 0") as excinfo:
        _build(**{field: -1e-6})
    _assert_names(excinfo, field, -1e-6)
    if field == "Izz":
        p = _build(Ixx=REF.Iyy, Izz=0.0)  # Izz = 0 needs Ixx = Iyy (a rod)
    else:
        p = _build(**{field: 0.0})
    assert getattr(p, field) == 0.0


@pytest.mark.parametrize(
    ("field", "others"), [("Ixx", ("Iyy", "Izz")), ("Iyy", ("Ixx", "Izz")), ("Izz", ("Ixx", "Iyy"))]
)
def test_triangle_inequalities(field, others):
    bound = sum(getattr(REF, o) for o in others)
    bad = bound * (1.0 + 1e-9)
    with pytest.raises(ValueError, match="triangle inequality") as excinfo:
        _build(**{field: bad})
    _assert_names(excinfo, field, bad)
    assert f"{others[0]} + {others[1]}" in str(excinfo.value)
    # Equality (a planar body) is allowed, with round-off slack.
    assert getattr(_build(**{field: bound}), field) == bound


def test_numpy_scalars_and_ints_are_stored_as_float():
    p = _build(mb=np.float64(1.25), l=1)
    assert type(p.mb) is float and p.mb == 1.25
    assert type(p.l) is float and p.l == 1.0


def test_replace_validates_and_rejects_unknown_fields():
    with pytest.raises(ValueError, match="RobotParams.r = -0.05"):
        REF.replace(r=-0.05)
    with pytest.raises(ValueError, match=r"no field\(s\) \['radius'\]"):
        REF.replace(radius=0.05)


def test_derived_constants_of_reference_robot():
    """Eq. (3), general-inertia form, by hand for the reference robot."""
    assert REF.m11 == pytest.approx(1.8 * 0.05**2 + 2 * 1.875e-4, rel=1e-15)
    assert REF.m12 == pytest.approx(1.5 * 0.08 * 0.05, rel=1e-15)
    assert REF.m22 == pytest.approx(1.5 * 0.08**2 + 4.0e-3, rel=1e-15)
    assert REF.Ibl == pytest.approx(7.3e-3 - 4.9e-3 + 1.5 * 0.08**2, rel=1e-14)
    m33 = 2 * 9.375e-5 + 2 * 0.09**2 / 0.05**2 * (1.875e-4 + 0.15 * 0.05**2) + 4.9e-3
    assert REF.m33 == pytest.approx(m33, rel=1e-14)
    assert REF.Gb == pytest.approx(1.5 * 9.81 * 0.08, rel=1e-15)
    # The packed array follows PARAM_LAYOUT, derived constants included.
    arr = REF.to_array()
    assert arr.dtype == np.float64 and arr.shape == (len(PARAM_LAYOUT),)
    for i, name in enumerate(PARAM_LAYOUT):
        assert arr[i] == getattr(REF, name)


def test_derived_constants_follow_primary_changes():
    p = REF.replace(mb=2.0, l=0.1)
    assert p.m12 == pytest.approx(2.0 * 0.1 * REF.r, rel=1e-15)
    assert p.Ibl == pytest.approx(REF.Ixx - REF.Izz + 2.0 * 0.01, rel=1e-14)


# --- body parts --------------------------------------------------------------------


def test_body_from_parts_hand_computed():
    a = BodyPart(mass=1.0, height=0.1, Ixx=1e-3, Iyy=2e-3, Izz=3e-3)
    b = BodyPart(mass=3.0, height=0.3, Ixx=4e-3, Iyy=5e-3, Izz=6e-3)
    c = body_from_parts(a, b)
    # CoM at (1*0.1 + 3*0.3)/4 = 0.25; shift 1*0.15^2 + 3*0.05^2 = 0.03 kg m^2.
    assert c.mass == 4.0
    assert c.height == pytest.approx(0.25, rel=1e-15)
    assert c.Ixx == pytest.approx(1e-3 + 4e-3 + 0.03, rel=1e-14)
    assert c.Iyy == pytest.approx(2e-3 + 5e-3 + 0.03, rel=1e-14)
    assert c.Izz == pytest.approx(3e-3 + 6e-3, rel=1e-15)
    assert (a + b) == c


def test_reference_body_minus_load_and_back():
    body = REF.body
    chassis = body - REFERENCE_LOAD
    assert REFERENCE_LOAD.mass == 0.35 and REFERENCE_LOAD.height == 0.12
    # By hand: chassis mass 1.15 kg, CoM (1.5*0.08 - 0.35*0.12)/1.15, parallel-axis shift.
    h = (1.5 * 0.08 - 0.35 * 0.12) / 1.15
    shift = 0.35 * (0.12 - 0.08) ** 2 + 1.15 * (h - 0.08) ** 2
    assert chassis.mass == pytest.approx(1.15, rel=1e-15)
    assert chassis.height == pytest.approx(h, rel=1e-14)
    assert chassis.Ixx == pytest.approx(REF.Ixx - shift, rel=1e-13)
    assert chassis.Iyy == pytest.approx(REF.Iyy - shift, rel=1e-13)
    assert chassis.Izz == REF.Izz  # a point load adds no yaw inertia
    # Re-adding the load gives the reference body back exactly (bit for bit), and the
    # robot built from it is the reference robot.
    back = chassis + REFERENCE_LOAD
    assert back == body
    assert REF.with_body(back) == REF


def test_body_arithmetic_round_trip_random():
    """Adding a part and removing it again restores the rest, and vice versa."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        rest = BodyPart(
            mass=rng.uniform(0.5, 3), height=rng.uniform(0.02, 0.3),
            Ixx=rng.uniform(1e-3, 2e-2), Iyy=rng.uniform(1e-3, 2e-2), Izz=rng.uniform(1e-3, 5e-3),
        )  # fmt: skip
        part = BodyPart(
            mass=rng.uniform(0.05, 1.0), height=rng.uniform(0.0, 0.3),
            Ixx=rng.uniform(0, 1e-3), Iyy=rng.uniform(0, 1e-3), Izz=rng.uniform(0, 1e-3),
        )  # fmt: skip
        body = rest + part
        assert body.mass == pytest.approx(rest.mass + part.mass, rel=1e-15)
        assert body.Ixx > rest.Ixx + part.Ixx  # the parallel-axis shift is positive
        again = body - part
        back = again + part
        for name in ("mass", "height", "Ixx", "Iyy", "Izz"):
            assert getattr(again, name) == pytest.approx(getattr(rest, name), rel=1e-12)
            assert getattr(back, name) == pytest.approx(getattr(body, name), rel=1e-12)


def test_with_body_changes_only_the_body():
    heavier = REF.with_body(REF.body + BodyPart(mass=0.5, height=0.2))
    assert heavier.mb == 2.0
    assert heavier.l == pytest.approx((1.5 * 0.08 + 0.5 * 0.2) / 2.0, rel=1e-15)
    for name in ("mw", "r", "b", "g", "Iwa", "Iwd", "Dw", "Db"):
        assert getattr(heavier, name) == getattr(REF, name)


@pytest.mark.parametrize(
    ("kwargs", "field", "value"),
    [
        ({"mass": 0.0, "height": 0.1}, "mass", 0.0),
        ({"mass": -1.0, "height": 0.1}, "mass", -1.0),
        ({"mass": 1.0, "height": math.nan}, "height", math.nan),
        ({"mass": 1.0, "height": 0.1, "Ixx": -1e-3}, "Ixx", -1e-3),
        ({"mass": 1.0, "height": 0.1, "Iyy": math.inf}, "Iyy", math.inf),
        ({"mass": 1.0, "height": 0.1, "Izz": "big"}, "Izz", "big"),
    ],
)
def test_body_part_validation(kwargs, field, value):
    with pytest.raises(ValueError) as excinfo:
        BodyPart(**kwargs)
    assert f"BodyPart.{field}" in str(excinfo.value)
    assert repr(value) in str(excinfo.value)


def test_body_subtraction_that_leaves_no_mass():
    with pytest.raises(ValueError, match="leaves no mass"):
        BodyPart(1.0, 0.1) - BodyPart(1.0, 0.2)
    with pytest.raises(ValueError, match="at least one part"):
        body_from_parts()

"""From identified base parameters back to a :class:`~mwip.RobotParams` for scenario files.

The model sees the robot only through m11, m12 = mb l r, m22, m33, Ibl, Gb = mb g l, Dw,
Db. A scenario file lists primary parameters (mb, l, Ixx, ...), so the identified values
are written as ONE realisation that reproduces them exactly; the split between, e.g., mb
and l, or Ixx and Izz, is an assumption the logs cannot check, and the report says so.
"""

from __future__ import annotations

from mwip.errors import LogError
from mwip.plant.params import RobotParams

__all__ = ["realize", "missing_for_robot"]


def missing_for_robot(
    values: dict[str, float], *, mb: float | None = None, mw: float | None = None
) -> str | None:
    """Say what the logs would have to identify before :func:`realize` can build a robot.

    Returns None when nothing is missing (a robot may still fail to be a rigid body).
    """
    for key in ("mbl", "m22"):
        if key not in values:
            missing = "m12, Gb" if key == "mbl" else key
            return f"the logs do not identify {missing}; add a balance or swing log"
    if "m11" not in values and (mb is None or mw is None):
        return (
            "the logs do not identify m11; add a balance log, or a spin test with mb and "
            "mw in [measured]"
        )
    return None


def realize(
    values: dict[str, float],
    *,
    r: float,
    b: float,
    g: float,
    mb: float | None = None,
    mw: float | None = None,
) -> tuple[RobotParams, list[str]]:
    """Build a rigid-body robot with the identified values; return (params, assumptions).

    ``values`` holds any of ``m11``, ``mbl`` (= mb l), ``m22``, ``m33``, ``Ibl``, ``Dw``,
    ``Db``, ``Iwa``; missing ones get placeholders (listed in the assumptions). Choices:
    masses as measured, else wheels as solid discs (Iwa = mw r^2 / 2) with mw = mb / 10
    when neither mass is known; Iwd = Iwa / 2 (thin wheel); Izz takes what m33 leaves after
    the wheels; Ixx follows from Ibl. Values outside a rigid body's range are clipped to
    it, with a note.
    """
    notes: list[str] = []
    gap = missing_for_robot(values, mb=mb, mw=mw)
    if gap is not None:
        raise LogError(f"cannot build a robot: {gap}")
    mbl = values["mbl"]
    m22 = values["m22"]
    Iwa = values.get("Iwa")
    m11 = values.get("m11")
    r2 = r * r
    if m11 is None:
        assert mb is not None and mw is not None  # else missing_for_robot refused above
        Iwa = Iwa if Iwa is not None else 0.5 * mw * r2
        m11 = (mb + 2 * mw) * r2 + 2 * Iwa
        notes.append("m11 from the measured masses and Iwa (no balance log)")
    if mb is not None and mw is not None:
        Iwa = 0.5 * (m11 - (mb + 2 * mw) * r2)
        if Iwa <= 0:
            raise LogError(
                f"identified m11 = {m11:.6g} kg m^2 is below (mb + 2 mw) r^2 = "
                f"{(mb + 2 * mw) * r2:.6g} with the measured masses: check mb, mw and r"
            )
    elif Iwa is not None:
        mw = mw if mw is not None else 2.0 * Iwa / r2
        mb = mb if mb is not None else m11 / r2 - 2 * mw - 2 * Iwa / r2
        notes.append(
            "wheel mass from Iwa assuming solid-disc wheels (Iwa = mw r^2 / 2)"
            if mw == 2.0 * Iwa / r2
            else ""
        )
    else:
        if mw is not None:
            mb = m11 / r2 - 3.0 * mw
        elif mb is not None:
            mw = (m11 / r2 - mb) / 3.0
        else:
            mb = m11 / (1.3 * r2)
            mw = 0.1 * mb
            notes.append("masses not measured: assumed mw = mb / 10")
        Iwa = 0.5 * mw * r2
        notes.append("Iwa assumed from solid-disc wheels (Iwa = mw r^2 / 2)")
    if mb <= 0 or mw <= 0:
        raise LogError(
            f"cannot split m11 = {m11:.6g} into body and wheels (mb = {mb:.4g}, mw = {mw:.4g} "
            "kg); give mb and mw in [measured]"
        )
    Iwd = 0.5 * Iwa
    l = mbl / mb
    Iyy = m22 - mb * l * l
    if Iyy <= 0:
        raise LogError(
            f"identified m22 = {m22:.6g} kg m^2 is below mb l^2 = {mb * l * l:.6g} (mb = "
            f"{mb:.4g} kg, l = {l:.4g} m): not a rigid body; check mb or the logs"
        )
    k2 = 2.0 * (b / r) ** 2
    wheels = 2.0 * Iwd + k2 * (Iwa + mw * r2)
    if "m33" in values:
        Izz = values["m33"] - wheels
        if Izz < 0:
            Izz = 0.0
            Iwd = 0.5 * (values["m33"] - k2 * (Iwa + mw * r2))
            notes.append("m33 leaves no body yaw inertia: Izz = 0, Iwd from m33")
            if Iwd <= 0:
                raise LogError(
                    f"identified m33 = {values['m33']:.6g} kg m^2 is below the wheels' "
                    f"2 b^2/r^2 (Iwa + mw r^2) = {k2 * (Iwa + mw * r2):.6g}; check mw, b, r"
                )
    else:
        Izz = Iyy
        notes.append("m33 not identified: placeholder Izz = Iyy")
    if "Ibl" in values:
        Ixx = values["Ibl"] - mb * l * l + Izz
        lo = max(abs(Iyy - Izz), 1e-3 * Iyy)
        hi = Iyy + Izz
        if not lo <= Ixx <= hi:
            clipped = min(max(Ixx, lo), hi)
            notes.append(
                f"Ibl = {values['Ibl']:.4g} needs Ixx = {Ixx:.4g}, outside a rigid body's "
                f"[{lo:.4g}, {hi:.4g}]: clipped to Ibl = {clipped - Izz + mb * l * l:.4g}"
            )
            Ixx = clipped
    else:
        Ixx = Iyy
        notes.append("Ibl not identified: placeholder Ixx = Iyy")
    Dw = values.get("Dw")
    Db = values.get("Db")
    if Dw is None:
        Dw = 0.0
        notes.append("Dw not identified: placeholder 0")
    if Db is None:
        Db = 0.0
        notes.append("Db not identified: placeholder 0")
    robot = RobotParams(
        mb=mb,
        mw=mw,
        r=r,
        b=b,
        l=l,
        g=g,
        Ixx=Ixx,
        Iyy=Iyy,
        Izz=Izz,
        Iwa=Iwa,
        Iwd=Iwd,
        Dw=max(Dw, 0.0),
        Db=max(Db, 0.0),
    )
    return robot, [n for n in notes if n]

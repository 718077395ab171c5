"""C99 code of a built-in controller, for a robot's microcontroller.

:func:`export_c` writes the per-sample algorithm of :mod:`mwip.control._kernels`
(``ctrl_reset``, ``ctrl_step``, ``ctrl_applied``) for one configured
:class:`~mwip.control.CompiledController` as a self-contained C99 module: no dependency
beyond the C standard library (``<math.h>``, ``<stdint.h>``; link with ``-lm``), no heap,
no global state. The caller owns the memory struct, as the Python loop owns the memory
array, so a step can be repeated and several controllers can run side by side.

Design choices:

- **A header plus a source file**, not a header of ``static inline`` functions. The
  configuration is private to one translation unit (``static const`` in the ``.c``),
  the header is the whole API and stays short, the controller is compiled once whatever
  the number of files that include the header, and a firmware project (Arduino, STM32Cube,
  ESP-IDF, Zephyr, plain make) adds a ``.c`` file to its sources without further ado.
- **Only the exported controller's code paths**: an LQR export has no DSC code, and a
  controller without an observer (X^-1 = 0 and no NDO compensation) has no observer
  update, because its observer state provably stays at 0. What is left is short enough to
  read against the paper. Which kind it is (and whether the NDO compensation is on) is in
  the header as the macros ``<NAME>_KIND`` and ``<NAME>_USES_NDO``: macros, because an
  application may test them with ``#if`` and because a ``static const`` that no code path
  reads would be an unused-variable warning. Everything the algorithm reads (nominal
  parameters, gains, Ts, X^-1, torque limit) is a named ``static const`` with its meaning,
  unit and equation number; sampling period and torque limit are also header macros for
  the application's timer and drive set-up.
- **One scalar type**, ``<name>_real``: ``double`` for ``precision="double"``, ``float``
  for ``precision="float"`` (single-precision FPUs, e.g. Cortex-M4F: constants carry the
  ``f`` suffix and the math calls are ``sinf``, ``expf``, ...; nothing is promoted to
  double, which ``-Wdouble-promotion`` checks in the tests). The API therefore takes
  ``const <name>_real y[5]``; with ``double`` that is exactly ``const double y[5]``.
- **Same arithmetic, same order**: every expression keeps the kernel's operand order and
  association, and constants are written as Python's ``repr``, which parses back to the
  very same double, so the double version reproduces the Python kernel bit for bit with
  the same libm (the tests require 1e-12 relative; on their runs it is exact), provided
  the compiler does not contract ``a*b + c`` into fused multiply-adds (GCC's ISO modes,
  ``-std=c99``, do not; ``-ffp-contract=off`` forces it in GNU modes).
  Precomputed values (``b^/r^``, ``exp(-Ts/T11)``, ...) are computed in Python with the
  kernel's expressions. The single-precision version is the same algorithm in float.

The memory struct has named fields in place of the kernel's array: ``u_r_applied``,
``u_l_applied`` (M_UR, M_UL), ``z[3]`` (M_Z), ``x4d``, ``x5d`` (M_X4D, M_X5D),
``prev_y[5]`` (M_PREV) and ``count`` (M_COUNT, a ``uint32_t`` that saturates instead of
wrapping; the algorithm only asks whether it is zero).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ._c_common import (
    _Config,
    _emit_gain,
    _fill,
    _header,
    _intro,
    _literal,
    _module_place,
    _write_module,
)
from ._export_fast import render_fast
from .control import _kernels as k
from .control.base import CompiledController
from .errors import ParameterError
from .model import I_M12C

__all__ = ["export_c"]

_PRECISIONS = ("double", "float")
_FORMS = ("exact", "fast")


def export_c(
    controller: CompiledController,
    path_or_dir: str | Path,
    *,
    name: str | None = None,
    precision: str = "double",
    overwrite: bool = False,
    form: str = "exact",
) -> list[Path]:
    """Write ``controller`` as a C99 module ``<name>.h`` + ``<name>.c``.

    Parameters
    ----------
    controller : CompiledController
        Any built-in controller: ``ZeroController``, ``StateFeedback``/``LQR``, ``DSC``,
        ``DSCNDO``, or one wrapped by ``NDO.wrap``.
    path_or_dir : str or Path
        A folder (created if missing) that receives ``<name>.h`` and ``<name>.c``; or a
        file path ending in ``.h`` or ``.c``, whose folder receives the two files and whose
        stem is the default ``name``.
    name : str, optional
        Prefix of every C identifier and the file name (a C identifier; default
        ``mwip_ctrl``, or the stem of a ``.h``/``.c`` path).
    precision : {"double", "float"}
        Scalar type of the C code.
    overwrite : bool
        Replace existing files; otherwise an existing file raises ``FileExistsError``.
    form : {"exact", "fast"}
        ``"exact"``: the kernel's operations in the kernel's order (bit for bit with the
        Python kernel in double on the host). ``"fast"``: the same algorithm rearranged
        for a small microcontroller, equal to the kernel up to rounding (see
        :mod:`mwip._export_fast`: one sin/cos per step, constants folded at generation
        time, the NDO's exponentials as polynomials with a stated error bound).

    Returns
    -------
    list of Path
        ``[header, source]``.
    """
    if not isinstance(controller, CompiledController):
        raise TypeError(
            "export_c needs a built-in controller (mwip.control.CompiledController), "
            f"got {type(controller).__name__}"
        )
    if precision not in _PRECISIONS:
        raise ValueError(f"precision = {precision!r}: must be 'double' or 'float'")
    m12c = float(controller.config[k.C_NOM + I_M12C])
    if m12c != 0.0:
        raise ParameterError(
            f"export_c: controller {controller.name!r} has a nominal robot with rotor inertia "
            f"(m12c = {m12c:.3g} kg m^2); the C code does not carry the rotors' coupling yet "
            "(docs/rotor.md, section 4, item 7): export a design on rotor_inertia = 0"
        )
    if form not in _FORMS:
        raise ValueError(f"form = {form!r}: must be 'exact' or 'fast'")
    folder, name = _module_place(path_or_dir, name, "mwip_ctrl")
    if form == "fast":
        header, source = render_fast(controller, name, precision)
    else:
        header, source = _render(controller, name, precision)
    _check_finite_code(header + source, controller)
    paths = _write_module(folder, name, header, source, overwrite)
    return paths


def _check_finite_code(text: str, controller) -> None:
    """Refuse code whose constants are not finite (it would compute NaN torques)."""
    code = re.sub(r"/\*.*?\*/|//[^\n]*", "", text, flags=re.DOTALL)  # without comments
    bad = re.search(r"(?<![A-Za-z_])(nan|inf)(?![A-Za-z_(])", code)  # repr() of a float
    if bad:
        raise ParameterError(
            f"controller {controller.name!r}: a constant of the generated code is "
            f"{bad.group(0)}; check the nominal parameters and gains"
        )


# --------------------------------------------------------------------------------------
# Rendering


def _constants(cfg: _Config) -> list[tuple[str, object, str]]:
    """(name, value or 2x5 array, comment) of every configuration constant."""
    nom = cfg.nominal
    out: list[tuple[str, object, str]] = [
        ("TS", None, "sampling period Ts, s (zero-order hold; paper: 5 ms, Sec. V-B)"),
        ("TORQUE_LIMIT", None,
         "saturation of the commanded torque per wheel, N m (output is clipped to it)"),
        ("XINV1", cfg.x_inv[0],
         "X^-1 (12), psi row, kg m^2/s; X constant, diagonal (paper: 0.0345 I3, Sec. V-B)"),
        ("XINV2", cfg.x_inv[1], "X^-1 (12), theta row, kg m^2/s"),
        ("XINV3", cfg.x_inv[2], "X^-1 (12), alpha row, kg m^2/s"),
        ("M11_HAT", nom["m11"], "m11^ = (mb^ + 2 mw^) r^2 + 2 Iwa^, kg m^2 (3)"),
        ("M12_HAT", nom["m12"], "m12^ = mb^ l^ r^, kg m^2 (3)"),
        ("M22_HAT", nom["m22"], "m22^ = mb^ l^2 + Iyy^, kg m^2 (3)"),
        ("M33_HAT", nom["m33"], "m33^ = 2 Iwd^ + (2 b^2/r^2)(Iwa^ + mw^ r^2) + Izz^, kg m^2 (3)"),
        ("IBL_HAT", nom["Ibl"], "Ibl^ = Ixx^ - Izz^ + mb^ l^2, kg m^2 (3), general inertia form"),
        ("GB_HAT", nom["Gb"], "Gb^ = mb^ g l^, N m (3)"),
        ("B_OVER_R", nom["b"] / nom["r"], "b^/r^ (b: HALF the wheel distance), yaw row of Eu (4)"),
        ("R_OVER_B", nom["r"] / nom["b"], "r^/b^, yaw input of uB (34)"),
        ("HALF_R_OVER_B", 0.5 * nom["r"] / nom["b"], "r^/(2 b^) of the compensation (23)"),
    ]  # fmt: skip
    if cfg.kind == k.KIND_DSC:
        k11, k12, k21, k22, T11, T12 = (float(v) for v in cfg.gains[:6])
        out += [
            ("K11", k11, "k11, 1/s: tilt surface S11 = theta (24), virtual control (26)"),
            ("K12", k12, "k12, 1/s: yaw surface S12 = alpha (24), virtual control (26)"),
            ("K21", k21, "k21, 1/s: decay rate of S21 = x4 - x4d (29), (33)"),
            ("K22", k22, "k22, 1/s: decay rate of S22 = x5 - x5d (29), (34)"),
            ("T11", T11, "T11, s: time constant of the x4d filter (27)"),
            ("T12", T12, "T12, s: time constant of the x5d filter (27)"),
            ("FILTER_A4", math.exp(-cfg.Ts / T11),
             "exp(-Ts/T11): filter (27) discretised exactly for a held x4_bar"),
            ("FILTER_A5", math.exp(-cfg.Ts / T12),
             "exp(-Ts/T12): filter (27) discretised exactly for a held x5_bar"),
        ]  # fmt: skip
    if cfg.kind == k.KIND_LINEAR:
        out.append(("K_LINEAR", cfg.gains.reshape(2, 5), "gain K of u = K y"))
    return out


def _emit_constants(cfg: _Config, body: str, upper: str, precision: str) -> str:
    """Definitions of the configuration constants that ``body`` uses."""
    lines = []
    for cname, value, comment in _constants(cfg):
        if not re.search(rf"\b{cname}\b", body):
            continue
        if cname == "TS":
            lit = f"{upper}SAMPLING_PERIOD"
        elif cname == "TORQUE_LIMIT":
            lit = f"{upper}TORQUE_LIMIT"
        elif cname == "K_LINEAR":
            lines.append(_emit_gain(np.asarray(value), precision))
            continue
        else:
            lit = _literal(float(value), precision)
        lines.append(f"/* {comment} */")
        lines.append(f"static const real {cname} = {lit};")
    return "\n".join(lines)


_EXPM2 = """\
/* exp of a real 2x2 matrix with real eigenvalues (cosh/sinh form, no cancellation). */
static void expm2(real a11, real a12, real a21, real a22, real e[4])
{
    const real m = `0.5` * (a11 + a22);
    const real d2 = `0.25` * ((a11 - a22) * (a11 - a22)) + a12 * a21; /* ((l1 - l2)/2)^2 */
    real w, ch, sh, em;
    if (d2 < `0.0`) { /* complex pair: impossible for X^-1 M^-1, M SPD; kept for safety */
        w = @sqrt@(-d2);
        ch = @cos@(w);
        sh = @sin@(w) / w;
    } else {
        w = @sqrt@(d2);
        ch = @cosh@(w);
        sh = (w > `1e-8`) ? @sinh@(w) / w : `1.0` + w * w / `6.0`;
    }
    em = @exp@(m);
    e[0] = em * (ch + sh * (a11 - m));
    e[1] = em * sh * a12;
    e[2] = em * sh * a21;
    e[3] = em * (ch + sh * (a22 - m));
}
"""

_NDO_UPDATE = """\
/* Advance the NDO state z over the last interval (11)-(12), exponential Euler.
 * With q, q' and the applied torque held at their values at the start of the interval,
 * z' = L (w - z), w = N^(q, q') - Eu u - p(q'), L = X^-1 M^-1(theta) frozen, whose exact
 * solution is z+ = w + exp(-L Ts)(z - w); exp(-L Ts) has eigenvalues in (0, 1) for any
 * Ts, so the update is stable. */
static void ndo_update(const @P@mem *m, @P@mem *o)
{
    const real th = m->prev_y[0];
    const real thd = m->prev_y[1];
    const real psd = m->prev_y[2];
    const real ald = m->prev_y[4];
    const real ur = m->u_r_applied;
    const real ul = m->u_l_applied;
    const real s = @sin@(th);
    const real c = @cos@(th);
    /* N^(q, q') of (4), nominal, flat ground */
    const real N1 = -M12_HAT * s * (thd * thd + ald * ald);
    const real N2 = -IBL_HAT * s * c * ald * ald - GB_HAT * s;
    const real N3 = `2.0` * IBL_HAT * s * c * ald * thd + M12_HAT * s * ald * psd;
    /* w = N^ - Eu u - p(q'), Eu of (4), p = X^-1 q' (12) */
    const real w1 = N1 - (ur + ul) - XINV1 * psd;
    const real w2 = N2 + (ur + ul) - XINV2 * thd;
    const real w3 = N3 - B_OVER_R * (ur - ul) - XINV3 * ald;
    /* L = X^-1 M^-1 (12): the psi-theta block and the yaw scalar */
    const real mc = M12_HAT * c;
    const real det = M11_HAT * M22_HAT - mc * mc;
    const real l11 = XINV1 * M22_HAT / det;
    const real l12 = -XINV1 * mc / det;
    const real l21 = -XINV2 * mc / det;
    const real l22 = XINV2 * M11_HAT / det;
    const real l33 = XINV3 / (IBL_HAT * s * s + M33_HAT);
    const real e33 = @exp@(-l33 * TS);
    const real dz1 = m->z[0] - w1;
    const real dz2 = m->z[1] - w2;
    real e[4];
    expm2(-l11 * TS, -l12 * TS, -l21 * TS, -l22 * TS, e);
    o->z[0] = w1 + e[0] * dz1 + e[1] * dz2;
    o->z[1] = w2 + e[2] * dz1 + e[3] * dz2;
    o->z[2] = w3 + e33 * (m->z[2] - w3);
}
"""

_DSC = """\
/* Virtual controls x4_bar, x5_bar (26). */
static void dsc_virtual(const real y[5], real *x4_bar, real *x5_bar)
{
    const real x2 = y[0];
    const real x3 = y[1];
    const real x4 = y[2];
    const real Mc12 = M12_HAT * @cos@(x2);                       /* (19) */
    const real x1 = (M11_HAT + Mc12) * x4 + (M22_HAT + Mc12) * x3; /* (18) */
    const real S11 = x2;                                         /* (24) */
    const real S12 = y[3];
    *x4_bar = ((M22_HAT + Mc12) * K11 * S11 + x1) / (M11_HAT + Mc12); /* (26) */
    *x5_bar = -K12 * S12;                                          /* (26) */
}

/* u_DSC (32)-(34) and the filter update (27). Reads m, writes o->x4d, o->x5d. */
static void dsc_law(const @P@mem *m, const real y[5], @P@mem *o, real sig[], real *u_r,
                    real *u_l)
{
    const real x2 = y[0];
    const real x3 = y[1];
    const real x4 = y[2];
    const real x5 = y[4];
    const real s = @sin@(x2);
    const real c = @cos@(x2);
    const real Mc12 = M12_HAT * c; /* (19) */
    const real Ms12 = M12_HAT * s;
    const real Gs12 = GB_HAT * s;
    const real A = M11_HAT * M22_HAT - Mc12 * Mc12;
    const real B = M33_HAT + IBL_HAT * s * s;
    const real x4d = m->x4d;
    const real x5d = m->x5d;
    const real S21 = x4 - x4d; /* (29) */
    const real S22 = x5 - x5d;
    real x4_bar, x5_bar, x4d_dot, x5d_dot, m22c, uA, uB;

    dsc_virtual(y, &x4_bar, &x5_bar);
    x4d_dot = (x4_bar - x4d) / T11; /* (27) */
    x5d_dot = (x5_bar - x5d) / T12;
    m22c = M22_HAT + Mc12;
    uA = -M22_HAT * Ms12 * x3 * x3 / m22c
         + (Ms12 * (IBL_HAT * c * c - M22_HAT) * x5 * x5 + Mc12 * Gs12) / m22c
         + A * x4d_dot / m22c
         - A * K21 * S21 / m22c; /* (33) */
    uB = R_OVER_B * (`2.0` * IBL_HAT * c * x3 + M12_HAT * x4) * s * x5
         + R_OVER_B * B * x5d_dot - R_OVER_B * B * K22 * S22; /* (34) */

    /* (27) discretised exactly for a held input: T x' + x = x_bar over one period */
    o->x4d = x4_bar + (x4d - x4_bar) * FILTER_A4;
    o->x5d = x5_bar + (x5d - x5_bar) * FILTER_A5;

    sig[@U@SIG_S11] = x2;
    sig[@U@SIG_S12] = y[3];
    sig[@U@SIG_S21] = S21;
    sig[@U@SIG_S22] = S22;
    sig[@U@SIG_X4D] = x4d;
    sig[@U@SIG_X5D] = x5d;
    sig[@U@SIG_X4_BAR] = x4_bar;
    sig[@U@SIG_X5_BAR] = x5_bar;
    *u_r = `0.5` * (uA + uB); /* (32) */
    *u_l = `0.5` * (uA - uB);
}
"""

_RESET = """\
void @P@reset(@P@mem *mem, const real y[5])
{
    int i;
    mem->u_r_applied = `0.0`;
    mem->u_l_applied = `0.0`;
@reset_z@@reset_dsc@    for (i = 0; i < 5; ++i) {
        mem->prev_y[i] = y[i];
    }
    mem->count = 0u;
}
"""

_RESET_Z_OBSERVER = """\
    /* (11)-(12): z(0) = -X^-1 q'(0), so that tau_d^(0) = 0 */
    mem->z[0] = -XINV1 * y[2];
    mem->z[1] = -XINV2 * y[1];
    mem->z[2] = -XINV3 * y[4];
"""

_RESET_Z_NONE = """\
    /* no observer configured (X^-1 = 0): z stays 0 */
    mem->z[0] = `0.0`;
    mem->z[1] = `0.0`;
    mem->z[2] = `0.0`;
"""

_RESET_DSC = """\
    dsc_virtual(y, &mem->x4d, &mem->x5d); /* (27): x4d(0) = x4_bar(0), x5d(0) = x5_bar(0) */
"""

_RESET_NO_DSC = """\
    mem->x4d = `0.0`; /* no DSC filters in this controller */
    mem->x5d = `0.0`;
"""

_STEP = """\
static real clip(real u)
{
    return u < -TORQUE_LIMIT ? -TORQUE_LIMIT : (u > TORQUE_LIMIT ? TORQUE_LIMIT : u);
}

void @P@step(const @P@mem *in, @P@mem *out, const real y[5], real torque[2],
@step_indent@real signals[@U@N_SIGNALS])
{
    const @P@mem m = *in; /* read all first: in and out may be the same struct */
    @P@mem o = m;
    real sig[@U@N_SIGNALS];
    real ur, ul;
@step_decl@    int i;

    for (i = 0; i < @U@N_SIGNALS; ++i) {
        sig[i] = @nan@;
    }
@step_body@
    sig[@U@SIG_U_RAW_R] = ur; /* before saturation */
    sig[@U@SIG_U_RAW_L] = ul;
    ur = clip(ur);
    ul = clip(ul);
    for (i = 0; i < 5; ++i) {
        o.prev_y[i] = y[i];
    }
    o.count = (m.count < UINT32_MAX) ? m.count + 1u : m.count;
    /* until the application reports the applied torque, assume the command was applied */
    o.u_r_applied = ur;
    o.u_l_applied = ul;
    torque[0] = ur;
    torque[1] = ul;
    if (signals != 0) {
        for (i = 0; i < @U@N_SIGNALS; ++i) {
            signals[i] = sig[i];
        }
    }
    *out = o;
}

void @P@applied(@P@mem *mem, real u_r, real u_l)
{
    mem->u_r_applied = u_r;
    mem->u_l_applied = u_l;
}
"""

_STEP_OBSERVER = """\
    if (m.count > 0u) {
        ndo_update(&m, &o); /* (11)-(12) over the interval that just ended */
    }
"""

_STEP_ZERO = """\
    ur = `0.0`; /* zero-torque controller (open loop) */
    ul = `0.0`;
"""

_STEP_LINEAR = """\
    ur = `0.0`; /* u = K y */
    ul = `0.0`;
    for (i = 0; i < 5; ++i) {
        ur += K_LINEAR[0][i] * y[i];
        ul += K_LINEAR[1][i] * y[i];
    }
"""

_STEP_DSC = """\
    dsc_law(&m, y, &o, sig, &ur, &ul); /* u_DSC (32)-(34), filters (27) */
"""

_STEP_TAU = """\
    /* (11): tau_d^ = z + p(q'), p = X^-1 q' (12); the observer runs whether or not its
     * estimate is used, as a monitoring signal */
    tau1 = o.z[0] + XINV1 * y[2];
    tau2 = o.z[1] + XINV2 * y[1];
    tau3 = o.z[2] + XINV3 * y[4];
    sig[@U@SIG_TAU_HAT_1] = tau1;
    sig[@U@SIG_TAU_HAT_2] = tau2;
    sig[@U@SIG_TAU_HAT_3] = tau3;
"""

_STEP_TAU_NONE = """\
    /* no observer configured (X^-1 = 0): tau_d^ = 0 */
    sig[@U@SIG_TAU_HAT_1] = `0.0`;
    sig[@U@SIG_TAU_HAT_2] = `0.0`;
    sig[@U@SIG_TAU_HAT_3] = `0.0`;
"""

_STEP_COMPENSATION = """\
    {
        /* NDO compensation u_d (23), added to the control (22) */
        const real Mc12 = M12_HAT * @cos@(y[0]);
        const real common = (-M22_HAT * tau1 + Mc12 * tau2) / (`2.0` * (M22_HAT + Mc12));
        const real udr = common - HALF_R_OVER_B * tau3;
        const real udl = common + HALF_R_OVER_B * tau3;
        ur += udr; /* (22) */
        ul += udl;
        sig[@U@SIG_U_D_R] = udr;
        sig[@U@SIG_U_D_L] = udl;
    }
"""


def _render(controller: CompiledController, name: str, precision: str) -> tuple[str, str]:
    """The header and source text of ``controller``."""
    cfg = _Config(controller)
    fn = {f: f if precision == "double" else f + "f"
          for f in ("sin", "cos", "exp", "cosh", "sinh", "sqrt")}  # fmt: skip
    subs = {
        "P": f"{name}_",
        "U": f"{name.upper()}_",
        "nan": "(double)NAN" if precision == "double" else "NAN",
        "step_indent": " " * len(f"void {name}_step("),
        **fn,
    }
    parts = []
    if cfg.observer:
        parts += [_EXPM2, _NDO_UPDATE]
    if cfg.kind == k.KIND_DSC:
        parts.append(_DSC)
    reset = _RESET.replace("@reset_z@", _RESET_Z_OBSERVER if cfg.observer else _RESET_Z_NONE)
    reset = reset.replace("@reset_dsc@", _RESET_DSC if cfg.kind == k.KIND_DSC else _RESET_NO_DSC)
    body = [_STEP_OBSERVER] if cfg.observer else []
    body.append({k.KIND_ZERO: _STEP_ZERO, k.KIND_LINEAR: _STEP_LINEAR,
                 k.KIND_DSC: _STEP_DSC}[cfg.kind])  # fmt: skip
    body.append(_STEP_TAU if cfg.observer else _STEP_TAU_NONE)
    if cfg.ndo:
        body.append(_STEP_COMPENSATION)
    step = _STEP.replace("@step_body@", "".join(body).rstrip("\n"))
    step = step.replace("@step_decl@", "    real tau1, tau2, tau3;\n" if cfg.observer else "")
    parts += [reset, step]
    code = _fill("\n".join(parts), subs, precision)
    constants = _emit_constants(cfg, code, subs["U"], precision)

    intro = _intro(controller, cfg, name, precision)
    rule = "/* ---- {} " + "-" * 60
    source = "\n".join([
        intro,
        f'#include "{name}.h"',
        "",
        "#include <math.h>",
        "#include <stdint.h>",
        "",
        f"typedef {name}_real real;",
        "",
        rule.format("configuration")[:88] + " */",
        constants,
        "",
        rule.format("per-sample code")[:88] + " */",
        code,
    ])  # fmt: skip
    return _header(cfg, name, precision, intro), source

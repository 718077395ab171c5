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

from mwip.codegen._common import (
    TRACKING_KINDS,
    Config,
    controller_intro,
    emit_gain,
    fill,
    gain_table,
    header_text,
    literal,
    module_place,
    nominal_constants,
    source_text,
    write_module,
)
from mwip.codegen.classic import exports_classic, render_classic
from mwip.codegen.fast import render_fast
from mwip.control import _kernels as k
from mwip.control.base import CompiledController
from mwip.errors import ParameterError

__all__ = ["export_c"]

_PRECISIONS = ("double", "float")
_FORMS = ("exact", "fast")


def export_c(
    controller,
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
    controller : CompiledController or ClassicController
        Any built-in controller: ``ZeroController``, ``StateFeedback``/``LQR``, ``DSC``,
        ``DSCNDO``, the drive trackers, or one wrapped by ``NDO.wrap``; or a classic
        controller of docs/controllers/ (PID, LQG, SMC, ADRC, MPC, backstepping:
        :mod:`mwip.codegen.classic`, exact form only).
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
        Replace existing files; otherwise an existing file raises
        :class:`~mwip.errors.OutputExistsError` (a ``FileExistsError``).
    form : {"exact", "fast"}
        ``"exact"``: the kernel's operations in the kernel's order (bit for bit with the
        Python kernel in double on the host). ``"fast"``: the same algorithm rearranged
        for a small microcontroller, equal to the kernel up to rounding (see
        :mod:`mwip.codegen.fast`: one sin/cos per step, constants folded at generation
        time, the NDO's exponentials as polynomials with a stated error bound).

    Returns
    -------
    list of Path
        ``[header, source]``.
    """
    classic = exports_classic(controller)
    if not (classic or isinstance(controller, CompiledController)):
        raise ParameterError(
            "export_c needs a built-in controller (mwip.control.CompiledController) or a "
            "classic one (docs/controllers/: the ClassicController of pid, lqg, smc, adrc, "
            f"mpc, backstepping), got {type(controller).__name__}"
        )
    if precision not in _PRECISIONS:
        raise ParameterError(f"precision = {precision!r}: must be 'double' or 'float'")
    if form not in _FORMS:
        raise ParameterError(f"form = {form!r}: must be 'exact' or 'fast'")
    if form == "fast":
        _check_fast(controller)
    folder, name = module_place(path_or_dir, name, "mwip_ctrl")
    if classic:
        header, source = render_classic(controller, name, precision)
    elif form == "fast":
        header, source = render_fast(controller, name, precision)
    else:
        header, source = _render(controller, name, precision)
    _check_finite_code(header + source, controller)
    paths = write_module(folder, name, header, source, overwrite)
    return paths


def _check_fast(controller) -> None:
    """Refuse what the fast form does not carry: the tracking kinds and the classic ones."""
    if exports_classic(controller):
        raise ParameterError(
            f"form = 'fast': controller {controller.name!r} is a classic controller, which "
            "has no separate fast form (mwip.codegen.classic); allowed: form='exact' "
            "(the default; without --fast)"
        )
    kind = float(controller.config[k.C_KIND])
    if kind in TRACKING_KINDS:
        raise ParameterError(
            f"form = 'fast': controller {controller.name!r} tracks a command (kind "
            f"{int(kind)}, docs/drive.md); the fast form knows the paper's controllers only: "
            "export it with form='exact' (the default; without --fast)"
        )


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


def _constants(cfg: Config) -> list[tuple[str, float | np.ndarray, str]]:
    """(name, value or gain array, comment) of every configuration constant.

    TS and TORQUE_LIMIT are written as the header's macros, not as their values.
    """
    nom = cfg.nominal
    out: list[tuple[str, float | np.ndarray, str]] = [
        ("TS", cfg.Ts, "sampling period Ts, s (zero-order hold; paper: 5 ms, Sec. V-B)"),
        ("TORQUE_LIMIT", cfg.limit,
         "saturation of the commanded torque per wheel, N m (output is clipped to it)"),
        ("XINV1", cfg.x_inv[0],
         "X^-1 (12), psi row, kg m^2/s; X constant, diagonal (paper: 0.0345 I3, Sec. V-B)"),
        ("XINV2", cfg.x_inv[1], "X^-1 (12), theta row, kg m^2/s"),
        ("XINV3", cfg.x_inv[2], "X^-1 (12), alpha row, kg m^2/s"),
        *nominal_constants(nom, ("M11_HAT", "M12_HAT", "M22_HAT", "M33_HAT", "IBL_HAT",
                                 "GB_HAT", "B_OVER_R", "R_OVER_B", "HALF_R_OVER_B",
                                 "M12C_HAT", "R_HAT")),
    ]  # fmt: skip
    if cfg.kind in (k.KIND_DSC, k.KIND_DRIVE):
        k11, k12, k21, k22, T11, T12 = (float(v) for v in cfg.gains[:6])
        ref = (" - theta_d", " - alpha_d") if cfg.tracking else ("", "")
        out += [
            ("K11", k11, f"k11, 1/s: tilt surface S11 = theta{ref[0]} (24), virtual control (26)"),
            ("K12", k12, f"k12, 1/s: yaw surface S12 = alpha{ref[1]} (24), virtual control (26)"),
            ("K21", k21, "k21, 1/s: decay rate of S21 = x4 - x4d (29), (33)"),
            ("K22", k22, "k22, 1/s: decay rate of S22 = x5 - x5d (29), (34)"),
            ("T11", T11, "T11, s: time constant of the x4d filter (27)"),
            ("T12", T12, "T12, s: time constant of the x5d filter (27)"),
            ("FILTER_A4", math.exp(-cfg.Ts / T11),
             "exp(-Ts/T11): filter (27) discretised exactly for a held x4_bar"),
            ("FILTER_A5", math.exp(-cfg.Ts / T12),
             "exp(-Ts/T12): filter (27) discretised exactly for a held x5_bar"),
        ]  # fmt: skip
    if cfg.kind == k.KIND_DRIVE:
        C = cfg.config
        T = float(C[k.G_TTH])
        out += [
            ("KX", float(C[k.G_KX]), "k_x, rad/m: tilt command per m of position error"),
            ("KV", float(C[k.G_KV]), "k_v, rad s/m: tilt command per m/s of speed error"),
            ("KI", float(C[k.G_KI]), "k_i, rad/(m s): tilt command per m s of integral xi"),
            ("T_THETA", T, "T_theta, s: time constant of the tilt-reference filter"),
            ("THETA_MAX", float(C[k.G_THMAX]), "theta_max, rad: bound of the tilt command"),
            ("FILTER_ATH", math.exp(-cfg.Ts / T),
             "exp(-Ts/T_theta): the tilt-reference filter discretised exactly for a held "
             "theta_cmd"),
        ]  # fmt: skip
    if cfg.kind == k.KIND_LINEAR:
        out.append(("K_LINEAR", cfg.gains.reshape(2, 5), "gain K of u = K y"))
    if cfg.kind == k.KIND_LQI:
        K = cfg.config[k.C_GAIN : k.C_GAIN + 2 * k.LQI_N].reshape(2, k.LQI_N)
        out.append(("K_LQI", K, "gain K of u = K z"))
    return out


def _emit_lqi_gain(K: np.ndarray, precision: str) -> str:
    return gain_table(
        "K_LQI", K, precision,
        "/* Gain K of the LQI u = K z (docs/drive.md), N m per unit of z; columns on\n"
        " * z = [theta (rad), theta_dot (rad/s), psi_dot - v_d/r^ (rad/s), alpha - alpha_d\n"
        " * (rad), alpha_dot - omega_d (rad/s), e_x/r^ (rad), xi/r^ (rad s)]. */\n",
    )  # fmt: skip


def _emit_constants(cfg: Config, body: str, upper: str, precision: str) -> str:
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
            lines.append(emit_gain(np.asarray(value), precision))
            continue
        elif cname == "K_LQI":
            lines.append(_emit_lqi_gain(np.asarray(value), precision))
            continue
        else:
            lit = literal(float(value), precision)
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
    const real mc = M12_HAT * c@m12c@;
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

_DSC_VIRTUAL = """\
/* Virtual controls x4_bar, x5_bar (26). */
static void dsc_virtual(const real y[5], real *x4_bar, real *x5_bar)
{
    const real x2 = y[0];
    const real x3 = y[1];
    const real x4 = y[2];
    const real Mc12 = M12_HAT * @cos@(x2)@m12c@;                       /* (19) */
    const real x1 = (M11_HAT + Mc12) * x4 + (M22_HAT + Mc12) * x3; /* (18) */
    const real S11 = x2;                                         /* (24) */
    const real S12 = y[3];
    *x4_bar = ((M22_HAT + Mc12) * K11 * S11 + x1) / (M11_HAT + Mc12); /* (26) */
    *x5_bar = -K12 * S12;                                          /* (26) */
}

"""

_DSC_LAW_HEAD = """\
/* u_DSC (32)-(34) and the filter update (27). Reads m, writes o->x4d, o->x5d. */
static void dsc_law(const @P@mem *m, const real y[5], @P@mem *o, real sig[], real *u_r,
                    real *u_l)
"""

_DSC_INNER_HEAD = """\
/* Step 2 of DSC, (27)-(34), for given virtual controls x4_bar, x5_bar: u_DSC (32)-(34)
 * and the filter update (27). Reads m, writes o->x4d, o->x5d. */
static void dsc_inner(const @P@mem *m, const real y[5], @P@mem *o, real sig[], real x4_bar,
                      real x5_bar, real *u_r, real *u_l)
"""

_DSC = """\
{
    const real x2 = y[0];
    const real x3 = y[1];
    const real x4 = y[2];
    const real x5 = y[4];
    const real s = @sin@(x2);
    const real c = @cos@(x2);
    const real Mc12 = M12_HAT * c@m12c@; /* (19) */
    const real Ms12 = M12_HAT * s;
    const real Gs12 = GB_HAT * s;
    const real A = M11_HAT * M22_HAT - Mc12 * Mc12;
    const real B = M33_HAT + IBL_HAT * s * s;
    const real x4d = m->x4d;
    const real x5d = m->x5d;
    const real S21 = x4 - x4d; /* (29) */
    const real S22 = x5 - x5d;
    real @law_decl@x4d_dot, x5d_dot, m22c, uA, uB;

@law_virtual@    x4d_dot = (x4_bar - x4d) / T11; /* (27) */
    x5d_dot = (x5_bar - x5d) / T12;
    m22c = M22_HAT + Mc12;
@yaw_note@    uA = -M22_HAT * Ms12 * x3 * x3 / m22c
         + (@yaw_term@ * x5 * x5 + Mc12 * Gs12) / m22c
         + A * x4d_dot / m22c
         - A * K21 * S21 / m22c; /* (33) */
    uB = R_OVER_B * (`2.0` * IBL_HAT * c * x3 + M12_HAT * x4) * s * x5
         + R_OVER_B * B * x5d_dot - R_OVER_B * B * K22 * S22; /* (34) */

    /* (27) discretised exactly for a held input: T x' + x = x_bar over one period */
    o->x4d = x4_bar + (x4d - x4_bar) * FILTER_A4;
    o->x5d = x5_bar + (x5d - x5_bar) * FILTER_A5;

@law_sig@    sig[@U@SIG_S21] = S21;
    sig[@U@SIG_S22] = S22;
    sig[@U@SIG_X4D] = x4d;
    sig[@U@SIG_X5D] = x5d;
    sig[@U@SIG_X4_BAR] = x4_bar;
    sig[@U@SIG_X5_BAR] = x5_bar;
    *u_r = `0.5` * (uA + uB); /* (32) */
    *u_l = `0.5` * (uA - uB);
}
"""

_DRIVE_VIRTUAL = """\
/* Virtual controls of the tracking DSC (docs/drive.md): (26) with the surfaces
 * S11 = theta - theta_d, S12 = alpha - alpha_d (the paper's (24) with references) and
 * the references' rates fed forward,
 *   x4_bar = ((m22^ + Mc12)(k11 S11 - theta_d') + x1) / (m11^ + Mc12)
 *   x5_bar = omega_d - k12 S12,
 * so that x4 = x4_bar, x5 = x5_bar give S11' = -k11 S11 and S12' = -k12 S12. */
static void drive_virtual(const real y[5], real theta_d, real theta_d_dot, real omega_d,
                          real alpha_d, real *x4_bar, real *x5_bar)
{
    const real Mc12 = M12_HAT * @cos@(y[0])@m12c@;                         /* (19) */
    const real x1 = (M11_HAT + Mc12) * y[2] + (M22_HAT + Mc12) * y[1]; /* (18) */
    const real S11 = y[0] - theta_d;
    const real S12 = y[3] - alpha_d;
    *x4_bar = ((M22_HAT + Mc12) * (K11 * S11 - theta_d_dot) + x1) / (M11_HAT + Mc12);
    *x5_bar = omega_d - K12 * S12;
}

"""

_ODOMETRY = """\
/* Odometry (docs/drive.md), forward Euler at Ts, from the measured wheel speed and the
 * command; the values at this sample are returned, the memory gets those of the next:
 *   e_x[k+1] = e_x[k] + Ts (r^ psi_dot[k] - v_d[k])    position error, m
 *   xi[k+1]  = xi[k] + Ts e_x[k]                        its integral, m s
 *   alpha_d[k+1] = alpha_d[k] + Ts omega_d[k]           yaw reference, rad
 * e_v = r^ psi_dot - v_d (m/s) is the speed error. */
static void odometry(const @P@mem *m, const real y[5], real v_d, real omega_d, @P@mem *o,
                     real sig[], real *e_x, real *e_v, real *alpha_d)
{
    *e_x = m->e_x;
    *e_v = R_HAT * y[2] - v_d;
    *alpha_d = m->alpha_d;
    o->e_x = *e_x + *e_v * TS;
    o->xi = m->xi + *e_x * TS;
    o->alpha_d = *alpha_d + omega_d * TS;
    sig[@U@SIG_POS_ERR] = *e_x;
    sig[@U@SIG_ALPHA_D] = *alpha_d;
}

"""

_DRIVE_LAW = """\
/* Tracking DSC (docs/drive.md): odometry -> tilt reference -> DSC (24)-(34).
 * Outer loop: theta_cmd = theta_ff - (k_x e_x + k_v e_v + k_i xi), |theta_cmd| <= theta_max,
 * filtered T_theta theta_d' + theta_d = theta_cmd (exactly for a held theta_cmd), whose
 * derivative theta_d' = (theta_cmd - theta_d)/T_theta is known exactly. Reads the NDO
 * state already advanced to this sample (o->z). */
static void drive_law(const @P@mem *m, const real y[5], real v_d, real omega_d, @P@mem *o,
                      real sig[], real *u_r, real *u_l)
{
    real e_x, e_v, alpha_d, theta_ff, theta_cmd, theta_d, theta_d_dot, x4_bar, x5_bar;

    odometry(m, y, v_d, omega_d, o, sig, &e_x, &e_v, &alpha_d);
@lean_ff@    theta_cmd = theta_ff - (KX * e_x + KV * e_v + KI * m->xi);
    theta_cmd = theta_cmd < -THETA_MAX ? -THETA_MAX
                                       : (theta_cmd > THETA_MAX ? THETA_MAX : theta_cmd);
    theta_d = m->theta_d;
    theta_d_dot = (theta_cmd - theta_d) / T_THETA;
    o->theta_d = theta_cmd + (theta_d - theta_cmd) * FILTER_ATH;
    drive_virtual(y, theta_d, theta_d_dot, omega_d, alpha_d, &x4_bar, &x5_bar);
    sig[@U@SIG_S11] = y[0] - theta_d;
    sig[@U@SIG_S12] = y[3] - alpha_d;
    sig[@U@SIG_THETA_D] = theta_d;
    sig[@U@SIG_THETA_FF] = theta_ff;
    dsc_inner(m, y, o, sig, x4_bar, x5_bar, u_r, u_l);
}

"""

_LEAN_FF = """\
    {
        /* Lean feedforward (docs/drive.md, from (21a) and (11)): at rest the momentum
         * x1 stays constant when sin(theta_ff) = -(tau1^ + tau2^)/Gb^, bounded to +-0.9 */
        const real tau12 = o->z[0] + XINV1 * y[2] + o->z[1] + XINV2 * y[1];
        real ratio = -tau12 / GB_HAT;
        ratio = ratio < `-0.9` ? `-0.9` : (ratio > `0.9` ? `0.9` : ratio);
        theta_ff = @asin@(ratio);
    }
"""

_NO_LEAN_FF = """\
    theta_ff = `0.0`; /* lean feedforward off */
"""

_LQI_LAW = """\
/* LQI (docs/drive.md): u = K z on the tracking-error state
 *   z = [theta, theta_dot, e_v/r^, alpha - alpha_d, alpha_dot - omega_d, e_x/r^, xi/r^]. */
static void lqi_law(const @P@mem *m, const real y[5], real v_d, real omega_d, @P@mem *o,
                    real sig[], real *u_r, real *u_l)
{
    real e_x, e_v, alpha_d, z0, z1, z2, z3, z4, z5, z6;

    odometry(m, y, v_d, omega_d, o, sig, &e_x, &e_v, &alpha_d);
    z0 = y[0];
    z1 = y[1];
    z2 = e_v / R_HAT;
    z3 = y[3] - alpha_d;
    z4 = y[4] - omega_d;
    z5 = e_x / R_HAT;
    z6 = m->xi / R_HAT;
    *u_r = K_LQI[0][0] * z0 + K_LQI[0][1] * z1 + K_LQI[0][2] * z2 + K_LQI[0][3] * z3
           + K_LQI[0][4] * z4 + K_LQI[0][5] * z5 + K_LQI[0][6] * z6;
    *u_l = K_LQI[1][0] * z0 + K_LQI[1][1] * z1 + K_LQI[1][2] * z2 + K_LQI[1][3] * z3
           + K_LQI[1][4] * z4 + K_LQI[1][5] * z5 + K_LQI[1][6] * z6;
}

"""

_RESET_TRACK = """\
    /* docs/drive.md: the odometry starts at 0, the yaw reference at the measured heading */
    mem->e_x = `0.0`;
    mem->xi = `0.0`;
    mem->theta_d = `0.0`;
    mem->alpha_d = y[3];
"""

_RESET_DRIVE = """\
    /* (27): x4d(0), x5d(0) = the virtual controls with theta_d = theta_d' = omega_d = 0 */
    drive_virtual(y, `0.0`, `0.0`, `0.0`, mem->alpha_d, &mem->x4d, &mem->x5d);
"""

_STEP_PARAMS = "const real y[5], real torque[2],\n@step_indent@real signals[@U@N_SIGNALS]"
_STEP_PARAMS_COMMAND = (
    "const real y[5],\n@step_indent@real v_d, real omega_d, real torque[2],\n"
    "@step_indent@real signals[@U@N_SIGNALS]"
)

_RESET = """\
void @P@reset(@P@mem *mem, const real y[5])
{
    int i;
    mem->u_r_applied = `0.0`;
    mem->u_l_applied = `0.0`;
@reset_z@@reset_track@@reset_dsc@    for (i = 0; i < 5; ++i) {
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

void @P@step(const @P@mem *in, @P@mem *out, @step_params@)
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

_STEP_DRIVE = """\
    drive_law(&m, y, v_d, omega_d, &o, sig, &ur, &ul); /* docs/drive.md; (24)-(34) */
"""

_STEP_LQI = """\
    lqi_law(&m, y, v_d, omega_d, &o, sig, &ur, &ul); /* u = K z, docs/drive.md */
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
        const real Mc12 = M12_HAT * @cos@(y[0])@m12c@;
        const real common = (-M22_HAT * tau1 + Mc12 * tau2) / (`2.0` * (M22_HAT + Mc12));
        const real udr = common - HALF_R_OVER_B * tau3;
        const real udl = common + HALF_R_OVER_B * tau3;
        ur += udr; /* (22) */
        ul += udl;
        sig[@U@SIG_U_D_R] = udr;
        sig[@U@SIG_U_D_L] = udl;
    }
"""


def _law(template: str, *, inner: bool) -> str:
    """Write the body of dsc_law or of dsc_inner.

    dsc_law computes the virtual controls (26) inside; dsc_inner takes the tracking DSC's
    virtual controls (its S11, S12 are set by the caller).
    """
    if inner:
        return (template.replace("@law_decl@", "").replace("@law_virtual@", "")
                .replace("@law_sig@", ""))  # fmt: skip
    return (
        template.replace("@law_decl@", "x4_bar, x5_bar, ")
        .replace("@law_virtual@", "    dsc_virtual(y, &x4_bar, &x5_bar);\n")
        .replace("@law_sig@", "    sig[@U@SIG_S11] = x2;\n    sig[@U@SIG_S12] = y[3];\n")
    )


def _render(controller: CompiledController, name: str, precision: str) -> tuple[str, str]:
    """Render the header and source text of ``controller``."""
    cfg = Config(controller)
    fn = {f: f if precision == "double" else f + "f"
          for f in ("sin", "cos", "exp", "cosh", "sinh", "sqrt", "asin")}  # fmt: skip
    rotors = cfg.nominal["m12c"] != 0.0  # the kernel's m12c terms; + 0.0 is left out
    subs = {
        "P": f"{name}_",
        "U": f"{name.upper()}_",
        "nan": "(double)NAN" if precision == "double" else "NAN",
        "step_indent": " " * len(f"void {name}_step("),
        "m12c": " + M12C_HAT" if rotors else "",
        # (33): the paper's yaw term, or its general form with m12c (docs/rotor.md, 4)
        "yaw_term": "(Mc12 * IBL_HAT * s * c - M22_HAT * Ms12)" if rotors
        else "Ms12 * (IBL_HAT * c * c - M22_HAT)",
        "yaw_note": "    /* (33) in its general form with the rotors' m12c (docs/rotor.md, 4) */\n"
        if rotors else "",
        **fn,
    }  # fmt: skip
    parts = []
    if cfg.observer:
        parts += [_EXPM2, _NDO_UPDATE]
    if cfg.kind == k.KIND_DSC:
        parts.append(_DSC_VIRTUAL + _DSC_LAW_HEAD + _law(_DSC, inner=False))
    if cfg.kind == k.KIND_DRIVE:
        lean = _LEAN_FF if cfg.config[k.G_FF] != 0.0 else _NO_LEAN_FF
        parts += [_DRIVE_VIRTUAL.rstrip("\n") + "\n", _DSC_INNER_HEAD + _law(_DSC, inner=True),
                  _ODOMETRY.rstrip("\n") + "\n",
                  _DRIVE_LAW.replace("@lean_ff@", lean).rstrip("\n") + "\n"]  # fmt: skip
    if cfg.kind == k.KIND_LQI:
        parts += [_ODOMETRY.rstrip("\n") + "\n", _LQI_LAW.rstrip("\n") + "\n"]
    reset = _RESET.replace("@reset_z@", _RESET_Z_OBSERVER if cfg.observer else _RESET_Z_NONE)
    reset = reset.replace("@reset_track@", _RESET_TRACK if cfg.tracking else "")
    reset_dsc = {k.KIND_DSC: _RESET_DSC, k.KIND_DRIVE: _RESET_DRIVE}.get(cfg.kind, _RESET_NO_DSC)
    reset = reset.replace("@reset_dsc@", reset_dsc)
    body = [_STEP_OBSERVER] if cfg.observer else []
    body.append({k.KIND_ZERO: _STEP_ZERO, k.KIND_LINEAR: _STEP_LINEAR, k.KIND_DSC: _STEP_DSC,
                 k.KIND_DRIVE: _STEP_DRIVE, k.KIND_LQI: _STEP_LQI}[cfg.kind])  # fmt: skip
    body.append(_STEP_TAU if cfg.observer else _STEP_TAU_NONE)
    if cfg.ndo:
        body.append(_STEP_COMPENSATION)
    step = _STEP.replace("@step_params@", _STEP_PARAMS_COMMAND if cfg.tracking else _STEP_PARAMS)
    step = step.replace("@step_body@", "".join(body).rstrip("\n"))
    step = step.replace("@step_decl@", "    real tau1, tau2, tau3;\n" if cfg.observer else "")
    parts += [reset, step]
    code = fill("\n".join(parts), subs, precision)
    constants = _emit_constants(cfg, code, subs["U"], precision)

    intro = controller_intro(controller, cfg, name, precision)
    source = source_text(intro, name, constants, code)
    return header_text(cfg, name, precision, intro), source

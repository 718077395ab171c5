"""What the exact and the fast C forms share.

Literals, templates, the configuration read through names, the opening comment, the
header file and the signal enum.

:mod:`mwip.codegen.exact` (the exact form and :func:`~mwip.codegen.exact.export_c`) and
:mod:`mwip.codegen.fast` (the fast form) both build on these; neither imports the other's
renderer internals.
"""

from __future__ import annotations

import math
import re
import textwrap
from pathlib import Path

import numpy as np

from mwip._files import write_file
from mwip.control import _kernels as k
from mwip.control.base import CompiledController
from mwip.errors import OutputExistsError, ParameterError
from mwip.plant.params import PARAM_LAYOUT

_KIND_NAMES = {k.KIND_ZERO: "zero torque", k.KIND_LINEAR: "linear feedback u = K y",
               k.KIND_DSC: "dynamic surface control (24)-(34)",
               k.KIND_DRIVE: "speed and yaw-rate tracking dynamic surface control "
               "(docs/drive.md: odometry, outer loop, lean feedforward, (24)-(34) with "
               "references)",
               k.KIND_LQI: "LQR with integral action on the odometry (LQI, "
               "docs/drive.md)"}  # fmt: skip
#: The kinds whose step takes the command (v_d, omega_d) and whose memory and signals
#: extend the paper's (mwip.control._kernels: M_EPOS.., S_THETA_D..).
TRACKING_KINDS = (k.KIND_DRIVE, k.KIND_LQI)
_PAPER = (
    'Huang, Ri, Liu, Wang, Kim, Pak, "Nonlinear Disturbance Observer-Based Dynamic Surface '
    'Control of Mobile Wheeled Inverted Pendulum", IEEE Trans. Control Systems Technology, '
    "2015, doi 10.1109/TCST.2015.2404897"
)


#: The nominal model's constants of the generated code, one row each for every form
#: (exact, fast, classic): name -> (its value from the nominal parameters ``nom``, the
#: comment written beside it). The paper's symbols with a hat are the controller's
#: nominal values; equation numbers are the paper's.
_NOMINAL: dict = {
    "M11_HAT": (lambda n: n["m11"], "m11^ = (mb^ + 2 mw^) r^2 + 2 Iwa^, kg m^2 (3)"),
    "M12_HAT": (lambda n: n["m12"], "m12^ = mb^ l^ r^, kg m^2 (3)"),
    "M22_HAT": (lambda n: n["m22"], "m22^ = mb^ l^2 + Iyy^, kg m^2 (3)"),
    "M33_HAT": (lambda n: n["m33"],
                "m33^ = 2 Iwd^ + (2 b^2/r^2)(Iwa^ + mw^ r^2) + Izz^, kg m^2 (3)"),
    "M11M22_HAT": (lambda n: n["m11"] * n["m22"], "m11^ m22^, kg^2 m^4"),
    "IBL_HAT": (lambda n: n["Ibl"],
                "Ibl^ = Ixx^ - Izz^ + mb^ l^2, kg m^2 (3), general inertia form"),
    "GB_HAT": (lambda n: n["Gb"], "Gb^ = mb^ g l^, N m (3)"),
    "M12C_HAT": (lambda n: n["m12c"],
                 "m12c^ = 2 J_m^ N^ (1 - N^), kg m^2: the rotors' constant coupling, "
                 "M12 = m12^ cos(theta) + m12c^ (docs/rotor.md, 3-4)"),
    "B_OVER_R": (lambda n: n["b"] / n["r"],
                 "b^/r^ (b: HALF the wheel distance), yaw row of Eu (4)"),
    "R_OVER_B": (lambda n: n["r"] / n["b"],
                 "r^/b^ (b: HALF the wheel distance), yaw input of uB (34)"),
    "HALF_R_OVER_B": (lambda n: 0.5 * n["r"] / n["b"],
                      "r^/(2 b^) of the compensation (23) and the torques (32)-(34)"),
    "R_HAT": (lambda n: n["r"], "r^, wheel radius, m: odometry (docs/drive.md)"),
}  # fmt: skip


def nominal_constants(
    nom: dict[str, float], names: tuple[str, ...]
) -> list[tuple[str, float, str]]:
    """Return ``(name, value, comment)`` of the nominal-model constants ``names``.

    Parameters
    ----------
    nom : dict
        The controller's nominal parameters by name (:data:`mwip.plant.params.PARAM_LAYOUT`
        and the derived ``m11``, ``m12``, ...), SI units.
    names : tuple of str
        The constants wanted, in the order they are written (keys of the one table
        ``_NOMINAL`` of this module).
    """
    return [(nm, float(_NOMINAL[nm][0](nom)), _NOMINAL[nm][1]) for nm in names]


def literal(value: float, precision: str) -> str:
    """Write ``value`` as a C literal that parses to exactly it (double) or its nearest float."""
    value = float(value)
    if math.isinf(value):
        text = "HUGE_VAL" if precision == "double" else "HUGE_VALF"
        return text if value > 0 else "-" + text
    if precision == "double":
        text = repr(value)
    else:
        text = str(np.float32(value))  # shortest digits that give back this float
    if not any(ch in text for ch in ".eE"):
        text += ".0"
    return text if precision == "double" else text + "f"


def fill(template: str, subs: dict[str, str], precision: str) -> str:
    """``@key@`` -> ``subs[key]``; ```1.5``` -> a literal of the precision."""
    text = re.sub(r"`([^`]+)`", lambda m: literal(float(m.group(1)), precision), template)
    return re.sub(r"@(\w+)@", lambda m: subs[m.group(1)], text)


class Config:
    """The configuration array C, read through names."""

    def __init__(self, controller: CompiledController):
        C = np.asarray(controller.config, dtype=np.float64)
        self.kind = int(C[k.C_KIND])
        if self.kind not in _KIND_NAMES or float(self.kind) != C[k.C_KIND]:
            raise ParameterError(f"controller kind {C[k.C_KIND]!r} is not one export_c knows")
        self.ndo = C[k.C_NDO] != 0.0
        self.x_inv = tuple(float(v) for v in C[k.C_XINV : k.C_XINV + 3])
        # With X^-1 = 0 the observer state z stays 0 and tau_d^ = 0 exactly.
        self.observer = self.ndo or any(v != 0.0 for v in self.x_inv)
        self.Ts = float(C[k.C_TS])
        self.limit = float(C[k.C_LIMIT])
        self.nominal = {n: float(C[k.C_NOM + i]) for i, n in enumerate(PARAM_LAYOUT)}
        self.gains = C[k.C_GAIN : k.C_GAIN + 10].copy()
        self.config = C.copy()
        self.tracking = self.kind in TRACKING_KINDS
        self.uses_nominal = self.observer or self.kind in (k.KIND_DSC, *TRACKING_KINDS)


def gain_table(cname: str, K: np.ndarray, precision: str, comment: str) -> str:
    """``comment`` (C comment lines), then ``static const real cname[2][n]``: a row per wheel."""
    rows = []
    for i, wheel in enumerate(("u_r", "u_l")):
        vals = ", ".join(literal(v, precision) for v in K[i])
        rows.append(f"    {{{vals}}}, /* {wheel} */")
    return comment + f"static const real {cname}[2][{K.shape[1]}] = {{\n" + "\n".join(rows) + "\n};"


def emit_gain(K: np.ndarray, precision: str) -> str:
    return gain_table(
        "K_LINEAR", K, precision,
        "/* Gain K of u = K y, N m per unit of y; columns on y = [theta (rad), theta_dot (rad/s),\n"
        " * psi_dot (rad/s), alpha (rad), alpha_dot (rad/s)].\n"
        " * An LQR u = +K x on x = [theta, psi_dot, theta_dot, alpha_dot] (Sec. V-B) is K\n"
        " * with its columns moved to y's places and 0 on alpha. */\n",
    )  # fmt: skip


def controller_intro(controller: CompiledController, cfg: Config, name: str, precision: str) -> str:
    """Write the comment that opens both files: what generated them, from what."""
    from mwip._version import VERSION as __version__

    what = _KIND_NAMES[cfg.kind] + (", plus the NDO compensation (22)-(23)" if cfg.ndo else "")
    text = [
        f"{name}: balance controller of a mobile wheeled inverted pendulum, in C99.",
        "",
        *textwrap.wrap(
            f"Generated by mwip {__version__} (mwip.codegen.exact.export_c) from {controller!r}: "
            f"{what}; {precision} precision. Do not edit: regenerate. The per-sample "
            "algorithm is that of mwip.control._kernels (ctrl_reset, ctrl_step, "
            "ctrl_applied); equation numbers are those of "
            + _PAPER
            + "."
            + (
                " The tracking parts (odometry, outer loop, references) are derived in mwip's "
                "docs/drive.md."
                if cfg.tracking
                else ""
            ),
            84,
            break_on_hyphens=False,
        ),
        "",
        f"Sampling period Ts = {cfg.Ts!r} s; "
        + (
            "no torque limit."
            if math.isinf(cfg.limit)
            else f"torque limit {cfg.limit!r} N m per wheel."
        ),
    ]
    if cfg.kind == k.KIND_LINEAR:
        gain = getattr(controller, "gain", None)
        if gain is not None and np.shape(gain) == (2, 4):
            text.append("LQR gain K of u = +K x, x = [theta, psi_dot, theta_dot, alpha_dot]:")
            for wheel, row in zip(("u_r", "u_l"), np.asarray(gain), strict=True):
                text.append(f"  {wheel}: [{', '.join(repr(float(v)) for v in row)}]")
    if cfg.kind in (k.KIND_DSC, k.KIND_DRIVE):
        g = [repr(float(v)) for v in cfg.gains[:6]]
        text.append(
            f"DSC gains k11 {g[0]}, k12 {g[1]}, k21 {g[2]}, k22 {g[3]} 1/s; "
            f"T11 {g[4]}, T12 {g[5]} s."
        )
    if cfg.kind == k.KIND_DRIVE:
        C = cfg.config
        g = [repr(float(C[i])) for i in (k.G_KX, k.G_KV, k.G_KI, k.G_TTH, k.G_THMAX)]
        ff = "on" if C[k.G_FF] != 0.0 else "off"
        text.append(f"Outer loop k_x {g[0]} rad/m, k_v {g[1]} rad s/m, k_i {g[2]} rad/(m s),")
        text.append(f"T_theta {g[3]} s, theta_max {g[4]} rad; lean feedforward {ff}.")
    if cfg.kind == k.KIND_LQI:
        K = cfg.config[k.C_GAIN : k.C_GAIN + 2 * k.LQI_N].reshape(2, k.LQI_N)
        text.append("LQI gain K of u = K z, z = [theta, theta_dot, psi_dot - v_d/r, "
                    "alpha - alpha_d, alpha_dot - omega_d, e_x/r, xi/r]:")  # fmt: skip
        for wheel, row in zip(("u_r", "u_l"), K, strict=True):
            text.append(f"  {wheel}: [{', '.join(repr(float(v)) for v in row)}]")
    if cfg.observer:
        use = "" if cfg.ndo else " (estimate for monitoring only, not compensated)"
        text.append(f"NDO X^-1 = diag({', '.join(repr(v) for v in cfg.x_inv)}) kg m^2/s{use}.")
    if cfg.uses_nominal:
        nom = cfg.nominal
        names: tuple[str, ...] = PARAM_LAYOUT[:13]
        if nom["rotor_inertia"] != 0.0:  # docs/rotor.md: J_m and N enter m11, m22, m33, m12c
            names += ("rotor_inertia", "gear_ratio")
        primaries = [f"{n} {nom[n]!r}" for n in names]
        text.append("Nominal robot (the controller's model; SI units, b = HALF the track):")
        text += ["  " + ", ".join(primaries[i : i + 5]) for i in range(0, len(primaries), 5)]
    text = [ln.replace("*/", "* /") for ln in text]  # a controller name cannot end the comment
    lines = ["/* " + text[0]] + [(" * " + ln).rstrip() for ln in text[1:]] + [" */"]
    return "\n".join(lines)


_HEADER = """\

#ifndef @U@H
#define @U@H

#include <stdint.h>

/*
 * Conventions (SI units, angles in rad)
 *   y[5] = {theta, theta_dot, psi_dot, alpha, alpha_dot}, rad and rad/s:
 *     theta      body tilt from upright; > 0 leans FORWARD (the sense of forward roll)
 *     theta_dot  pitch rate (gyro)
 *     psi_dot    mean wheel speed against the vertical, (phi_r' + phi_l')/2 + theta_dot,
 *                where phi_i = psi_i - theta is motor i's (encoder) angle
 *     alpha      yaw, r (phi_r - phi_l) / (2 b); > 0 when the right wheel runs ahead;
 *                b is HALF the distance between the wheels
 *     alpha_dot  yaw rate, r (phi_r' - phi_l') / (2 b)
 *   torque[2] = {u_r, u_l}, N m: motor torque from the body on the right/left wheel;
 *     > 0 drives that wheel forward (its reaction tilts the body backward).
@conv_command@ *
 * Call @P@step() once every sampling period, @ts_text@ s; a different period
 * breaks the design (regenerate for yours):
 *
@usage@
 *
 * The step's torque is already clipped to +-@U@TORQUE_LIMIT. @applied_text@
 */

/* Scalar type of the whole module (@precision@ precision). */
typedef @precision@ @P@real;

/* Sampling period Ts, s. */
#define @U@SAMPLING_PERIOD @ts@
/* Torque limit per wheel, N m: the commanded torque is clipped to +-this value.@inf_note@ */
#define @U@TORQUE_LIMIT @limit@
@kind_doc@
#define @U@KIND @kind@
/* 1: the NDO compensation (22)-(23) is added to the control; 0: it is not. */
#define @U@USES_NDO @ndo@
@command_macro@
/* Internal signals of a step (NaN where this controller has no such signal). */
#define @U@N_SIGNALS @nsig@
enum {
@signals@
};

/* Controller memory, carried by the caller from one step to the next. */
typedef struct {
@fields@
} @P@mem;

#ifdef __cplusplus
extern "C" {
#endif

/* Memory for the first measurement y (taken upright, with the encoders zeroed). */
void @P@reset(@P@mem *mem, const @P@real y[5]);

/* One sample: reads *in and the measurement y, writes the next memory to *out (in and
 * out may be the same struct), the clipped torque {u_r, u_l} (N m) and, unless signals
 * is a null pointer, the @U@N_SIGNALS internal signals.@cmd_doc@ */
void @P@step(const @P@mem *in, @P@mem *out,
@step_indent@const @P@real y[5],@cmd_proto@ @P@real torque[2],
@step_indent@@P@real signals[@U@N_SIGNALS]);

/* Report the torque actually applied over the coming period (after all saturation). */
void @P@applied(@P@mem *mem, @P@real u_r, @P@real u_l);

#ifdef __cplusplus
}
#endif

#endif /* @U@H */
"""


_INF_NOTE = "\n * HUGE_VAL: no limit (code that uses this macro needs <math.h>)."
_APPLIED_OBSERVER = """The observer needs the
 * torque ACTUALLY applied over the coming period: report it with @P@applied()
 * after any further saturation (drive current or voltage limit, motors off); without
 * the call the clipped command is assumed. After a fall or a pause, reset again."""
_KIND_KERNEL = """/* Kind of controller (numbering of mwip.control._kernels): 0 zero torque,
 * 1 linear feedback u = K y (LQR), 2 dynamic surface control (24)-(34)@kind_more@. */"""


def header_text(
    cfg,
    name: str,
    precision: str,
    intro: str,
    extra_fields=(),
    *,
    fields=None,
    signals=None,
    applied_text=None,
    kind_doc=None,
) -> str:
    """Write the header: conventions, usage, API and the memory struct.

    ``cfg`` is a :class:`Config` or any object with its ``Ts``, ``limit``, ``kind``,
    ``ndo`` and ``tracking``. ``extra_fields``, (declaration, comment) pairs, go into the
    struct before ``count``.
    A controller that is not one of the kernel's (:mod:`mwip.codegen.classic`) passes
    its own ``fields`` (every (declaration, comment) pair before ``count``), ``signals``
    (its enum's lines and their number), ``applied_text`` (what its ``applied`` does)
    and ``kind_doc`` (the comment of its ``KIND`` macro).
    """
    P = f"{name}_"
    track = cfg.tracking
    usage = [
        (f"static {P}mem mem;", ""),
        (f"{P}real y[5], torque[2]{', v_d, omega_d' if track else ''};", ""),
        ("read_sensors(y);", "upright, encoders zeroed"),
        (f"{P}reset(&mem, y);", "once"),
        ("for (;;) {", "once per period"),
        *([("    read_command(&v_d, &omega_d);", "m/s, rad/s; 0, 0: hold")] if track else []),
        (f"    {P}step(&mem, &mem, y, {'v_d, omega_d, ' if track else ''}torque, 0);", ""),
        ("    drive_motors(torque);", "may clip more"),
        (f"    {P}applied(&mem, u_r_actual, u_l_actual);", ""),
        ("    if (fabs(y[0]) > FALL_CUTOFF) break;", "motors off"),
        ("    wait_for_next_period();", ""),
        ("    read_sensors(y);", ""),
        ("}", ""),
    ]
    width = max(len(code) for code, _ in usage) + 2
    usage_text = "\n".join(
        (f" *     {code:<{width}}({note})" if note else f" *     {code}").rstrip()
        for code, note in usage
    )
    fields_ = (
        list(fields)
        if fields is not None
        else [
            ("u_r_applied;", "torque applied over the last interval (after saturation), N m"),
            ("u_l_applied;", ""),
            ("z[3];", "NDO auxiliary state z (11), psi/theta/alpha rows, N m"),
            ("x4d;", "DSC filter state x4d (27), rad/s"),
            ("x5d;", "DSC filter state x5d (27), rad/s"),
            ("prev_y[5];", "previous measurement y"),
            *extra_fields,
            *(_TRACK_FIELDS if track else ()),
        ]
    )
    rows = [f"{P}real {f}" for f, _ in fields_] + ["uint32_t count;"]
    notes = [n for _, n in fields_] + ["steps since reset (saturates)"]
    width = max(len(r) for r in rows) + 1
    field_text = "\n".join(
        (f"    {r:<{width}}/* {n} */" if n else f"    {r}")
        for r, n in zip(rows, notes, strict=True)
    )
    upper = name.upper() + "_"
    subs = {
        "P": P,
        "U": upper,
        "precision": precision,
        "ts": literal(cfg.Ts, precision),
        "ts_text": repr(cfg.Ts),
        "limit": literal(cfg.limit, precision),
        "inf_note": _INF_NOTE if math.isinf(cfg.limit) else "",
        "kind": str(cfg.kind),
        "ndo": "1" if cfg.ndo else "0",
        "nsig": str(signals[1])
        if signals is not None
        else str(k.N_SIGNALS_ALL if track else k.N_SIGNALS),
        "signals": signals[0] if signals is not None else _signal_enum(upper, track),
        "applied_text": applied_text if applied_text is not None else _APPLIED_OBSERVER,
        "kind_doc": kind_doc if kind_doc is not None else _KIND_KERNEL,
        "fields": field_text,
        "usage": usage_text,
        "step_indent": " " * len(f"void {name}_step("),
        "conv_command": _CONV_COMMAND if track else "",
        "kind_more": ",\n * 3 tracking DSC (docs/drive.md), 4 LQI (docs/drive.md)" if track else "",
        "command_macro": _COMMAND_MACRO.replace("@U@", upper) if track else "",
        "cmd_proto": f"\n{' ' * len(f'void {name}_step(')}{P}real v_d, {P}real omega_d,"
        if track
        else "",
        "cmd_doc": "\n * v_d (m/s) and omega_d (rad/s): the command at this sample (see above)."
        if track
        else "",
    }
    # these two carry @...@ keys of their own: filled before the template (fill is one pass)
    subs["applied_text"] = subs["applied_text"].replace("@P@", P)
    subs["kind_doc"] = subs["kind_doc"].replace("@kind_more@", subs["kind_more"])
    return intro + "\n" + fill(_HEADER, subs, precision)


_CONV_COMMAND = """\
 *   command (v_d, omega_d), m/s and rad/s: forward speed along the heading and yaw rate
 *     wanted at this sample (docs/drive.md); v_d = omega_d = 0 holds the position and
 *     heading the odometry had at reset (or reached). The controller never sees the
 *     true position: it integrates its own from psi_dot (odometry, forward Euler at Ts):
 *       e_x[k+1] = e_x[k] + Ts (r^ psi_dot[k] - v_d[k])     position error, m
 *       xi[k+1]  = xi[k] + Ts e_x[k]                         its integral, m s
 *       alpha_d[k+1] = alpha_d[k] + Ts omega_d[k], alpha_d[0] = alpha[0]   rad
"""

_COMMAND_MACRO = """\
/* Defined (as 1) for the controllers whose step takes the command (v_d, omega_d). */
#define @U@TAKES_COMMAND 1
"""

#: (declaration, comment) of the tracking kinds' memory fields (M_EPOS, M_AREF, M_THF,
#: M_XI of mwip.control._kernels), after the paper's.
_TRACK_FIELDS = (
    ("e_x;", "odometry position error e_x: integral of r^ psi_dot - v_d, m (M_EPOS)"),
    ("alpha_d;", "yaw reference alpha_d: integral of omega_d, rad (M_AREF)"),
    ("theta_d;", "filtered tilt reference theta_d, rad (M_THF; 0 in the LQI)"),
    ("xi;", "integral of e_x, m s (M_XI)"),
)


def _signal_enum(upper: str, tracking: bool = False) -> str:
    names = k.ALL_SIGNAL_NAMES if tracking else k.SIGNAL_NAMES
    units = dict(zip(k.ALL_SIGNAL_NAMES, k.ALL_SIGNAL_UNITS, strict=True))
    meaning = {
        "tau_hat_1": "NDO estimate tau_d^ (11), psi row",
        "tau_hat_2": "NDO estimate tau_d^ (11), theta row",
        "tau_hat_3": "NDO estimate tau_d^ (11), alpha row",
        "S11": "surface S11 = theta (24)", "S12": "surface S12 = alpha (24)",
        "S21": "surface S21 = x4 - x4d (29)", "S22": "surface S22 = x5 - x5d (29)",
        "x4d": "filtered virtual control x4d (27)", "x5d": "filtered virtual control x5d (27)",
        "x4_bar": "virtual control x4_bar (26)", "x5_bar": "virtual control x5_bar (26)",
        "u_d_r": "NDO compensation u_rd (23)", "u_d_l": "NDO compensation u_ld (23)",
        "u_raw_r": "u_r before saturation", "u_raw_l": "u_l before saturation",
        "theta_d": "tilt reference theta_d (filtered theta_cmd, docs/drive.md)",
        "alpha_d": "yaw reference alpha_d (odometry, docs/drive.md)",
        "pos_err": "odometry position error e_x (docs/drive.md)",
        "theta_ff": "lean feedforward theta_ff = asin(-(tau1^ + tau2^)/Gb^)",
    }  # fmt: skip
    if tracking:
        meaning["S11"] = "surface S11 = theta - theta_d (24) with reference"
        meaning["S12"] = "surface S12 = alpha - alpha_d (24) with reference"
    rows = []
    last = len(names) - 1
    for i, s in enumerate(names):
        comma = "," if i < last else ""
        rows.append(f"    {upper}SIG_{s.upper()} = {i}{comma} /* {meaning[s]}, {units[s]} */")
    return "\n".join(rows)


#: C keywords and the C standard library's header names: a module named like one of them
#: would break the generated code's own #include of that header.
_RESERVED_C_NAMES = frozenset(
    """auto break case char const continue default do double else enum extern float for goto
    if inline int long register restrict return short signed sizeof static struct switch
    typedef union unsigned void volatile while assert complex ctype errno fenv inttypes
    iso646 limits locale math setjmp signal stdalign stdarg stdatomic stdbool stddef stdint
    stdio stdlib stdnoreturn string tgmath threads time uchar wchar wctype""".split()
)
_C_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


def source_text(
    intro: str, name: str, constants: str, code: str, config_title: str = "configuration"
) -> str:
    """Lay out a generated ``.c`` file.

    The opening comment, the includes, the scalar type, the configuration constants and
    the per-sample code, under ruled section titles.
    """
    rule = "/* ---- {} " + "-" * 60
    return "\n".join([
        intro, f'#include "{name}.h"', "", "#include <math.h>", "#include <stdint.h>", "",
        f"typedef {name}_real real;", "", rule.format(config_title)[:88] + " */",
        constants, "", rule.format("per-sample code")[:88] + " */", code,
    ])  # fmt: skip


def module_place(path_or_dir, name: str | None, default: str) -> tuple[Path, str]:
    """Return (folder, module name) of a generated module.

    ``path_or_dir`` is a folder, or a ``.h``/``.c`` path whose folder receives the files
    and whose stem is the default name.
    """
    target = Path(path_or_dir)
    if target.suffix in (".h", ".c"):
        folder = target.parent
        name = name if name is not None else target.stem
    else:
        folder = target
        name = name if name is not None else default
    if not _C_NAME.match(name):
        raise ParameterError(
            f"name = {name!r}: must be a C identifier (a letter, then letters, digits or _)"
        )
    if name in _RESERVED_C_NAMES:
        raise ParameterError(
            f"name = {name!r}: is a C keyword or a standard header's name ({name}.h would "
            "hide <" + name + ".h> from the generated code); choose another name"
        )
    return folder, name


def write_module(folder: Path, name: str, header: str, source: str,
                  overwrite: bool) -> list[Path]:  # fmt: skip
    """Write ``<name>.h`` and ``<name>.c`` (neither, if one exists and not ``overwrite``)."""
    paths = [folder / f"{name}.h", folder / f"{name}.c"]
    if not overwrite:
        existing = [p for p in paths if p.exists()]
        if existing:
            raise OutputExistsError(
                f"{existing[0]} already exists; pass overwrite=True to replace it"
            )
    folder.mkdir(parents=True, exist_ok=True)
    for path, text in zip(paths, (header, source), strict=True):
        write_file(path, text)
    return paths

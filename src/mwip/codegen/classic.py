"""C99 code of the classic balance controllers (docs/controllers/), same API as the kernels'.

:func:`mwip.codegen.exact.export_c` writes a :class:`~mwip.control._classic.ClassicController`
through this module: the cascaded PID, the LQG, the sliding-mode controller, the linear
ADRC, the constrained MPC and backstepping (the pole placement is a built-in
``StateFeedback`` and exports as one). Each controller's numba step
(``pid_step``, ``lqg_step``, ...) is written once more here, in C, as a line-by-line
translation: the same operations in the same order on the same constants, so that the
double version equals the numba kernel bit for bit on the host (gcc ``-std=c99``, no
contraction into fused multiply-adds), and the float version is the same algorithm in
float. The tests (tests/codegen/test_export_classic.py) hold every template to its numba
step over closed-loop runs.

The generated module has the API of every export (``<name>_real``, ``<name>_mem``,
``<name>_reset``, ``<name>_step``, ``<name>_applied``, the header's macros), so the
firmware (:mod:`mwip.firmware`) and an application use it unchanged. Differences, all
stated in the header:

- the parameter array becomes named ``static const`` values and tables with units;
- the memory struct has the controller's own state (named after
  ``ClassicController.memory_names``), then ``u_r_applied``, ``u_l_applied`` and
  ``count``. The classic laws use their own clipped command, as the numba steps do, so
  ``<name>_applied`` only records the reported torque in the memory;
- the signals are the controller's state after the step (what ``replay`` returns);
- ``<NAME>_KIND`` is the controller's number in :data:`CLASSIC_KINDS` (16 and up, apart
  from the kernel's kinds); ``<NAME>_USES_NDO`` is 0.

The MPC's solver scratch (the numba step's memory beyond the last solution) lives on the
stack of the C step: it is rewritten before it is read in every step, so it is not state.

There is no separate fast form: the classic steps are short already, except the MPC,
whose cost is its QP solver. ``form="fast"`` is refused with an error that names the
controller and the allowed form.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mwip.codegen._common import fill, header_text, literal, nominal_constants, source_text
from mwip.control import _kernels as k
from mwip.control._classic import ClassicController
from mwip.errors import ParameterError
from mwip.plant.params import PARAM_LAYOUT

__all__ = ["CLASSIC_KINDS", "classic_template", "exports_classic", "render_classic",
           "memory_fields"]  # fmt: skip

#: ``<NAME>_KIND`` of each classic controller's export, by its numba step's name. Apart
#: from the kernel's kinds (mwip.control._kernels, 0-4).
CLASSIC_KINDS = {"pid_step": 16, "lqg_step": 17, "smc_step": 18, "adrc_step": 19,
                 "mpc_step": 20, "backstepping_step": 21}  # fmt: skip


@dataclass
class ClassicC:
    """What one classic controller's module needs (rendered by :func:`render_classic`).

    Attributes
    ----------
    what : str
        One line for the opening comment: the law and its page.
    step_name : str
        The numba step it translates (``mwip.control.pid.pid_step``).
    constants : list
        (C name, value or table, comment); tables (ndarray) are written
        ``static const real NAME[r][c]`` (or ``[c]``).
    fields : list
        (C name, count, comment) of the controller's state, in the numba memory's order.
    signals : list
        (enum name, C expression on the next memory ``o``, meaning and unit).
    helpers : str
        C functions before reset and step.
    reset : str
        Body of reset: fills ``mem->`` fields from ``y``.
    step : str
        Body of step: reads ``m.`` (the memory in), writes ``o.`` (the memory out) and the
        clipped torques ``ur``, ``ul``.
    locals_ : str
        Declarations at the top of the step.
    """

    what: str
    step_name: str
    constants: list = field(default_factory=list)
    fields: list = field(default_factory=list)
    signals: list = field(default_factory=list)
    helpers: str = ""
    reset: str = ""
    step: str = ""
    locals_: str = ""


def _step_key(controller) -> str:
    return getattr(getattr(controller, "step_fn", None), "__name__", "")


def exports_classic(controller) -> bool:
    """Whether ``controller`` is a classic controller this module writes as C.

    Parameters
    ----------
    controller : object
        Any controller.

    Returns
    -------
    bool
    """
    return isinstance(controller, ClassicController) and _step_key(controller) in _TEMPLATES


def classic_template(controller: ClassicController) -> ClassicC:
    """Return the C template of ``controller`` filled with its parameters.

    Parameters
    ----------
    controller : ClassicController
        A classic controller (its numba step selects the template).

    Returns
    -------
    ClassicC
    """
    key = _step_key(controller)
    if not exports_classic(controller):
        raise ParameterError(
            f"controller {getattr(controller, 'name', controller)!r}: its step {key or '?'} "
            f"has no C translation; the classic steps that export: {', '.join(_TEMPLATES)}"
        )
    return _TEMPLATES[key](controller)


def memory_fields(controller: ClassicController) -> list[tuple[str, int]]:
    """Return (field, count) of the C memory struct before ``u_r_applied``.

    Parameters
    ----------
    controller : ClassicController
        A classic controller that exports.

    Returns
    -------
    list of (str, int)
        The state fields in the numba memory's order (its first entries).
    """
    return [(f, n) for f, n, _ in classic_template(controller).fields]


# --------------------------------------------------------------------------------------
# Rendering


@dataclass(frozen=True)
class _HeaderConfig:
    """The few configuration values :func:`header_text` reads."""

    Ts: float
    limit: float
    kind: int
    ndo: bool = False
    tracking: bool = False


def _table(cname: str, value: np.ndarray, precision: str, comment: str) -> str:
    arr = np.asarray(value, dtype=np.float64)
    head = f"/* {comment} */\n"
    if arr.ndim == 1:
        vals = ", ".join(literal(v, precision) for v in arr)
        return head + f"static const real {cname}[{arr.size}] = {{{vals}}};"
    rows = ["    {" + ", ".join(literal(v, precision) for v in row) + "}," for row in arr]
    return (head + f"static const real {cname}[{arr.shape[0]}][{arr.shape[1]}] = {{\n"
            + "\n".join(rows) + "\n};")  # fmt: skip


def _constants_text(spec: ClassicC, precision: str, upper: str) -> str:
    lines = []
    for cname, value, comment in spec.constants:
        if isinstance(value, np.ndarray):
            lines.append(_table(cname, value, precision, comment))
            continue
        if cname == "TS":
            lit = f"{upper}SAMPLING_PERIOD"
        elif cname == "TORQUE_LIMIT":
            lit = f"{upper}TORQUE_LIMIT"
        else:
            lit = literal(float(value), precision)
        lines.append(f"/* {comment} */")
        lines.append(f"static const real {cname} = {lit};")
    return "\n".join(lines)


def _intro(controller: ClassicController, spec: ClassicC, name: str, precision: str) -> str:
    from mwip._version import VERSION as __version__

    text = [
        f"{name}: balance controller of a mobile wheeled inverted pendulum, in C99.",
        "",
        *textwrap.wrap(
            f"Generated by mwip {__version__} (mwip.codegen.exact.export_c) from "
            f"<{type(controller).__name__} {controller.name!r}>: {spec.what}; "
            f"{precision} precision. Do not edit: regenerate. "
            f"The per-sample algorithm is that of {spec.step_name}, translated line by "
            "line (mwip.codegen.classic).",
            84,
            break_on_hyphens=False,
        ),
        "",
        f"Sampling period Ts = {controller.sampling_period!r} s; "
        + (
            "no torque limit."
            if math.isinf(controller.torque_limit)
            else f"torque limit {controller.torque_limit!r} N m per wheel."
        ),
    ]
    scalars = [(key, v) for key, v in controller.design.items()
               if isinstance(v, (int, float)) and not isinstance(v, bool)]  # fmt: skip
    if scalars:
        text.append("Design values:")
        items = ", ".join(f"{key} {float(v)!r}" if isinstance(v, float) else f"{key} {v}"
                          for key, v in scalars)  # fmt: skip
        text += textwrap.wrap(items, 82, initial_indent="  ", subsequent_indent="  ",
                              break_on_hyphens=False)  # fmt: skip
    text = [ln.replace("*/", "* /") for ln in text]
    lines = ["/* " + text[0]] + [(" * " + ln).rstrip() for ln in text[1:]] + [" */"]
    return "\n".join(lines)


_APPLIED_TEXT = """This law uses its own clipped
 * command (as the Python controller does): @P@applied() only records the torque
 * reported as applied in the memory (u_r_applied, u_l_applied) for the application.
 * After a fall or a pause, reset again."""

_RESET = """\
void @P@reset(@P@mem *mem, const real y[5])
{
@reset@    mem->u_r_applied = `0.0`;
    mem->u_l_applied = `0.0`;
    mem->count = 0u;
}
"""

_CLIP = """\
/* The torque limit: u clipped to +-TORQUE_LIMIT. */
static real clip(real u)
{
    return u < -TORQUE_LIMIT ? -TORQUE_LIMIT : (u > TORQUE_LIMIT ? TORQUE_LIMIT : u);
}
"""

_STEP = """\
void @P@step(const @P@mem *in, @P@mem *out, const real y[5], real torque[2],
@step_indent@real signals[@U@N_SIGNALS])
{
    const @P@mem m = *in; /* read all first: in and out may be the same struct */
    @P@mem o = m;
    real ur, ul;
@locals@
@step@
    o.count = (m.count < UINT32_MAX) ? m.count + 1u : m.count;
    o.u_r_applied = ur; /* until the application reports otherwise */
    o.u_l_applied = ul;
    torque[0] = ur;
    torque[1] = ul;
    if (signals != 0) {
@signals@
    }
    *out = o;
}

void @P@applied(@P@mem *mem, real u_r, real u_l)
{
    mem->u_r_applied = u_r;
    mem->u_l_applied = u_l;
}
"""


def render_classic(controller: ClassicController, name: str, precision: str) -> tuple[str, str]:
    """Render the header and source text of a classic controller.

    Parameters
    ----------
    controller : ClassicController
        A classic controller that exports (:func:`exports_classic`).
    name : str
        The C prefix.
    precision : {"double", "float"}
        The scalar type.

    Returns
    -------
    (str, str)
        Header and source.
    """
    spec = classic_template(controller)
    P, U = f"{name}_", f"{name.upper()}_"
    kind = CLASSIC_KINDS[_step_key(controller)]
    cfg = _HeaderConfig(controller.sampling_period, controller.torque_limit, kind)
    fields = [(f"{f}[{n}];" if n > 1 else f"{f};", c) for f, n, c in spec.fields]
    fields += [("u_r_applied;", "torque reported applied (recorded, not read by the law), N m"),
               ("u_l_applied;", "")]  # fmt: skip
    kind_doc = "\n".join(textwrap.wrap(
        f"Kind of controller: {kind}, {spec.what.split(' (')[0]} (the numbering of "
        "mwip.codegen.classic.CLASSIC_KINDS; the kernel's kinds are 0-4). */", 84,
        initial_indent="/* ", subsequent_indent=" * ", break_on_hyphens=False))  # fmt: skip
    intro = _intro(controller, spec, name, precision)
    header = header_text(cfg, name, precision, intro, fields=fields,
                         signals=(_enum_lines(U, spec), len(spec.signals)),
                         applied_text=_APPLIED_TEXT, kind_doc=kind_doc)  # fmt: skip
    header = header.replace(
        "/* Internal signals of a step (NaN where this controller has no such signal). */",
        "/* Internal signals of a step: the controller's state after it. */",
    )
    fn = {f: f if precision == "double" else f + "f" for f in ("sin", "cos", "sqrt", "fabs")}
    subs = {
        "P": P,
        "U": U,
        "step_indent": " " * len(f"void {name}_step("),
        "reset": spec.reset,
        "step": spec.step.rstrip("\n"),
        "locals": spec.locals_.rstrip("\n"),
        "signals": "\n".join(
            f"        signals[{U}SIG_{s.upper()}] = {expr};" for s, expr, _ in spec.signals
        ),  # fmt: skip
        **fn,
    }
    code = fill("\n".join(p for p in (_CLIP, spec.helpers, _RESET, _STEP) if p), subs, precision)
    # the templates' own @...@ (helpers and bodies are inserted, then filled once more)
    code = fill(code, subs, precision)
    constants = _constants_text(spec, precision, U)
    source = source_text(intro, name, constants, code)
    return header, source


def _enum_lines(U: str, spec: ClassicC) -> str:
    last = len(spec.signals) - 1
    return "\n".join(
        f"    {U}SIG_{s.upper()} = {i}{',' if i < last else ''} /* {meaning} */"
        for i, (s, _, meaning) in enumerate(spec.signals)
    )


def _limit_and_ts(controller: ClassicController, limit: float, Ts: float | None = None):
    """Return the TS and TORQUE_LIMIT constants, checked against the controller's values."""
    own = controller.torque_limit
    if not (limit == own or (math.isinf(own) and limit >= 1e300)):
        raise ParameterError(f"controller {controller.name!r}: its parameters' torque limit "
                             f"{limit!r} is not its torque_limit {own!r}")  # fmt: skip
    out = [("TORQUE_LIMIT", own, "saturation of the commanded torque per wheel, N m")]
    if Ts is not None:
        if Ts != controller.sampling_period:
            raise ParameterError(
                f"controller {controller.name!r}: its parameters' sampling period {Ts!r} "
                f"is not {controller.sampling_period!r}"
            )
        out.append(("TS", Ts, "sampling period Ts, s"))
    return out


# --------------------------------------------------------------------------------------
# The templates, one per numba step. Each reads the numba step's parameter slots by the
# names of its module.


def _pid(c: ClassicController) -> ClassicC:
    from mwip.control import pid as p

    v = c.params
    return ClassicC(
        what="cascaded PID: tilt PID inside, wheel-speed PI outside, yaw PD, with "
        "anti-windup (docs/controllers/pid.md)",
        step_name="mwip.control.pid.pid_step",
        constants=[
            *_limit_and_ts(c, v[p.P_LIMIT], v[p.P_TS]),
            ("KP", v[p.P_KP], "tilt PID proportional gain kp, N m/rad"),
            ("KI", v[p.P_KI], "tilt PID integral gain ki, N m/(rad s)"),
            ("KD", v[p.P_KD], "tilt PID derivative gain kd, N m s/rad"),
            ("KP_SPEED", v[p.P_KPV], "outer PI on the wheel speed: kp_speed, s"),
            ("KI_SPEED", v[p.P_KIV], "outer PI: ki_speed, rad of tilt per rad of wheel angle"),
            ("KP_YAW", v[p.P_KPA], "yaw PD proportional gain, N m/rad"),
            ("KD_YAW", v[p.P_KDA], "yaw PD derivative gain, N m s/rad"),
            ("TT", v[p.P_TT], "back-calculation tracking time Tt = sqrt(kd/ki), s"),
            ("ANTI_WINDUP", v[p.P_AW], "1: anti-windup on, 0: off"),
        ],
        fields=[
            ("tilt_error_integral", 1, "integral of theta - theta_ref, rad s"),
            ("wheel_angle_integral", 1, "integral of psi_dot, rad"),
        ],  # fmt: skip
        signals=[
            ("tilt_error_integral", "o.tilt_error_integral", "next tilt error integral, rad s"),
            ("wheel_angle_integral", "o.wheel_angle_integral", "next wheel angle integral, rad"),
        ],  # fmt: skip
        reset="""\
    (void)y; /* the integrators start at 0 */
    mem->tilt_error_integral = `0.0`;
    mem->wheel_angle_integral = `0.0`;
""",
        locals_="""\
    real theta_ref, e, u_f, u_y, u_f_applied, back;
    int saturated;
""",
        step="""\
    theta_ref = -(KP_SPEED * y[2] + KI_SPEED * m.wheel_angle_integral); /* outer PI */
    e = y[0] - theta_ref;
    u_f = KP * e + KI * m.tilt_error_integral + KD * y[1];
    u_y = -(KP_YAW * y[3] + KD_YAW * y[4]);
    ur = clip(u_f + u_y);
    ul = clip(u_f - u_y);
    u_f_applied = `0.5` * (ur + ul);
    /* back-calculation: the integrator is pulled back by what the limit cut off */
    back = ANTI_WINDUP * (u_f_applied - u_f) / (KI * TT);
    o.tilt_error_integral = m.tilt_error_integral + TS * (e + back);
    /* conditional integration of the outer integrator */
    saturated = ur != u_f + u_y || ul != u_f - u_y;
    o.wheel_angle_integral = m.wheel_angle_integral
                             + ((saturated && ANTI_WINDUP != `0.0`) ? `0.0` : TS * y[2]);
""",
    )


_X_ORDER = ("theta", "psi_dot", "theta_dot", "alpha_dot")
_X_NAMES = "x = [theta (rad), psi_dot (rad/s), theta_dot (rad/s), alpha_dot (rad/s)]"


def _lqg(c: ClassicController) -> ClassicC:
    from mwip.control import lqg as p

    v = c.params
    return ClassicC(
        what="LQG: the designed discrete LQR on a steady-state Kalman filter "
        "(docs/controllers/linear.md)",
        step_name="mwip.control.lqg.lqg_step",
        constants=[
            *_limit_and_ts(c, v[p.P_LIMIT]),
            (
                "K_LQR",
                v[p.P_K : p.P_K + 8].reshape(2, 4),
                f"LQR gain K of u = K x_hat, rows u_r, u_l, N m per unit of {_X_NAMES}",
            ),
            (
                "M_KALMAN",
                v[p.P_M : p.P_M + 16].reshape(4, 4),
                "steady-state Kalman gain M of x_hat = x_pred + M (y_x - x_pred)",
            ),
            (
                "PHI",
                v[p.P_PHI : p.P_PHI + 16].reshape(4, 4),
                "ZOH transition Phi of the linearised nominal robot over Ts",
            ),
            (
                "GAMMA",
                v[p.P_GAM : p.P_GAM + 8].reshape(4, 2),
                "ZOH input matrix Gamma, columns u_r, u_l, per N m",
            ),
        ],  # fmt: skip
        fields=[
            ("x_pred", 4, f"prediction of {_X_NAMES}"),
            ("x_hat", 4, "the last estimate of x"),
        ],  # fmt: skip
        signals=[
            (f"{w}_{n}", f"o.{w}[{i}]", f"{'prediction' if w == 'x_pred' else 'estimate'} of {n}")
            for w in ("x_pred", "x_hat")
            for i, n in enumerate(_X_ORDER)
        ],  # fmt: skip
        reset="""\
    int i;
    /* the first measurement is the filter's first prediction */
    mem->x_pred[0] = y[0];
    mem->x_pred[1] = y[2];
    mem->x_pred[2] = y[1];
    mem->x_pred[3] = y[4];
    for (i = 0; i < 4; ++i) {
        mem->x_hat[i] = `0.0`;
    }
""",
        locals_="""\
    real innov[4], e[4];
    int i, j;
""",
        step="""\
    innov[0] = y[0] - m.x_pred[0];
    innov[1] = y[2] - m.x_pred[1];
    innov[2] = y[1] - m.x_pred[2];
    innov[3] = y[4] - m.x_pred[3];
    for (i = 0; i < 4; ++i) { /* x_hat = x_pred + M (y_x - x_pred) */
        e[i] = m.x_pred[i];
        for (j = 0; j < 4; ++j) {
            e[i] += M_KALMAN[i][j] * innov[j];
        }
    }
    ur = K_LQR[0][0] * e[0];
    ul = K_LQR[1][0] * e[0];
    for (j = 1; j < 4; ++j) { /* u = K x_hat */
        ur += K_LQR[0][j] * e[j];
        ul += K_LQR[1][j] * e[j];
    }
    ur = clip(ur);
    ul = clip(ul);
    for (i = 0; i < 4; ++i) { /* x_pred+ = Phi x_hat + Gamma u */
        real v = PHI[i][0] * e[0];
        for (j = 1; j < 4; ++j) {
            v += PHI[i][j] * e[j];
        }
        o.x_pred[i] = v + GAMMA[i][0] * ur + GAMMA[i][1] * ul;
        o.x_hat[i] = e[i];
    }
""",
    )


def _smc(c: ClassicController) -> ClassicC:
    from mwip.control import smc as p

    v = c.params
    return ClassicC(
        what="sliding-mode control with a boundary layer (docs/controllers/smc.md)",
        step_name="mwip.control.smc.smc_step",
        constants=[
            *_limit_and_ts(c, v[p.P_LIMIT]),
            (
                "S_F",
                v[p.P_SF : p.P_SF + 3],
                "forward sliding surface S_f on [theta, theta_dot, psi_dot], N m s per unit",
            ),
            ("SA_F", v[p.P_SAF : p.P_SAF + 3], "S_f A_f: the forward equivalent control, N m"),
            ("S_Y", v[p.P_SY : p.P_SY + 2], "yaw sliding surface S_y on [alpha, alpha_dot]"),
            ("SA_Y", v[p.P_SAY : p.P_SAY + 2], "S_y A_y: the yaw equivalent control, N m"),
            ("ETA", v[p.P_ETA], "forward switching torque eta, N m"),
            ("PHI_F", v[p.P_PHI], "forward boundary layer phi, N m s"),
            ("ETA_Y", v[p.P_ETAY], "yaw switching torque, N m"),
            ("PHI_Y", v[p.P_PHIY], "yaw boundary layer, N m s"),
        ],  # fmt: skip
        fields=[
            ("s_forward", 1, "forward sliding variable s_f of the last sample, N m s"),
            ("s_yaw", 1, "yaw sliding variable s_y of the last sample, N m s"),
        ],  # fmt: skip
        signals=[
            ("s_forward", "o.s_forward", "forward sliding variable s_f, N m s"),
            ("s_yaw", "o.s_yaw", "yaw sliding variable s_y, N m s"),
        ],  # fmt: skip
        helpers="""\
/* The boundary layer's saturation, sat(v) = v clipped to [-1, 1]. */
static real sat(real v)
{
    return v < `-1.0` ? `-1.0` : (v > `1.0` ? `1.0` : v);
}
""",
        reset="""\
    (void)y;
    mem->s_forward = `0.0`;
    mem->s_yaw = `0.0`;
""",
        locals_="""\
    real s_f, eq_f, u_f, s_y, eq_y, u_y;
""",
        step="""\
    (void)m;
    s_f = S_F[0] * y[0] + S_F[1] * y[1] + S_F[2] * y[2];
    eq_f = SA_F[0] * y[0] + SA_F[1] * y[1] + SA_F[2] * y[2];
    u_f = -eq_f - ETA * sat(s_f / PHI_F); /* u = -S A x - eta sat(s / phi) */
    s_y = S_Y[0] * y[3] + S_Y[1] * y[4];
    eq_y = SA_Y[0] * y[3] + SA_Y[1] * y[4];
    u_y = -eq_y - ETA_Y * sat(s_y / PHI_Y);
    o.s_forward = s_f;
    o.s_yaw = s_y;
    ur = clip(u_f + u_y);
    ul = clip(u_f - u_y);
""",
    )


def _adrc(c: ClassicController) -> ClassicC:
    from mwip.control import adrc as p

    v = c.params
    consts = list(_limit_and_ts(c, v[p.P_LIMIT]))
    for ch, off, what in (("TILT", p.P_TILT, "tilt"), ("YAW", p.P_YAW, "yaw")):
        consts += [
            (f"{ch}_KP", v[off], f"{what} channel kp = w_c^2, 1/s^2"),
            (f"{ch}_KD", v[off + 1], f"{what} channel kd = 2 w_c, 1/s"),
            (f"{ch}_B0", v[off + 2], f"{what} channel input gain b0, rad/s^2 per N m"),
            (f"{ch}_PHI", v[off + 3 : off + 7].reshape(2, 2),
             f"{what} ESO transition over Ts on z = [rate estimate, f estimate]"),
            (f"{ch}_GAMMA", v[off + 7 : off + 11].reshape(2, 2),
             f"{what} ESO inputs over Ts, columns u (N m), measured rate w (rad/s)"),
        ]  # fmt: skip
    return ClassicC(
        what="linear ADRC with reduced-order extended state observers (docs/controllers/adrc.md)",
        step_name="mwip.control.adrc.adrc_step",
        constants=consts,
        fields=[
            ("tilt_rate_hat", 1, "ESO estimate of theta_dot, rad/s"),
            ("f_hat_tilt", 1, "ESO total disturbance of the tilt channel, rad/s^2"),
            ("yaw_rate_hat", 1, "ESO estimate of alpha_dot, rad/s"),
            ("f_hat_yaw", 1, "ESO total disturbance of the yaw channel, rad/s^2"),
        ],  # fmt: skip
        signals=[
            (f, f"o.{f}", f"next {f.replace('_', ' ')}")
            for f in ("tilt_rate_hat", "f_hat_tilt", "yaw_rate_hat", "f_hat_yaw")
        ],  # fmt: skip
        helpers="""\
/* u = (-kp angle - kd z1 - f) / b0 */
static real law(real kp, real kd, real b0, real z1, real f, real angle)
{
    return (-kp * angle - kd * z1 - f) / b0;
}

/* Advance the ESO over one period (exact for u and w held). */
static void eso(const real Phi[2][2], const real Gam[2][2], real z1, real f, real u, real w,
                real *n1, real *n2)
{
    *n1 = Phi[0][0] * z1 + Phi[0][1] * f + Gam[0][0] * u + Gam[0][1] * w;
    *n2 = Phi[1][0] * z1 + Phi[1][1] * f + Gam[1][0] * u + Gam[1][1] * w;
}
""",
        reset="""\
    /* the observers start at the measured rates with no disturbance */
    mem->tilt_rate_hat = y[1];
    mem->f_hat_tilt = `0.0`;
    mem->yaw_rate_hat = y[4];
    mem->f_hat_yaw = `0.0`;
""",
        locals_="""\
    real u_f, u_y;
""",
        step="""\
    u_f = law(TILT_KP, TILT_KD, TILT_B0, m.tilt_rate_hat, m.f_hat_tilt, y[0]);
    u_y = law(YAW_KP, YAW_KD, YAW_B0, m.yaw_rate_hat, m.f_hat_yaw, y[3]);
    ur = clip(u_f + u_y);
    ul = clip(u_f - u_y);
    /* the observers see the torque applied */
    eso(TILT_PHI, TILT_GAMMA, m.tilt_rate_hat, m.f_hat_tilt, `0.5` * (ur + ul), y[1],
        &o.tilt_rate_hat, &o.f_hat_tilt);
    eso(YAW_PHI, YAW_GAMMA, m.yaw_rate_hat, m.f_hat_yaw, `0.5` * (ur - ul), y[4],
        &o.yaw_rate_hat, &o.f_hat_yaw);
""",
    )


_MPC_HELPERS = """\
/* Solver scratch of one step (the numba step's memory beyond U; rewritten before read). */
typedef struct {
    real V[NU], W[NU], f[NU], G[NU], RHS[NU], X[NU];
    real LO[NU][NU]; /* Cholesky factor of H on the free inputs */
    int FL[NU];      /* 1: input free, 0: at its bound */
    int IX[NU];      /* the free inputs' indices */
} scratch;

/* dst = H src + f */
static void gradient(const real src[NU], const real f[NU], real dst[NU])
{
    int i, j;
    for (i = 0; i < NU; ++i) {
        real g = f[i];
        for (j = 0; j < NU; ++j) {
            g += H[i][j] * src[j];
        }
        dst[i] = g;
    }
}

/* Solve the QP exactly on the active set guessed from U; 1 if KKT holds (then U is it).
 * Active: an input at a bound whose gradient pushes outward. The free inputs solve
 * H_FF U_F = -(f_F + H_FA U_A) (Cholesky). */
static int polish(real U[NU], scratch *s)
{
    const real lim = TORQUE_LIMIT;
    int i, j, a, b, c, nf = 0, inside = 1;
    gradient(U, s->f, s->G);
    for (i = 0; i < NU; ++i) {
        const real u = U[i];
        const int active = (u >= lim && s->G[i] <= `0.0`) || (u <= -lim && s->G[i] >= `0.0`);
        s->FL[i] = active ? 0 : 1;
        if (!active) {
            s->IX[nf] = i;
            nf += 1;
        }
    }
    for (a = 0; a < nf; ++a) {
        const int ia = s->IX[a];
        real rhs = -s->f[ia];
        for (j = 0; j < NU; ++j) {
            if (s->FL[j] == 0) {
                rhs -= H[ia][j] * U[j];
            }
        }
        s->RHS[a] = rhs;
        for (b = 0; b <= a; ++b) {
            const int ib = s->IX[b];
            real v = H[ia][ib];
            for (c = 0; c < b; ++c) {
                v -= s->LO[a][c] * s->LO[b][c];
            }
            if (a == b) {
                if (v <= `0.0`) {
                    return 0;
                }
                s->LO[a][a] = @sqrt@(v);
            } else {
                s->LO[a][b] = v / s->LO[b][b];
            }
        }
    }
    for (a = 0; a < nf; ++a) { /* L z = rhs */
        real v = s->RHS[a];
        for (c = 0; c < a; ++c) {
            v -= s->LO[a][c] * s->RHS[c];
        }
        s->RHS[a] = v / s->LO[a][a];
    }
    for (a = nf - 1; a >= 0; --a) { /* L' x = z */
        real v = s->RHS[a];
        for (c = a + 1; c < nf; ++c) {
            v -= s->LO[c][a] * s->RHS[c];
        }
        s->RHS[a] = v / s->LO[a][a];
    }
    for (i = 0; i < NU; ++i) {
        s->X[i] = U[i];
    }
    for (a = 0; a < nf; ++a) {
        const real v = s->RHS[a];
        if (v > lim || v < -lim) {
            inside = 0;
        }
        s->X[s->IX[a]] = v;
    }
    gradient(s->X, s->f, s->G);
    if (!inside) {
        return 0;
    }
    for (i = 0; i < NU; ++i) {
        if (s->FL[i] == 0) {
            if ((s->X[i] >= lim && s->G[i] > `0.0`) || (s->X[i] <= -lim && s->G[i] < `0.0`)) {
                return 0;
            }
        }
    }
    for (i = 0; i < NU; ++i) {
        U[i] = s->X[i];
    }
    return 1;
}

/* U = clip(X - G / L): the primal-dual active-set update from the polish's candidate. */
static void next_guess(real U[NU], const scratch *s)
{
    int i;
    for (i = 0; i < NU; ++i) {
        U[i] = clip(s->X[i] - INV_L * s->G[i]);
    }
}
"""

_MPC_STEP = """\
    x0 = y[0];
    x1 = y[2];
    x2 = y[1];
    x3 = y[4];
    warm = m.iterations > `0.0`; /* the last period was constrained: start from its solution */
    for (i = 0; i < NU; ++i) {
        s.X[i] = `0.0`; /* read only if the first polish fails before writing it */
        u = KU[i][0] * x0 + KU[i][1] * x1 + KU[i][2] * x2 + KU[i][3] * x3;
        if (u > lim || u < -lim) {
            feasible = 0;
        }
        U[i] = u;
        s.f[i] = F[i][0] * x0 + F[i][1] * x1 + F[i][2] * x2 + F[i][3] * x3;
    }
    optimal = feasible;
    if (!feasible) {
        for (i = 0; i < NU; ++i) {
            const int src = (i + 2 < NU - 2 + i % 2) ? i + 2 : NU - 2 + i % 2;
            const real start = warm ? m.U[src] : U[i]; /* the last solution, shifted */
            const real cl = clip(start);
            U[i] = cl;
            s.V[i] = cl;
        }
        optimal = polish(U, &s);
        while (!optimal && iters < POLISH_EVERY) { /* active-set steps first */
            iters += 1;
            next_guess(U, &s);
            optimal = polish(U, &s);
        }
        if (!optimal) { /* then the projected gradient, which always converges */
            for (i = 0; i < NU; ++i) {
                U[i] = clip(U[i]);
                s.V[i] = U[i];
            }
        }
        while (!optimal && iters < MAX_ITERATIONS) {
            real step = `0.0`, dot = `0.0`, t_next, beta;
            iters += 1;
            for (i = 0; i < NU; ++i) {
                real g = s.f[i], w, d;
                for (j = 0; j < NU; ++j) {
                    g += H[i][j] * s.V[j];
                }
                w = clip(s.V[i] - INV_L * g);
                s.W[i] = w;
                d = @fabs@(w - U[i]);
                step = step > d ? step : d;
                dot += (s.V[i] - w) * (w - U[i]);
            }
            if (dot > `0.0`) { /* gradient restart: the momentum points uphill */
                t = `1.0`;
            }
            t_next = `0.5` * (`1.0` + @sqrt@(`1.0` + `4.0` * t * t));
            beta = (t - `1.0`) / t_next;
            for (i = 0; i < NU; ++i) {
                const real w = s.W[i];
                s.V[i] = w + beta * (w - U[i]);
                U[i] = w;
            }
            t = t_next;
            if (iters % 10 == 0 || step <= TOLERANCE) {
                optimal = polish(U, &s);
                if (step <= TOLERANCE) {
                    break;
                }
            }
        }
        iters = iters > 1 ? iters : 1;
    }
    o.iterations = feasible ? `0.0` : (real)iters;
    o.optimal = optimal ? `1.0` : `0.0`;
    for (i = 0; i < NU; ++i) {
        o.U[i] = U[i];
    }
    ur = clip(U[0]);
    ul = clip(U[1]);
"""


def _mpc(c: ClassicController) -> ClassicC:
    from mwip.control import mpc as p

    v = c.params
    n = int(v[p.P_N])
    oH = p.P_HEAD + 4 * n
    oF = oH + n * n
    every = int(v[p.P_POLISH])
    max_iter = int(v[p.P_ITER])
    if every != 10:  # the gradient loop polishes every 10th iteration, as mpc_step does
        raise ParameterError(f"mpc: polish period {every} is not the step's 10")
    consts = [
        *_limit_and_ts(c, v[p.P_LIMIT]),
        ("INV_L", v[p.P_INVL], "1/L, L the largest eigenvalue of H: the gradient step"),
        ("TOLERANCE", v[p.P_TOL], "the iteration stops when no input moves more, N m"),
        ("KU", v[p.P_HEAD:oH].reshape(n, 4),
         f"unconstrained minimiser U* = KU x, N m per unit of {_X_NAMES}"),
        ("H", v[oH:oF].reshape(n, n), "Hessian H of the condensed QP, 1/2 U' H U + (F x)' U"),
        ("F", v[oF : oF + 4 * n].reshape(n, 4), "linear term F of the condensed QP"),
    ]  # fmt: skip
    horizon = c.design.get("horizon", n // 2)
    return ClassicC(
        what=f"constrained linear MPC, horizon {horizon} periods, box-constrained QP solved "
        "every period (docs/controllers/mpc.md)",
        step_name="mwip.control.mpc.mpc_step",
        constants=consts,
        fields=[
            ("iterations", 1, "solver iterations of the last period (0: unconstrained)"),
            ("optimal", 1, "1 if the last solution is certified optimal (KKT)"),
            ("U", n, "last solution [u_r0, u_l0, u_r1, ...], N m (warm start)"),
        ],  # fmt: skip
        signals=[
            ("iterations", "o.iterations", "solver iterations of this period"),
            ("optimal", "o.optimal", "1: this solution is certified optimal"),
        ],  # fmt: skip
        helpers=f"#define NU {n} /* decision variables: 2 per period of the horizon */\n"
        f"#define MAX_ITERATIONS {max_iter}\n#define POLISH_EVERY {every}\n\n" + _MPC_HELPERS,
        reset="""\
    int i;
    (void)y;
    mem->iterations = `0.0`;
    mem->optimal = `0.0`;
    for (i = 0; i < NU; ++i) {
        mem->U[i] = `0.0`;
    }
""",
        locals_="""\
    const real lim = TORQUE_LIMIT;
    real U[NU], x0, x1, x2, x3, u, t = `1.0`;
    scratch s;
    int i, j, warm, feasible = 1, optimal, iters = 0;
""",
        step=_MPC_STEP,
    )


def _backstepping(c: ClassicController) -> ClassicC:
    C = c.params
    nom = {nm: float(C[k.C_NOM + i]) for i, nm in enumerate(PARAM_LAYOUT)}
    rotors = nom["m12c"] != 0.0
    consts = [
        *_limit_and_ts(c, float(C[k.C_LIMIT])),
        *nominal_constants(nom, ("M11_HAT", "M12_HAT", "M22_HAT", "M33_HAT", "IBL_HAT",
                                 "GB_HAT", "M12C_HAT", "R_OVER_B")),
        ("K11", float(C[k.G_K11]), "k11, 1/s: tilt surface S11 = theta (24), (26)"),
        ("K12", float(C[k.G_K12]), "k12, 1/s: yaw surface S12 = alpha (24), (26)"),
        ("K21", float(C[k.G_K21]), "k21, 1/s: decay rate of S21 = x4 - x4_bar, (33)"),
        ("K22", float(C[k.G_K22]), "k22, 1/s: decay rate of S22 = x5 - x5_bar, (34)"),
    ]  # fmt: skip
    yaw = ("(Mc12 * IBL_HAT * s * c - M22_HAT * Ms12)" if rotors
           else "Ms12 * (IBL_HAT * c * c - M22_HAT)")  # fmt: skip
    return ClassicC(
        what="backstepping: the DSC law (24)-(34) on the unfiltered virtual controls (26) "
        "and their analytic rates (docs/controllers/backstepping.md)",
        step_name="mwip.control.backstepping.backstepping_step",
        constants=consts,
        fields=[("steps", 1, "steps since reset (the numba memory's counter)")],
        signals=[("steps", "o.steps", "steps since reset, this one included")],
        helpers="""\
/* Virtual controls x4_bar, x5_bar (26) and their analytic rates (module docstring of
 * mwip.control.backstepping), with (21a) without its unknown disturbance. */
static void virtual_rates(const real y[5], real *x4_bar, real *x5_bar, real *r4, real *r5)
{
    const real x2 = y[0];
    const real x3 = y[1];
    const real x4 = y[2];
    const real x5 = y[4];
    const real s = @sin@(x2);
    const real co = @cos@(x2);
    const real Mc12 = M12_HAT * co + M12C_HAT; /* (19) */
    const real Ms12 = M12_HAT * s;
    const real d = M11_HAT + Mc12;
    const real x1 = d * x4 + (M22_HAT + Mc12) * x3; /* (18) */
    const real x1_dot = -Ms12 * (x3 * x4 - x5 * x5) + IBL_HAT * s * co * x5 * x5 + GB_HAT * s;
    const real Mc12_dot = -Ms12 * x3;
    const real c = (M22_HAT + Mc12) / d;
    const real c_dot = Mc12_dot * (M11_HAT - M22_HAT) / (d * d);
    /* (26), as mwip.control._kernels.dsc_virtual computes it */
    const real Mv = M12_HAT * @cos@(x2) + M12C_HAT;
    const real x1v = (M11_HAT + Mv) * x4 + (M22_HAT + Mv) * x3;
    *x4_bar = ((M22_HAT + Mv) * K11 * x2 + x1v) / (M11_HAT + Mv);
    *x5_bar = -K12 * y[3];
    *r4 = c_dot * K11 * x2 + c * K11 * x3 + x1_dot / d - x1 * Mc12_dot / (d * d);
    *r5 = -K12 * x5;
}

/* The torques (32)-(34) for references x4d, x5d and their rates
 * (mwip.control._kernels.dsc_torque). */
static void dsc_torque(const real y[5], real x4d, real x5d, real x4d_dot, real x5d_dot,
                       real *u_r, real *u_l)
{
    const real x2 = y[0];
    const real x3 = y[1];
    const real x4 = y[2];
    const real x5 = y[4];
    const real s = @sin@(x2);
    const real c = @cos@(x2);
    const real Mc12 = M12_HAT * c + M12C_HAT; /* (19) */
    const real Ms12 = M12_HAT * s;
    const real Gs12 = GB_HAT * s;
    const real A = M11_HAT * M22_HAT - Mc12 * Mc12;
    const real B = M33_HAT + IBL_HAT * s * s;
    const real S21 = x4 - x4d; /* (29) */
    const real S22 = x5 - x5d;
    const real m22c = M22_HAT + Mc12;
    const real uA = -M22_HAT * Ms12 * x3 * x3 / m22c
                    + (@yaw@ * x5 * x5 + Mc12 * Gs12) / m22c
                    + A * x4d_dot / m22c
                    - A * K21 * S21 / m22c; /* (33) */
    const real uB = R_OVER_B * (`2.0` * IBL_HAT * c * x3 + M12_HAT * x4) * s * x5
                    + R_OVER_B * B * x5d_dot - R_OVER_B * B * K22 * S22; /* (34) */
    *u_r = `0.5` * (uA + uB); /* (32) */
    *u_l = `0.5` * (uA - uB);
}
""".replace("@yaw@", yaw),
        reset="""\
    (void)y;
    mem->steps = `0.0`;
""",
        locals_="""\
    real x4_bar, x5_bar, r4, r5;
""",
        step="""\
    virtual_rates(y, &x4_bar, &x5_bar, &r4, &r5);
    dsc_torque(y, x4_bar, x5_bar, r4, r5, &ur, &ul);
    ur = clip(ur);
    ul = clip(ul);
    o.steps = m.steps + `1.0`;
""",
    )


_TEMPLATES: dict[str, Callable[[ClassicController], ClassicC]] = {
    "pid_step": _pid, "lqg_step": _lqg, "smc_step": _smc, "adrc_step": _adrc,
    "mpc_step": _mpc, "backstepping_step": _backstepping,
}  # fmt: skip

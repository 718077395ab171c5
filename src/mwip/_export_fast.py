"""The fast form of the C export: the kernel's algorithm rearranged for a small chip.

:func:`mwip.export.export_c` with ``form="fast"`` writes this. It computes what
:mod:`mwip.control._kernels` computes up to rounding (the tests hold the double version
to 1e-12 relative per step against the Python kernel), with these changes, each chosen
at generation time from the controller's configuration:

- **One sin/cos per step.** The NDO update over the last interval needs sin, cos,
  1/det M and 1/(m33 + Ibl sin^2) of the *previous* tilt, which the previous step has
  computed: they are kept in the memory struct (``sin_prev``, ``cos_prev``,
  ``inv_det_prev``, ``inv_b_prev``). The DSC law and the compensation share the current
  ones. In double the sine and cosine come from libm; in float from a polynomial pair
  (Cephes' ``sinf``/``cosf`` minimax coefficients on |r| <= pi/4, after subtracting a
  multiple of pi/2 split in three parts), which avoids libm's double-precision internals.
- **Constants folded**: products of nominal parameters, gains and Ts (``-Ts xi1 m22``,
  ``m12 Gb``, ``r/(2 b)``, ...), the filter factors ``exp(-Ts/T)`` and the reciprocals
  ``1/T`` are literals; the step has four divisions (1/det M, 1/B, 1/(2 (m22 + Mc12)),
  and the one of (26)).
- **The NDO's 2x2 exponential without exp/cosh/sinh/sqrt.** By Cayley-Hamilton
  ``exp(A) = x I + y A`` for the 2x2 ``A = -Ts X^-1 M^-1``, and x, y depend on A only
  through tr A = g T0 and det A = g D0, with g = 1/det M the one scalar that varies with
  the tilt, g in [1/(m11 m22), 1/(m11 m22 - m12^2)]. x(g) and y(g) are smooth: each is
  replaced by a polynomial in (g - g_mid), the Chebyshev series of the exact
  cosh/sinh form truncated at the lowest degree whose dropped coefficients sum to less
  than half a unit roundoff of the precision. The bound on the truncation error,
  ``|dx| + |dy| max||A||_1`` (an upper bound of ``||exp(A)_poly - exp(A)||_1``), is
  written into the generated code. The yaw scalar ``exp(-Ts xi3 / (m33 + Ibl s^2))``
  is a Taylor polynomial with the Lagrange remainder bound likewise below half an ulp.

The memory struct has the four extra fields above; everything else is as in the exact
form, so an application switches form by regenerating.
"""

from __future__ import annotations

import math
import re

import numpy as np
from numpy.polynomial import chebyshev as cheb

from ._c_common import _Config, _emit_gain, _fill, _header, _intro, _literal
from .control import _kernels as k
from .control.base import CompiledController

__all__ = ["render_fast", "ndo_series", "NdoSeries"]

_UNIT_ROUNDOFF = {"double": 2.0**-53, "float": 2.0**-24}


class NdoSeries:
    """The polynomials that replace the NDO's exponentials, with their error bounds.

    Attributes
    ----------
    g_mid, g_half : float
        Centre and half-width of the range of g = 1/det M, 1/(kg^2 m^4).
    x_coef, y_coef : ndarray
        Ascending coefficients of x(g), y(g) in powers of (g - g_mid).
    bound_2x2 : float
        Bound of the truncation error ||E_poly - exp(A)||_1 over the whole range: the
        dropped Chebyshev coefficients of x and y (those resolved in float64) plus, in
        double, the float64 noise floor of the fit (a few 1e-16).
    rho : float
        max ||A||_1 over the tilt, A = -Ts X^-1 M^-1.
    e33_degree : int
        Degree of the Taylor polynomial of exp(a33), a33 = -Ts xi3 / (m33 + Ibl s^2).
    bound_33 : float
        Its Lagrange remainder bound, |a33| <= rho33.
    rho33 : float
    """

    def __init__(self, cfg: _Config, precision: str):
        nom = cfg.nominal
        m11, m12, m22, m33, ibl = (nom[n] for n in ("m11", "m12", "m22", "m33", "Ibl"))
        xi1, xi2, xi3 = cfg.x_inv
        ts = cfg.Ts
        u = _UNIT_ROUNDOFF[precision]
        g_lo = 1.0 / (m11 * m22)  # cos = 0
        g_hi = 1.0 / (m11 * m22 - m12 * m12)  # |cos| = 1
        self.g_mid = 0.5 * (g_lo + g_hi)
        self.g_half = 0.5 * (g_hi - g_lo)
        t0 = -ts * (xi1 * m22 + xi2 * m11)  # tr A = g t0
        d0 = ts * ts * xi1 * xi2  # det A = g d0
        self.rho = max(
            g
            * max(
                ts * xi1 * m22 + ts * xi2 * abs(m12) * c, ts * xi2 * m11 + ts * xi1 * abs(m12) * c
            )
            for g, c in ((g_lo, 0.0), (g_hi, 1.0))
        )

        def xy(g):
            return _exp_xy(np.asarray(g, dtype=np.float64) * t0, np.asarray(g) * d0)

        # Least squares on 400 Chebyshev points: coefficients resolved to ~1e-16.
        deg_max = 16
        nodes = np.cos(np.pi * (np.arange(400) + 0.5) / 400)
        fx, fy = xy(self.g_mid + self.g_half * nodes)
        a_x = cheb.chebfit(nodes, fx, deg_max)
        a_y = cheb.chebfit(nodes, fy, deg_max)
        target = 0.5 * u * math.exp(-self.rho)  # ||exp(A)|| >= exp(-rho)
        # Coefficients below the float64 evaluation noise of x and y are not resolved;
        # they are counted as that noise floor once, not summed.
        floor = 2e-16 * max(abs(a_x[0]), abs(a_y[0]) * max(self.rho, 1.0))
        for deg in range(deg_max):
            tail_x = float(np.sum(np.abs(a_x[deg + 1 :])[np.abs(a_x[deg + 1 :]) > floor]))
            tail_y = float(np.sum(np.abs(a_y[deg + 1 :])[np.abs(a_y[deg + 1 :]) > floor]))
            bound = tail_x + tail_y * self.rho + (floor if u < 1e-12 else 0.0)
            if bound <= max(target, 2.0 * floor):
                break
        self.bound_2x2 = bound
        scale = self.g_half if self.g_half > 0.0 else 1.0
        powers = scale ** -np.arange(deg + 1)
        self.x_coef = cheb.cheb2poly(a_x[: deg + 1]) * powers
        self.y_coef = cheb.cheb2poly(a_y[: deg + 1]) * powers

        b_min = m33 + min(0.0, ibl)
        self.rho33 = ts * xi3 / b_min
        n = 0
        while True:
            r = self.rho33 ** (n + 1) / math.factorial(n + 1)
            r /= max(1e-300, 1.0 - self.rho33 / (n + 2))
            if r <= 0.5 * u * math.exp(-self.rho33) or n >= 30:
                break
            n += 1
        self.e33_degree = n
        self.bound_33 = r

    def expm(self, g: float, mc: float, cfg: _Config) -> np.ndarray:
        """exp(A) from the polynomials (float64), A = -Ts X^-1 M^-1 at g, mc = m12 cos."""
        xi1, xi2, _ = cfg.x_inv
        ts = cfg.Ts
        nom = cfg.nominal
        t = g - self.g_mid
        x = np.polynomial.polynomial.polyval(t, self.x_coef)
        y = np.polynomial.polynomial.polyval(t, self.y_coef)
        a = ts * g * np.array([[-xi1 * nom["m22"], xi1 * mc], [xi2 * mc, -xi2 * nom["m11"]]])
        return x * np.eye(2) + y * a


def _exp_xy(tr, det):
    """x, y of exp(A) = x I + y A for a 2x2 A with trace tr and determinant det
    (the cosh/sinh form of the kernel's ``_expm2``)."""
    m = 0.5 * tr
    d2 = m * m - det
    w = np.sqrt(np.abs(d2))
    small = w < 1e-8
    wsafe = np.where(small, 1.0, w)
    ch = np.where(d2 >= 0.0, np.cosh(w), np.cos(w))
    sh = np.where(d2 >= 0.0, np.sinh(w), np.sin(w)) / wsafe
    sh = np.where(small, 1.0 + np.sign(d2) * w * w / 6.0, sh)
    em = np.exp(m)
    return em * (ch - m * sh), em * sh


def ndo_series(controller: CompiledController, precision: str = "double") -> NdoSeries:
    """The fast form's NDO polynomials and error bounds for ``controller``."""
    return NdoSeries(_Config(controller), precision)


def _horner(coef, var: str, precision: str) -> str:
    """``c0 + var * (c1 + var * (...))`` as a C expression."""
    coef = [float(c) for c in coef]
    text = _literal(coef[-1], precision)
    for c in reversed(coef[:-1]):
        text = f"{_literal(c, precision)} + {var} * ({text})"
    return f"({text})"


# --------------------------------------------------------------------------------------
# Templates (@key@ substitutions and `number` literals as in mwip.export)

_SINCOS_DOUBLE = """\
static void sincos_(real x, real *s, real *c)
{
    *s = sin(x);
    *c = cos(x);
}
"""

_SINCOS_FLOAT = """\
/* sin and cos of x in float: x - q pi/2 with pi/2 split in three floats (the first two
 * products exact for |q| < 2^16), then Cephes' sinf/cosf minimax polynomials on
 * |r| <= pi/4 (S. L. Moshier, Cephes Math Library, sin.c/sinf.c). Measured against the
 * double-precision sin and cos: @sincos_err@. */
static void sincos_(real x, real *s, real *c)
{
    real r = x;
    real z, sr, cr;
    int32_t q = 0;
    if (@fabs@(x) > `0.7853981633974483`) {
        const real kq = x * `0.6366197723675814`;
        real fq;
        q = (int32_t)(kq >= `0.0` ? kq + `0.5` : kq - `0.5`);
        fq = (real)q;
        r = ((x - fq * @PIO2_1@) - fq * @PIO2_2@) - fq * @PIO2_3@;
    }
    z = r * r;
    sr = r + r * z * (`-0.16666654611` + z * (`0.0083321608736` + z * `-0.00019515295891`));
    cr = `1.0` - `0.5` * z
         + z * z * (`0.04166664568298827` + z * (`-0.001388731625493765`
                                               + z * `2.443315711809948e-05`));
    switch (q & 3) {
    case 0: *s = sr; *c = cr; break;
    case 1: *s = cr; *c = -sr; break;
    case 2: *s = -sr; *c = -cr; break;
    default: *s = -cr; *c = sr; break;
    }
}
"""

_NDO = """\
/* Advance the NDO state z over the last interval (11)-(12), exponential Euler, as the
 * kernel's _ndo_update: z+ = w + exp(-L Ts)(z - w), w = N^(q, q') - Eu u - p(q'),
 * L = X^-1 M^-1(theta) frozen at the previous sample. The previous step stored sin, cos,
 * 1/det M and 1/(m33^ + Ibl^ sin^2) of that sample's tilt.
 * exp(-L Ts) = x I + y (-L Ts) (Cayley-Hamilton), x and y polynomials in
 * g - G_MID, g = 1/det M (degree @deg2@): truncation error <= @bound2@ in the 1-norm
 * over all tilts (max ||L Ts||_1 = @rho@). exp(-l33 Ts): Taylor polynomial of degree
 * @deg3@, remainder <= @bound3@ (|l33 Ts| <= @rho3@). */
static void ndo_update(const @P@mem *m, real z[3])
{
    const real s = m->sin_prev;
    const real c = m->cos_prev;
    const real g = m->inv_det_prev;
    const real thd = m->prev_y[1];
    const real psd = m->prev_y[2];
    const real ald = m->prev_y[4];
    const real usum = m->u_r_applied + m->u_l_applied;
    const real udif = m->u_r_applied - m->u_l_applied;
    const real ald2 = ald * ald;
    /* w = N^ - Eu u - p(q'): N^ of (4) nominal, flat ground; Eu of (4); p = X^-1 q' (12) */
    const real w1 = NEG_M12_HAT * s * (thd * thd + ald2) - usum - XINV1 * psd;
    const real w2 = usum - s * (IBL_HAT * c * ald2 + GB_HAT) - XINV2 * thd;
    const real w3 = s * ald * (TWO_IBL_HAT * c * thd + M12_HAT * psd) - B_OVER_R * udif
                    - XINV3 * ald;
    const real dg = g - G_MID;
    const real ex = @poly_x@;
    const real ey = @poly_y@ * g;
    const real mc = M12_HAT * c;
    const real d1 = z[0] - w1;
    const real d2 = z[1] - w2;
    /* -L Ts = g Ts [[-xi1 m22^, xi1 Mc12], [xi2 Mc12, -xi2 m11^]] */
    const real a33 = NEG_TS_XINV3 * m->inv_b_prev;
    z[0] = w1 + ex * d1 + ey * (NEG_TS_XINV1_M22 * d1 + TS_XINV1 * mc * d2);
    z[1] = w2 + ex * d2 + ey * (TS_XINV2 * mc * d1 + NEG_TS_XINV2_M11 * d2);
    z[2] = w3 + @poly_33@ * (z[2] - w3);
}
"""

_DSC_VIRTUAL = """\
/* Virtual control (26) with x1 of (18):
 * x4_bar = x4 + (m22^ + Mc12)(k11 S11 + x3)/(m11^ + Mc12). */
static real dsc_x4_bar(const real y[5], real mc)
{
    return y[2] + (M22_HAT + mc) * (K11 * y[0] + y[1]) / (M11_HAT + mc);
}
"""

_RESET = """\
void @P@reset(@P@mem *mem, const real y[5])
{
    real s, c;
    int i;
    sincos_(y[0], &s, &c);
    mem->u_r_applied = `0.0`;
    mem->u_l_applied = `0.0`;
@reset_z@@reset_dsc@    for (i = 0; i < 5; ++i) {
        mem->prev_y[i] = y[i];
    }
    mem->sin_prev = s;
    mem->cos_prev = c;
    mem->inv_det_prev = `1.0` / (M11M22_HAT - (M12_HAT * c) * (M12_HAT * c));
    mem->inv_b_prev = `1.0` / (M33_HAT + IBL_HAT * s * s);
    mem->count = 0u;
}
"""

_RESET_NO_TRIG = """\
void @P@reset(@P@mem *mem, const real y[5])
{
    int i;
    mem->u_r_applied = `0.0`;
    mem->u_l_applied = `0.0`;
@reset_z@@reset_dsc@    for (i = 0; i < 5; ++i) {
        mem->prev_y[i] = y[i];
    }
    mem->sin_prev = `0.0`; /* no observer: the tilt's trigonometry is not needed */
    mem->cos_prev = `1.0`;
    mem->inv_det_prev = `0.0`;
    mem->inv_b_prev = `0.0`;
    mem->count = 0u;
}
"""

_RESET_Z = """\
    mem->z[0] = -XINV1 * y[2]; /* (11)-(12): z(0) = -X^-1 q'(0), tau_d^(0) = 0 */
    mem->z[1] = -XINV2 * y[1];
    mem->z[2] = -XINV3 * y[4];
"""

_RESET_Z_NONE = """\
    mem->z[0] = `0.0`; /* no observer configured (X^-1 = 0): z stays 0 */
    mem->z[1] = `0.0`;
    mem->z[2] = `0.0`;
"""

_RESET_DSC = """\
    mem->x4d = dsc_x4_bar(y, M12_HAT * c); /* (27): x4d(0) = x4_bar(0) */
    mem->x5d = NEG_K12 * y[3];
"""

_RESET_NO_DSC = """\
    mem->x4d = `0.0`; /* no DSC filters in this controller */
    mem->x5d = `0.0`;
"""

_STEP_HEAD = """\
void @P@step(const @P@mem *in, @P@mem *out, const real y[5], real torque[2],
@step_indent@real signals[@U@N_SIGNALS])
{
    /* everything is read from *in before *out is written: they may be the same struct */
    real ur, ul;
    int i;
"""

_STEP_TRIG = """\
    real s, c, mc, inv_det, inv_b;
"""

_STEP_OBS_DECL = """\
    real z[3];
    real tau1, tau2, tau3;
"""

_STEP_DSC_DECL = """\
    real x4_bar, x5_bar, S21, S22, x4d_next, x5d_next, uAh, uBh, h;
    const real x4d = in->x4d;
    const real x5d = in->x5d;
"""

_STEP_TRIG_BODY = """\
    sincos_(y[0], &s, &c); /* the step's only sine and cosine */
    mc = M12_HAT * c; /* Mc12 (19) */
    inv_det = `1.0` / (M11M22_HAT - mc * mc); /* 1/det M, kept for the next NDO update */
    inv_b = `1.0` / (M33_HAT + IBL_HAT * s * s); /* 1/(m33^ + Ibl^ s^2), likewise */
"""

_STEP_OBS_BODY = """\
    z[0] = in->z[0];
    z[1] = in->z[1];
    z[2] = in->z[2];
    if (in->count > 0u) {
        ndo_update(in, z); /* (11)-(12) over the interval that just ended */
    }
"""

_STEP_DSC_BODY = """\
    /* u_DSC (32)-(34), filters (27) */
    x4_bar = dsc_x4_bar(y, mc); /* (26) */
    x5_bar = NEG_K12 * y[3];
    S21 = y[2] - x4d; /* (29) */
    S22 = y[4] - x5d;
    h = `0.5` / (M22_HAT + mc); /* 1/(2 (m22^ + Mc12)), shared by (33) and (23) */
    /* 2 h x (33): x4d' - k21 S21 = (x4_bar - x4d)/T11 - k21 S21 of (27), (33), with
     * x4_bar - x4d = (x4_bar - x4) + S21; det M = m11^ m22^ - Mc12^2; Ibl c^2 - m22 =
     * (Ibl - m22) - Ibl s^2 */
    uAh = s * (M12_HAT * ((IBL_M22_HAT - IBL_HAT * s * s) * (y[4] * y[4])
                          - M22_HAT * (y[1] * y[1]))
               + M12GB_HAT * c)
          + (M11M22_HAT - mc * mc) * ((x4_bar - y[2]) * INV_T11 + INV_T11_K21 * S21);
    /* u_B/2 of (34), over r/(2 b): x5d' - k22 S22 likewise */
    uBh = (TWO_IBL_HAT * c * y[1] + M12_HAT * y[2]) * s * y[4]
          + (M33_HAT + IBL_HAT * s * s) * ((x5_bar - y[4]) * INV_T12 + INV_T12_K22 * S22);
    /* (27) discretised exactly for a held input */
    x4d_next = x4_bar + (x4d - x4_bar) * FILTER_A4;
    x5d_next = x5_bar + (x5d - x5_bar) * FILTER_A5;
"""

_STEP_LINEAR_BODY = """\
    ur = `0.0`; /* u = K y */
    ul = `0.0`;
    for (i = 0; i < 5; ++i) {
        ur += K_LINEAR[0][i] * y[i];
        ul += K_LINEAR[1][i] * y[i];
    }
"""

_STEP_ZERO_BODY = """\
    ur = `0.0`; /* zero-torque controller (open loop) */
    ul = `0.0`;
"""

_STEP_TAU = """\
    /* (11): tau_d^ = z + p(q'), p = X^-1 q' (12) */
    tau1 = z[0] + XINV1 * y[2];
    tau2 = z[1] + XINV2 * y[1];
    tau3 = z[2] + XINV3 * y[4];
"""

_STEP_COMP = """\
    {
        /* NDO compensation u_d (23), added to the control (22) */
        const real common = (mc * tau2 - M22_HAT * tau1) * @h@;
        if (signals != 0) {
            signals[@U@SIG_U_D_R] = common - HALF_R_OVER_B * tau3;
            signals[@U@SIG_U_D_L] = common + HALF_R_OVER_B * tau3;
        }
        ur += common - HALF_R_OVER_B * tau3;
        ul += common + HALF_R_OVER_B * tau3;
    }
"""

# DSC + compensation: u = 0.5 (uA + uB) + u_d (22), (32), (23) in shared factors
_STEP_DSC_NDO_U = """\
    {
        const real uh = h * (uAh + mc * tau2 - M22_HAT * tau1); /* u_A/2 + common of (23) */
        const real vh = HALF_R_OVER_B * (uBh - tau3);         /* u_B/2 - r tau3/(2 b) */
        if (signals != 0) {
            signals[@U@SIG_U_D_R] = h * (mc * tau2 - M22_HAT * tau1) - HALF_R_OVER_B * tau3;
            signals[@U@SIG_U_D_L] = h * (mc * tau2 - M22_HAT * tau1) + HALF_R_OVER_B * tau3;
        }
        ur = uh + vh; /* (22), (32) */
        ul = uh - vh;
    }
"""

_STEP_DSC_U = """\
    uAh *= h;
    uBh *= HALF_R_OVER_B;
    ur = uAh + uBh; /* (32) */
    ul = uAh - uBh;
"""

_STEP_TAIL = """\
    if (signals != 0) {
        signals[@U@SIG_U_RAW_R] = ur; /* before saturation */
        signals[@U@SIG_U_RAW_L] = ul;
    }
    if (@fabs@(ur) > @U@TORQUE_LIMIT) { /* one comparison each; NaN passes, as in the kernel */
        ur = @copysign@(@U@TORQUE_LIMIT, ur);
    }
    if (@fabs@(ul) > @U@TORQUE_LIMIT) {
        ul = @copysign@(@U@TORQUE_LIMIT, ul);
    }
@write_state@    for (i = 0; i < 5; ++i) {
        out->prev_y[i] = y[i];
    }
    out->count = (in->count < UINT32_MAX) ? in->count + 1u : in->count;
    /* until the application reports the applied torque, assume the command was applied */
    out->u_r_applied = ur;
    out->u_l_applied = ul;
    torque[0] = ur;
    torque[1] = ul;
}

void @P@applied(@P@mem *mem, real u_r, real u_l)
{
    mem->u_r_applied = u_r;
    mem->u_l_applied = u_l;
}
"""


def _signals_block(cfg: _Config) -> str:
    lines = ["    if (signals != 0) {",
             "        for (i = 0; i < @U@N_SIGNALS; ++i) {",
             "            signals[i] = @nan@;",
             "        }"]  # fmt: skip
    if cfg.observer:
        lines += [f"        signals[@U@SIG_TAU_HAT_{j}] = tau{j};" for j in (1, 2, 3)]
    else:
        lines += [f"        signals[@U@SIG_TAU_HAT_{j}] = `0.0`;" for j in (1, 2, 3)]
    if cfg.kind == k.KIND_DSC:
        for sig, val in (("S11", "y[0]"), ("S12", "y[3]"), ("S21", "S21"), ("S22", "S22"),
                         ("X4D", "x4d"), ("X5D", "x5d"), ("X4_BAR", "x4_bar"),
                         ("X5_BAR", "x5_bar")):  # fmt: skip
            lines.append(f"        signals[@U@SIG_{sig}] = {val};")
    lines.append("    }")
    return "\n".join(lines) + "\n"


def _constants(cfg: _Config, series: NdoSeries | None) -> list[tuple[str, float, str]]:
    nom = cfg.nominal
    xi1, xi2, xi3 = cfg.x_inv
    ts = cfg.Ts
    out = [
        ("XINV1", xi1, "X^-1 (12), psi row, kg m^2/s"),
        ("XINV2", xi2, "X^-1 (12), theta row, kg m^2/s"),
        ("XINV3", xi3, "X^-1 (12), alpha row, kg m^2/s"),
        ("M11_HAT", nom["m11"], "m11^, kg m^2 (3)"),
        ("M12_HAT", nom["m12"], "m12^ = mb^ l^ r^, kg m^2 (3)"),
        ("NEG_M12_HAT", -nom["m12"], "-m12^, kg m^2"),
        ("M22_HAT", nom["m22"], "m22^, kg m^2 (3)"),
        ("M33_HAT", nom["m33"], "m33^, kg m^2 (3)"),
        ("M11M22_HAT", nom["m11"] * nom["m22"], "m11^ m22^, kg^2 m^4"),
        ("IBL_HAT", nom["Ibl"], "Ibl^, kg m^2 (3)"),
        ("TWO_IBL_HAT", 2.0 * nom["Ibl"], "2 Ibl^, kg m^2"),
        ("IBL_M22_HAT", nom["Ibl"] - nom["m22"], "Ibl^ - m22^, kg m^2"),
        ("GB_HAT", nom["Gb"], "Gb^ = mb^ g l^, N m (3)"),
        ("M12GB_HAT", nom["m12"] * nom["Gb"], "m12^ Gb^, kg m^2 N m"),
        ("B_OVER_R", nom["b"] / nom["r"], "b^/r^ (b: HALF the wheel distance), yaw row of Eu (4)"),
        ("HALF_R_OVER_B", 0.5 * nom["r"] / nom["b"], "r^/(2 b^) of (23), (32)-(34)"),
        ("NEG_TS_XINV1_M22", -ts * xi1 * nom["m22"], "-Ts xi1 m22^"),
        ("NEG_TS_XINV2_M11", -ts * xi2 * nom["m11"], "-Ts xi2 m11^"),
        ("TS_XINV1", ts * xi1, "Ts xi1"),
        ("TS_XINV2", ts * xi2, "Ts xi2"),
        ("NEG_TS_XINV3", -ts * xi3, "-Ts xi3"),
    ]  # fmt: skip
    if series is not None:
        out.append(("G_MID", series.g_mid, "centre of the range of g = 1/det M, 1/(kg^2 m^4)"))
    if cfg.kind == k.KIND_DSC:
        k11, k12, k21, k22, t11, t12 = (float(v) for v in cfg.gains[:6])
        out += [
            ("K11", k11, "k11, 1/s (26)"),
            ("NEG_K12", -k12, "-k12, 1/s (26)"),
            ("K21", k21, "k21, 1/s (33)"),
            ("K22", k22, "k22, 1/s (34)"),
            ("INV_T11", 1.0 / t11, "1/T11, 1/s (27)"),
            ("INV_T12", 1.0 / t12, "1/T12, 1/s (27)"),
            ("INV_T11_K21", 1.0 / t11 - k21, "1/T11 - k21, 1/s"),
            ("INV_T12_K22", 1.0 / t12 - k22, "1/T12 - k22, 1/s"),
            ("FILTER_A4", math.exp(-ts / t11), "exp(-Ts/T11): filter (27) for a held x4_bar"),
            ("FILTER_A5", math.exp(-ts / t12), "exp(-Ts/T12): filter (27) for a held x5_bar"),
        ]
    return out


def _sincos_error(precision: str) -> str:
    """Measured max error of the float sincos_ against double sin/cos on |x| <= pi/3."""
    x = np.linspace(-math.pi / 3, math.pi / 3, 20001).astype(np.float32)
    s, c = _sincos_float(x)
    xd = x.astype(np.float64)
    err = max(np.max(np.abs(s - np.sin(xd))), np.max(np.abs(c - np.cos(xd))))
    return f"max abs error {err:.1e} on |x| <= pi/3 (float32 ulp of 1: 1.2e-07)"


_PIO2 = (1.5703125, 4.837512969970703125e-4)


def _pio2_parts() -> tuple[float, float, float]:
    p3 = float(np.float32(math.pi / 2 - _PIO2[0] - _PIO2[1]))
    return (_PIO2[0], _PIO2[1], p3)


def _sincos_float(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """numpy float32 mirror of the generated sincos_ (for the stated error)."""
    f = np.float32
    x = np.asarray(x, dtype=f)
    p1, p2, p3 = (f(v) for v in _pio2_parts())
    kq = x * f(0.6366197723675814)
    q = np.where(np.abs(x) > f(0.7853981633974483),
                 np.trunc(np.where(kq >= 0, kq + f(0.5), kq - f(0.5))),
                 f(0)).astype(np.int32)  # fmt: skip
    fq = q.astype(f)
    r = np.where(q != 0, ((x - fq * p1) - fq * p2) - fq * p3, x).astype(f)
    z = r * r
    sr = r + r * z * (f(-0.16666654611) + z * (f(0.0083321608736) + z * f(-0.00019515295891)))
    cr = (f(1.0) - f(0.5) * z + z * z * (f(0.04166664568298827) + z * (
        f(-0.001388731625493765) + z * f(2.443315711809948e-05))))  # fmt: skip
    qm = q & 3
    s = np.select([qm == 0, qm == 1, qm == 2], [sr, cr, -sr], -cr)
    c = np.select([qm == 0, qm == 1, qm == 2], [cr, -sr, -cr], sr)
    return s.astype(np.float64), c.astype(np.float64)


def render_fast(controller: CompiledController, name: str, precision: str) -> tuple[str, str]:
    """The header and source text of the fast form of ``controller``."""
    cfg = _Config(controller)
    series = NdoSeries(cfg, precision) if cfg.observer else None
    trig = cfg.observer or cfg.kind == k.KIND_DSC
    P, U = f"{name}_", f"{name.upper()}_"
    subs = {
        "P": P, "U": U,
        "nan": "(double)NAN" if precision == "double" else "NAN",
        "step_indent": " " * len(f"void {name}_step("),
        "h": "h" if cfg.kind == k.KIND_DSC else f"({_literal(0.5, precision)} / (M22_HAT + mc))",
        "fabs": "fabs" if precision == "double" else "fabsf",
        "copysign": "copysign" if precision == "double" else "copysignf",
    }  # fmt: skip
    parts = []
    if trig:
        if precision == "double":
            parts.append(_SINCOS_DOUBLE)
        else:
            p1, p2, p3 = _pio2_parts()
            parts.append(
                _SINCOS_FLOAT.replace("@PIO2_1@", _literal(p1, precision))
                .replace("@PIO2_2@", _literal(p2, precision))
                .replace("@PIO2_3@", _literal(p3, precision))
                .replace("@sincos_err@", _sincos_error(precision))
            )
    if series is not None:
        taylor = [1.0 / math.factorial(j) for j in range(series.e33_degree + 1)]
        parts.append(
            _NDO.replace("@poly_x@", _horner(series.x_coef, "dg", precision))
            .replace("@poly_y@", _horner(series.y_coef, "dg", precision))
            .replace("@poly_33@", _horner(taylor, "a33", precision))
            .replace("@deg2@", str(len(series.x_coef) - 1))
            .replace("@bound2@", f"{series.bound_2x2:.1e}")
            .replace("@rho@", f"{series.rho:.3g}")
            .replace("@deg3@", str(series.e33_degree))
            .replace("@bound3@", f"{series.bound_33:.1e}")
            .replace("@rho3@", f"{series.rho33:.3g}")
        )  # fmt: skip
    if cfg.kind == k.KIND_DSC:
        parts.append(_DSC_VIRTUAL)
    reset = _RESET if trig else _RESET_NO_TRIG
    reset = reset.replace("@reset_z@", _RESET_Z if cfg.observer else _RESET_Z_NONE)
    reset = reset.replace("@reset_dsc@", _RESET_DSC if cfg.kind == k.KIND_DSC else _RESET_NO_DSC)
    parts.append(reset)

    step = _STEP_HEAD
    if trig:
        step += _STEP_TRIG
    if cfg.observer:
        step += _STEP_OBS_DECL
    if cfg.kind == k.KIND_DSC:
        step += _STEP_DSC_DECL
    step += "\n"
    if trig:
        step += _STEP_TRIG_BODY
    if cfg.observer:
        step += _STEP_OBS_BODY
    dsc_body = _STEP_DSC_BODY.replace("@combine@", "")
    step += {k.KIND_ZERO: _STEP_ZERO_BODY, k.KIND_LINEAR: _STEP_LINEAR_BODY,
             k.KIND_DSC: dsc_body}[cfg.kind]  # fmt: skip
    if cfg.observer:
        step += _STEP_TAU
    step += _signals_block(cfg)
    if cfg.kind == k.KIND_DSC:
        step += _STEP_DSC_NDO_U if cfg.ndo else _STEP_DSC_U
    elif cfg.ndo:
        step += _STEP_COMP
    write = []
    if cfg.observer:
        write += [f"    out->z[{j}] = z[{j}];" for j in range(3)]
    else:
        write += [f"    out->z[{j}] = `0.0`;" for j in range(3)]
    if cfg.kind == k.KIND_DSC:
        write += ["    out->x4d = x4d_next;", "    out->x5d = x5d_next;"]
    else:
        write += ["    out->x4d = `0.0`;", "    out->x5d = `0.0`;"]
    if cfg.observer:
        write += ["    out->sin_prev = s;", "    out->cos_prev = c;",
                  "    out->inv_det_prev = inv_det;", "    out->inv_b_prev = inv_b;"]  # fmt: skip
    else:
        write += ["    out->sin_prev = `0.0`;", "    out->cos_prev = `1.0`;",
                  "    out->inv_det_prev = `0.0`;", "    out->inv_b_prev = `0.0`;"]  # fmt: skip
    step += _STEP_TAIL.replace("@write_state@", "\n".join(write) + "\n")
    if trig and not cfg.observer:
        # 1/det M and 1/B only feed the next NDO update: without an observer, skip them.
        step = step.replace(_STEP_TRIG, "    real s, c, mc;\n")
        step = "".join(ln for ln in step.splitlines(keepends=True)
                       if not ln.lstrip().startswith(("inv_det =", "inv_b =")))  # fmt: skip
    parts.append(step)
    code = _fill("\n".join(parts), subs, precision)

    lines = []
    for cname, value, comment in _constants(cfg, series):
        if re.search(rf"\b{cname}\b", code):
            lines += [
                f"/* {comment} */",
                f"static const real {cname} = {_literal(value, precision)};",
            ]
    if cfg.kind == k.KIND_LINEAR and "K_LINEAR" in code:
        lines.append(_emit_gain(cfg.gains.reshape(2, 5), precision))

    intro = _intro(controller, cfg, name, precision)
    intro = intro.replace(
        " */",
        " *\n * FAST FORM (mwip._export_fast): the same algorithm up to rounding, arranged for\n"
        " * a small chip (one sin/cos per step, constants folded, the NDO exponentials as\n"
        " * polynomials with the error bounds stated at ndo_update). */", 1,
    ) if intro.endswith(" */") else intro  # fmt: skip
    rule = "/* ---- {} " + "-" * 60
    source = "\n".join([
        intro, f'#include "{name}.h"', "", "#include <math.h>", "#include <stdint.h>", "",
        f"typedef {name}_real real;", "",
        rule.format("configuration (folded at generation time)")[:88] + " */",
        "\n".join(lines), "",
        rule.format("per-sample code")[:88] + " */",
        code,
    ])  # fmt: skip
    extra = [
        ("sin_prev;", "sin(theta) of the previous sample (fast form)"),
        ("cos_prev;", "cos(theta) of the previous sample"),
        ("inv_det_prev;", "1/det M(theta) of the previous sample, 1/(kg^2 m^4)"),
        ("inv_b_prev;", "1/(m33^ + Ibl^ sin^2 theta) of the previous sample, 1/(kg m^2)"),
    ]
    return _header(cfg, name, precision, intro, extra), source

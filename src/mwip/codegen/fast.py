"""The fast form of the C export: the kernel's algorithm rearranged for a small chip.

:func:`mwip.codegen.exact.export_c` with ``form="fast"`` writes this. It computes what
:mod:`mwip.control._kernels` computes up to rounding (the tests hold the double version
to 1e-12 relative per step against the Python kernel), with these changes, each chosen
at generation time from the controller's configuration:

- **One sin/cos and one N^ per step.** The NDO update over the last interval needs the
  previous sample's N^(q, q') - p(q'), M12(theta), 1/det M and 1/(m33 + Ibl sin^2),
  which the previous step computed (the DSC law needs N^ of its own sample): they are
  kept in the memory struct (``w_prev``, ``mc_prev``, ``inv_det_prev``,
  ``inv_b_prev``). In double the sine and cosine come from libm; in float from a
  polynomial pair on ``|r|`` <= pi/4, after subtracting a multiple of pi/2 split in three
  parts (Cephes' ``sinf`` minimax sine of degree 7; a near-minimax cosine of degree 6,
  3.7e-8 in exact arithmetic, ``_COS6``), which avoids libm's double-precision internals.
  N^ shares the products m12 sin and Ibl sin cos between its rows and B.
- **(33), (34) and the compensation (23) in one expression.** With N^ = (N1, N2, N3)
  of (4), u_A (m22 + Mc12) = m22 N1 - Mc12 N2 + det M (x4d' - k21 S21) (the paper's (33)
  and docs/rotor.md's general form alike), so u_A/2 + u_d's common part is
  ``h (m22 (N1 - tau1) - Mc12 (N2 - tau2) + det M (...))``, h = 1/(2 (m22 + Mc12)), and
  u_B/2 - r tau3/(2 b) is ``r/(2 b) (N3 - tau3 + B (...))``. x4d' - k21 S21 =
  (x4_bar - x4)/T11 + (1/T11 - k21) S21. N^ - tau_d^ = (N^ - p(q')) - z, the first
  being what the next observer update keeps (``w_prev``): tau_d^ itself is formed only
  for the signals. The yaw channel needs neither x5_bar nor S22: x5d' - k22 S22 and the
  filter (27) are linear in (alpha, alpha', x5d) with folded coefficients.
- **Constants folded**: products of nominal parameters, gains and Ts, the filter
  factors ``exp(-Ts/T)`` and the reciprocals ``1/T`` are literals; the step has three
  divisions: (26), h, and one for both 1/det M and 1/B (``1/(det M B)`` times B and
  det M).
- **The NDO's 2x2 exponential without exp/cosh/sinh/sqrt.** By Cayley-Hamilton
  ``exp(A) = x I + y A`` for the 2x2 ``A = -Ts X^-1 M^-1``, and x, y depend on A only
  through tr A = g T0 and det A = g D0, with g = 1/det M the one scalar that varies with
  the tilt. x(g) and y(g) are smooth: each is replaced by a polynomial in (g - g_mid),
  the Chebyshev series of the exact cosh/sinh form truncated at the lowest degrees whose
  dropped coefficients sum to less than half a unit roundoff of the precision. The bound
  on the truncation error, ``|dx| + |dy| max||A||_1`` (an upper bound of
  ``||exp(A)_poly - exp(A)||_1``), is written into the generated code. The yaw scalar
  ``exp(-Ts xi3 ib)``, ib = 1/(m33 + Ibl s^2), is its Chebyshev series in ib (modified
  Bessel coefficients, closed form) truncated likewise, with the tail bound stated.
  The C code evaluates all three in powers of g and ib (converted in float64, which
  changes their values by a few 1e-16: they are nearly constant over their ranges), so
  the step does not subtract the ranges' centres.
- **No float comparisons in float**: ``|x|`` > limit on the bit pattern (IEEE binary32),
  for the saturation and the sine's range test.

The memory struct has the four extra fields above (six values); everything else is as in
the exact form, so an application switches form by regenerating.
"""

from __future__ import annotations

import math
import re
import struct

import numpy as np
from numpy.polynomial import chebyshev as cheb

from mwip.codegen._common import (
    Config,
    controller_intro,
    emit_gain,
    fill,
    header_text,
    literal,
    nominal_constants,
    source_text,
)
from mwip.control import _kernels as k
from mwip.control.base import CompiledController

__all__ = ["render_fast", "ndo_series", "NdoSeries"]

_UNIT_ROUNDOFF = {"double": 2.0**-53, "float": 2.0**-24}


def _mc_range(nom: dict) -> tuple[float, float]:
    """(min, max) of Mc12^2 = (m12 cos + m12c)^2 over all tilts, kg^2 m^4."""
    m12, m12c = abs(nom["m12"]), abs(nom["m12c"])
    return (max(0.0, m12c - m12) ** 2, (m12c + m12) ** 2)


def _bessel_i(n: int, x: float) -> float:
    """Evaluate the modified Bessel function I_n(x) by its power series (``|x|`` small here)."""
    term = (0.5 * x) ** n / math.factorial(n)
    total, m = term, 0
    while abs(term) > 1e-30 * abs(total) and m < 60:
        m += 1
        term *= 0.25 * x * x / (m * (m + n))
        total += term
    return total


def _tail_sums(a: np.ndarray, floor: float) -> np.ndarray:
    """tail[d] = sum of ``|a[k]|``, k > d, over the coefficients above ``floor``."""
    mag = np.where(np.abs(a) > floor, np.abs(a), 0.0)
    return np.array([float(np.sum(mag[d + 1 :])) for d in range(len(a))])


class NdoSeries:
    """The polynomials that replace the NDO's exponentials, with their error bounds.

    Attributes
    ----------
    g_mid, g_half : float
        Centre and half-width of the range of g = 1/det M, 1/(kg^2 m^4).
    x_coef, y_coef : ndarray
        Ascending coefficients of x(g), y(g) in powers of (g - g_mid) (their own degrees).
    bound_2x2 : float
        Bound of the truncation error ||E_poly - exp(A)||_1 over the whole range: the
        dropped Chebyshev coefficients of x and y (those resolved in float64) plus, in
        double, the float64 noise floor of the fit (a few 1e-16).
    rho : float
        max ||A||_1 over the tilt, A = -Ts X^-1 M^-1.
    ib_mid, ib_half : float
        Centre and half-width of the range of ib = 1/(m33 + Ibl sin^2), 1/(kg m^2).
    e33_coef : ndarray
        Ascending coefficients of exp(-Ts xi3 ib) in powers of (ib - ib_mid).
    e33_degree : int
    bound_33 : float
        Bound of its truncation error (the dropped Chebyshev coefficients, closed form).
    rho33 : float
        max ``|Ts xi3 ib|``.
    x_mono, y_mono, e33_mono : ndarray
        The same polynomials in powers of g and ib (ascending), as the generated code
        evaluates them (no shift at run time).
    conversion_error : float
        max ``|mono - shifted|`` over the ranges, relative to the polynomial's largest
        value: what the float64 change of basis adds (a few 1e-16).
    """

    def __init__(self, cfg: Config, precision: str):
        nom = cfg.nominal
        m11, m22, m33, ibl = (nom[n] for n in ("m11", "m22", "m33", "Ibl"))
        xi1, xi2, xi3 = cfg.x_inv
        ts = cfg.Ts
        u = _UNIT_ROUNDOFF[precision]
        t_lo, t_hi = _mc_range(nom)
        g_lo = 1.0 / (m11 * m22 - t_lo)
        g_hi = 1.0 / (m11 * m22 - t_hi)
        self.g_mid = 0.5 * (g_lo + g_hi)
        self.g_half = 0.5 * (g_hi - g_lo)
        mc_max = math.sqrt(t_hi)
        t0 = -ts * (xi1 * m22 + xi2 * m11)  # tr A = g t0
        d0 = ts * ts * xi1 * xi2  # det A = g d0
        self.rho = g_hi * ts * max(xi1 * m22 + xi2 * mc_max, xi2 * m11 + xi1 * mc_max)

        # Least squares on 400 Chebyshev points: coefficients resolved to ~1e-16.
        deg_max = 16
        nodes = np.cos(np.pi * (np.arange(400) + 0.5) / 400)
        g = self.g_mid + self.g_half * nodes
        fx, fy = _exp_xy(g * t0, g * d0)
        a_x = cheb.chebfit(nodes, fx, deg_max)
        a_y = cheb.chebfit(nodes, fy, deg_max)
        target = 0.5 * u * math.exp(-self.rho)  # ||exp(A)|| >= exp(-rho)
        # Coefficients below the float64 evaluation noise of x and y are not resolved;
        # they are counted as that noise floor once, not summed.
        floor_x = 2e-16 * abs(a_x[0])
        floor_y = 2e-16 * abs(a_y[0])
        noise = (floor_x + self.rho * floor_y) if u < 1e-12 else 0.0
        tail_x, tail_y = _tail_sums(a_x, floor_x), _tail_sums(a_y, floor_y)
        best = None
        for dx in range(deg_max + 1):
            for dy in range(deg_max + 1):
                bound = tail_x[dx] + self.rho * tail_y[dy] + noise
                if bound <= max(target, 2.0 * noise):
                    key = (dx + dy, bound)
                    if best is None or key < best[0]:
                        best = (key, dx, dy)
        if best is None:  # not resolved within deg_max: state the bound that is reached
            dx = dy = deg_max
            best = ((2 * deg_max, tail_x[dx] + self.rho * tail_y[dy] + noise), dx, dy)
        (_, self.bound_2x2), dx, dy = best
        scale = self.g_half if self.g_half > 0.0 else 1.0
        self.x_coef = cheb.cheb2poly(a_x[: dx + 1]) * scale ** -np.arange(dx + 1)
        self.y_coef = cheb.cheb2poly(a_y[: dy + 1]) * scale ** -np.arange(dy + 1)

        # exp(kappa ib), ib = mid + half t: exp(kappa mid) (I0(v) + 2 sum I_j(v) T_j(t)),
        # v = kappa half; |I_j(v)| <= (|v|/2)^j / j! exp(v^2/4).
        ib_lo = 1.0 / (m33 + max(0.0, ibl))
        ib_hi = 1.0 / (m33 + min(0.0, ibl))
        self.ib_mid = 0.5 * (ib_lo + ib_hi)
        self.ib_half = 0.5 * (ib_hi - ib_lo)
        kappa = -ts * xi3
        self.rho33 = ts * abs(xi3) * ib_hi
        v = kappa * self.ib_half
        a = abs(0.5 * v)
        e_mid = math.exp(kappa * self.ib_mid)
        target = 0.5 * u * math.exp(-self.rho33)
        n = 0
        while True:
            ratio = a / (n + 2)
            tail = 2.0 * a ** (n + 1) / math.factorial(n + 1) * math.exp(a * a) / (1.0 - ratio)
            tail *= e_mid
            if tail <= target or n >= 30:
                break
            n += 1
        coef = [_bessel_i(j, v) * (1.0 if j == 0 else 2.0) for j in range(n + 1)]
        scale = self.ib_half if self.ib_half > 0.0 else 1.0
        self.e33_coef = e_mid * cheb.cheb2poly(coef) * scale ** -np.arange(n + 1)
        self.e33_degree = n
        self.bound_33 = tail

        # What the C code evaluates: the same polynomials in powers of g and ib, which
        # saves the shift by g_mid and ib_mid at each step. Converted in float64; x, y and
        # the yaw factor are nearly constant over their ranges, so the conversion is
        # well conditioned (conversion_error, measured, is a few 1e-16).
        self.x_mono = _unshift(self.x_coef, self.g_mid)
        self.y_mono = _unshift(self.y_coef, self.g_mid)
        self.e33_mono = _unshift(self.e33_coef, self.ib_mid)
        g = self.g_mid + self.g_half * np.linspace(-1.0, 1.0, 2001)
        ib = self.ib_mid + self.ib_half * np.linspace(-1.0, 1.0, 2001)
        self.conversion_error = max(
            _max_rel(self.x_mono, self.x_coef, g, self.g_mid),
            _max_rel(self.y_mono, self.y_coef, g, self.g_mid),
            _max_rel(self.e33_mono, self.e33_coef, ib, self.ib_mid),
        )

    def expm(self, g: float, mc: float, cfg: Config) -> np.ndarray:
        """exp(A) from the polynomials as the C code has them (in powers of g; float64).

        Parameters
        ----------
        g : float
            1/det M, 1/(kg^2 m^4).
        mc : float
            Mc12, kg m^2.
        cfg : Config
            The controller's configuration (X^-1, nominal masses, Ts).

        Returns
        -------
        ndarray
            The 2x2 exp(A), A = -Ts X^-1 M^-1.
        """
        xi1, xi2, _ = cfg.x_inv
        nom = cfg.nominal
        x = np.polynomial.polynomial.polyval(g, self.x_mono)
        y = np.polynomial.polynomial.polyval(g, self.y_mono)
        a = cfg.Ts * g * np.array([[-xi1 * nom["m22"], xi1 * mc], [xi2 * mc, -xi2 * nom["m11"]]])
        return x * np.eye(2) + y * a

    def e33(self, ib: float) -> float:
        """exp(-Ts xi3 ib) from its polynomial as the C code has it (in powers of ib).

        Parameters
        ----------
        ib : float
            1/(m33^ + Ibl^ sin^2 theta), 1/(kg m^2).

        Returns
        -------
        float
        """
        return float(np.polynomial.polynomial.polyval(ib, self.e33_mono))


def _unshift(coef, mid: float) -> np.ndarray:
    """Coefficients in powers of v of the polynomial ``sum coef[k] (v - mid)^k``."""
    shifted = np.polynomial.Polynomial(np.asarray(coef, dtype=np.float64))
    return np.asarray(shifted(np.polynomial.Polynomial([-mid, 1.0])).coef, dtype=np.float64)


def _max_rel(mono, coef, v: np.ndarray, mid: float) -> float:
    """Return max |mono(v) - coef(v - mid)| over v over the largest |coef(v - mid)|."""
    ref = np.polynomial.polynomial.polyval(v - mid, coef)
    diff = np.polynomial.polynomial.polyval(v, mono) - ref
    return float(np.max(np.abs(diff)) / np.max(np.abs(ref)))


def _exp_xy(tr, det):
    """Return x, y of exp(A) = x I + y A for a 2x2 A with trace tr and determinant det.

    This is the cosh/sinh form of the kernel's ``_expm2``.
    """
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
    """Return the fast form's NDO polynomials and error bounds for ``controller``."""
    return NdoSeries(Config(controller), precision)


def _horner(coef, var: str, precision: str) -> str:
    """``c0 + var * (c1 + var * (...))`` as a C expression."""
    coef = [float(c) for c in coef]
    text = literal(coef[-1], precision)
    for c in reversed(coef[:-1]):
        text = f"{literal(c, precision)} + {var} * ({text})"
    return f"({text})"


# --------------------------------------------------------------------------------------
# Templates (@key@ substitutions and `number` literals as in mwip.codegen.exact)

_SINCOS_DOUBLE = """\
static void sincos_(real x, real *s, real *c)
{
    *s = sin(x);
    *c = cos(x);
}
"""

_BITS_FLOAT = """\
/* The float's bit pattern (IEEE binary32): for x not NaN, the unsigned order of
 * bits & 0x7fffffff is the order of |x|; a NaN's is above that of infinity. */
typedef union {
    real f;
    uint32_t u;
} bits_;
typedef char float_is_32_bits_[(sizeof(real) == sizeof(uint32_t)) ? 1 : -1];
#define ABS_MASK_ 0x7fffffffu
#define INF_BITS_ 0x7f800000u
"""

_SINCOS_FLOAT = """\
/* sin and cos of x in float: x - q pi/2 with pi/2 split in three floats (the first two
 * products exact for |q| < 2^16), then on |r| <= pi/4 Cephes' sinf minimax polynomial
 * (S. L. Moshier, Cephes Math Library, sinf.c; degree 7) and a degree-6 near-minimax
 * cosine 1 + z (c2 + z (c4 + z c6)), z = r^2 (mwip.codegen.fast._COS6: max error
 * 3.7e-8 in exact arithmetic, one degree less than Cephes' cosf). Measured against
 * the double-precision sin and cos: @sincos_err@. */
static void sincos_(real x, real *s, real *c)
{
    real r = x;
    real z, sr, cr;
    int32_t q = 0;
    bits_ b;
    b.f = x;
    if ((b.u & ABS_MASK_) > @PIO4_BITS@u && (b.u & ABS_MASK_) < INF_BITS_) { /* |x| > pi/4 */
        const real kq = x * `0.6366197723675814`;
        real fq;
        q = (int32_t)(kq >= `0.0` ? kq + `0.5` : kq - `0.5`);
        fq = (real)q;
        r = ((x - fq * @PIO2_1@) - fq * @PIO2_2@) - fq * @PIO2_3@;
    }
    z = r * r;
    sr = r + r * z * (`-0.16666654611` + z * (`0.0083321608736` + z * `-0.00019515295891`));
    cr = `1.0` + z * (@COS6_2@ + z * (@COS6_4@ + z * @COS6_6@));
    switch (q & 3) {
    case 0: *s = sr; *c = cr; break;
    case 1: *s = cr; *c = -sr; break;
    case 2: *s = -sr; *c = -cr; break;
    default: *s = -cr; *c = sr; break;
    }
}
"""

_CLIP_DOUBLE = """\
/* The torque limit (one comparison; NaN passes, as in the kernel). */
static real clip_(real u)
{
    return (fabs(u) > @U@TORQUE_LIMIT) ? copysign(@U@TORQUE_LIMIT, u) : u;
}
"""

_CLIP_FLOAT = """\
/* The torque limit on the bit pattern: |u| > limit -> copysign(limit, u); NaN passes,
 * as in the kernel. */
static real clip_(real u)
{
    bits_ b;
    b.f = u;
    if ((b.u & ABS_MASK_) > @LIMIT_BITS@u && (b.u & ABS_MASK_) <= INF_BITS_) {
        b.u = (b.u & ~ABS_MASK_) | @LIMIT_BITS@u;
    }
    return b.f;
}
"""

_CLIP_NONE = """\
/* No torque limit: the command passes unchanged. */
static real clip_(real u)
{
    return u;
}
"""

_NDO = """\
/* Advance the NDO state z over the last interval (11)-(12), exponential Euler, as the
 * kernel's _ndo_update: z+ = w + exp(-L Ts)(z - w), w = N^(q, q') - Eu u - p(q'),
 * L = X^-1 M^-1(theta) frozen at the previous sample. The previous step stored
 * N^ - p(q') (w_prev), Mc12, 1/det M and 1/(m33^ + Ibl^ sin^2) of its sample.
 * exp(-L Ts) = x I + y (-L Ts) (Cayley-Hamilton), x and y polynomials in
 * g = 1/det M (degrees @degx@ and @degy@): truncation error <= @bound2@ in the
 * 1-norm over all tilts (max ||L Ts||_1 = @rho@). exp(-l33 Ts) = exp(-Ts xi3 ib),
 * ib = 1/(m33^ + Ibl^ sin^2): its Chebyshev series in ib, degree @deg3@,
 * truncation error <= @bound3@ (|l33 Ts| <= @rho3@). The series are centred on the
 * middle of their ranges and written here in powers of g and ib (changed in float64:
 * <= @conv@ of their values). */
static void ndo_update(const @P@mem *m, real z[3])
{
    const real usum = m->u_r_applied + m->u_l_applied;
    /* w = N^ - Eu u - p(q'); Eu of (4) */
    const real w1 = m->w_prev[0] - usum;
    const real w2 = m->w_prev[1] + usum;
    const real w3 = m->w_prev[2] - B_OVER_R * (m->u_r_applied - m->u_l_applied);
    const real g = m->inv_det_prev;
    const real ex = @poly_x@;
    const real ey = @poly_y@ * g; /* @ey_what@ */
    const real d1 = z[0] - w1;
    const real d2 = z[1] - w2;
    /* -L Ts = g Ts [[-xi1 m22^, xi1 Mc12], [xi2 Mc12, -xi2 m11^]] */
@offdiag@    z[0] = w1 + (ex + @c11@ * ey) * d1 + @e12@ * d2;
    z[1] = w2 + @e21@ * d1 + (ex + @c22@ * ey) * d2;
    z[2] = w3 + @poly_33@ * (z[2] - w3);
}
"""

_DSC_VIRTUAL = """\
/* Virtual control (26) with x1 of (18), less x4:
 * x4_bar - x4 = (m22^ + Mc12)(k11 S11 + x3)/(m11^ + Mc12). */
static real dsc_dx4(const real y[5], real mc)
{
    return (M22_HAT + mc) * (K11 * y[0] + y[1]) / (M11_HAT + mc);
}
"""


def _bits(value: float, precision: str) -> int:
    """Return the IEEE bit pattern of ``value`` rounded to the precision."""
    if precision == "float":
        return struct.unpack("<I", struct.pack("<f", float(np.float32(value))))[0]
    return struct.unpack("<Q", struct.pack("<d", float(value)))[0]


def _signals_block(cfg: Config, tau_kept: bool) -> str:
    lines = ["    if (signals != 0) {"]
    if cfg.observer and not tau_kept:  # the step itself needs only N^ - tau_d^ = wn - z
        lines += [f"        const real tau{j} = z[{j - 1}] + p{j}; /* (11) */" for j in (1, 2, 3)]
    lines += ["        for (i = 0; i < @U@N_SIGNALS; ++i) {",
             "            signals[i] = @nan@;",
             "        }"]  # fmt: skip
    if cfg.observer:
        lines += [f"        signals[@U@SIG_TAU_HAT_{j}] = tau{j};" for j in (1, 2, 3)]
    else:
        lines += [f"        signals[@U@SIG_TAU_HAT_{j}] = `0.0`;" for j in (1, 2, 3)]
    if cfg.kind == k.KIND_DSC:
        for sig, val in (("S11", "y[0]"), ("S12", "y[3]"), ("S21", "S21"),
                         ("S22", "y[4] - x5d"), ("X4D", "x4d"), ("X5D", "x5d"),
                         ("X4_BAR", "x4_bar"), ("X5_BAR", "NEG_K12 * y[3]")):  # fmt: skip
            lines.append(f"        signals[@U@SIG_{sig}] = {val};")
    if cfg.ndo:
        lines += ["        signals[@U@SIG_U_D_R] = h * (mc * tau2 - M22_HAT * tau1)"
                  " - HALF_R_OVER_B * tau3; /* (23) */",
                  "        signals[@U@SIG_U_D_L] = h * (mc * tau2 - M22_HAT * tau1)"
                  " + HALF_R_OVER_B * tau3;"]  # fmt: skip
    lines += ["        signals[@U@SIG_U_RAW_R] = ur; /* before saturation */",
              "        signals[@U@SIG_U_RAW_L] = ul;",
              "    }"]  # fmt: skip
    return "\n".join(lines) + "\n"


def _constants(cfg: Config, series: NdoSeries | None) -> list[tuple[str, float, str]]:
    nom = cfg.nominal
    xi1, xi2, xi3 = cfg.x_inv
    out = [
        ("XINV1", xi1, "X^-1 (12), psi row, kg m^2/s"),
        ("XINV2", xi2, "X^-1 (12), theta row, kg m^2/s"),
        ("XINV3", xi3, "X^-1 (12), alpha row, kg m^2/s"),
        *nominal_constants(nom, ("M11_HAT", "M12_HAT", "M12C_HAT", "M22_HAT", "M33_HAT",
                                 "M11M22_HAT", "IBL_HAT", "GB_HAT", "B_OVER_R",
                                 "HALF_R_OVER_B")),
    ]  # fmt: skip
    if series is not None:
        c11, c22 = _ndo_diagonal(cfg)
        out += [("E_C11", c11, "(1,1) of -L Ts over the scaled y g, see ndo_update"),
                ("E_C22", c22, "(2,2) of -L Ts over the scaled y g")]  # fmt: skip
    if cfg.kind == k.KIND_DSC:
        k11, k12, k21, k22, t11, t12 = (float(v) for v in cfg.gains[:6])
        out += [
            ("K11", k11, "k11, 1/s (26)"),
            ("NEG_K12", -k12, "-k12, 1/s (26)"),
            ("INV_T11", 1.0 / t11, "1/T11, 1/s (27)"),
            ("INV_T11_K21", 1.0 / t11 - k21, "1/T11 - k21, 1/s"),
            ("FILTER_A4", math.exp(-cfg.Ts / t11), "exp(-Ts/T11): filter (27) for a held x4_bar"),
            ("FILTER_A5", math.exp(-cfg.Ts / t12), "exp(-Ts/T12): filter (27) for a held x5_bar"),
            (
                "FILTER_B5",
                -k12 * -math.expm1(-cfg.Ts / t12),
                "-k12 (1 - exp(-Ts/T12)): filter (27) for x5_bar = -k12 S12, 1/s",
            ),
            ("NEG_K12_INV_T12", -k12 / t12, "-k12/T12, 1/s^2 (26), (27)"),
            ("NEG_K22", -k22, "-k22, 1/s (33), (34)"),
            ("NEG_INV_T12_K22", k22 - 1.0 / t12, "k22 - 1/T12, 1/s"),
        ]
    return out


def _ndo_scale(cfg: Config) -> float:
    """Return the factor folded into y's polynomial.

    Ts xi when xi1 = xi2 (then the off-diagonal entries of -L Ts are both
    (y g Ts xi) Mc12), else Ts.
    """
    xi1, xi2, _ = cfg.x_inv
    return cfg.Ts * xi1 if xi1 == xi2 and xi1 != 0.0 else cfg.Ts


def _ndo_diagonal(cfg: Config) -> tuple[float, float]:
    xi1, xi2, _ = cfg.x_inv
    nom = cfg.nominal
    f = cfg.Ts / _ndo_scale(cfg)
    return (-f * xi1 * nom["m22"], -f * xi2 * nom["m11"])


def _sincos_error(precision: str) -> str:
    """Measured max error of the float sincos_ against double sin/cos on ``|x|`` <= pi/3."""
    x = np.linspace(-math.pi / 3, math.pi / 3, 20001).astype(np.float32)
    s, c = _sincos_float(x)
    xd = x.astype(np.float64)
    err = max(np.max(np.abs(s - np.sin(xd))), np.max(np.abs(c - np.cos(xd))))
    return f"max abs error {err:.1e} on |x| <= pi/3 (float32 ulp of 1: 1.2e-07)"


_PIO2 = (1.5703125, 4.837512969970703125e-4)

#: cos(r) ~ 1 + z (c2 + z (c4 + z c6)), z = r^2, |r| <= pi/4: (cos(r) - 1)/z fitted by
#: iteratively reweighted least squares towards the minimax of the absolute error
#: (max 3.7e-8 in exact arithmetic with these binary32 values; Cephes' degree-8 cosf
#: polynomial is more accurate than float needs here, at two operations more).
_COS6 = (-0.49999895691871643, 0.04165630042552948, -0.0013597902143374085)


def _pio2_parts() -> tuple[float, float, float]:
    p3 = float(np.float32(math.pi / 2 - _PIO2[0] - _PIO2[1]))
    return (_PIO2[0], _PIO2[1], p3)


def _sincos_float(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Numpy float32 mirror of the generated sincos_ (for the stated error)."""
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
    c2, c4, c6 = (f(v) for v in _COS6)
    cr = f(1.0) + z * (c2 + z * (c4 + z * c6))
    qm = q & 3
    s = np.select([qm == 0, qm == 1, qm == 2], [sr, cr, -sr], -cr)
    c = np.select([qm == 0, qm == 1, qm == 2], [cr, -sr, -cr], sr)
    return s.astype(np.float64), c.astype(np.float64)


def _reset(cfg: Config, mc: str) -> str:
    dsc = cfg.kind == k.KIND_DSC
    lines = ["void @P@reset(@P@mem *mem, const real y[5])", "{"]
    if dsc:
        lines += ["    real s, c;"]
    lines += ["    int i;"]
    if dsc:
        lines += ["    sincos_(y[0], &s, &c);"]
    lines += ["    mem->u_r_applied = `0.0`;", "    mem->u_l_applied = `0.0`;"]
    if cfg.observer:
        lines += ["    /* (11)-(12): z(0) = -X^-1 q'(0), tau_d^(0) = 0 */",
                  "    mem->z[0] = -XINV1 * y[2];",
                  "    mem->z[1] = -XINV2 * y[1];",
                  "    mem->z[2] = -XINV3 * y[4];"]  # fmt: skip
    else:
        lines += ["    mem->z[0] = `0.0`; /* no observer configured (X^-1 = 0): z stays 0 */",
                  "    mem->z[1] = `0.0`;",
                  "    mem->z[2] = `0.0`;"]  # fmt: skip
    if dsc:
        lines += [f"    mem->x4d = y[2] + dsc_dx4(y, {mc}); /* (27): x4d(0) = x4_bar(0) */",
                  "    mem->x5d = NEG_K12 * y[3];"]  # fmt: skip
    else:
        lines += ["    mem->x4d = `0.0`; /* no DSC filters in this controller */",
                  "    mem->x5d = `0.0`;"]  # fmt: skip
    lines += ["    for (i = 0; i < 5; ++i) {", "        mem->prev_y[i] = y[i];", "    }",
              "    for (i = 0; i < 3; ++i) { /* the first step has no observer update */",
              "        mem->w_prev[i] = `0.0`;", "    }",
              "    mem->mc_prev = `0.0`;", "    mem->inv_det_prev = `0.0`;",
              "    mem->inv_b_prev = `0.0`;", "    mem->count = 0u;", "}", ""]  # fmt: skip
    return "\n".join(lines)


def _step(cfg: Config, mc: str) -> str:
    obs, dsc, ndo = cfg.observer, cfg.kind == k.KIND_DSC, cfg.ndo
    trig = obs or dsc
    L = ["void @P@step(const @P@mem *in, @P@mem *out, const real y[5], real torque[2],",
         "@step_indent@real signals[@U@N_SIGNALS])",
         "{",
         "    /* everything is read from *in before *out is written: they may be the same"
         " struct */",
         "    real ur, ul;",
         "    int i;"]  # fmt: skip
    tau_kept = cfg.ndo and not dsc  # the compensation (23) alone needs tau_d^ itself
    if trig:
        L += ["    real s, c, mc, det, bb, ms, ks, ksc, ald2, n1, n2, n3;"]
    if obs:
        L += ["    real z[3];", "    real p1, p2, p3, wn1, wn2, wn3, r_db;"]
    if tau_kept:
        L += ["    real tau1, tau2, tau3;"]
    if dsc:
        L += ["    real dx4, x4_bar, S21, uh, vh;",
              "    const real x4d = in->x4d;", "    const real x5d = in->x5d;"]  # fmt: skip
    if dsc or ndo:
        L += ["    real h;"]
    L += [""]
    if trig:
        L += ["    sincos_(y[0], &s, &c); /* the step's only sine and cosine */",
              f"    mc = {mc}; /* Mc12 (19), + m12c (docs/rotor.md) */",
              "    det = M11M22_HAT - mc * mc; /* det M, psi-theta block */",
              "    ms = M12_HAT * s;",
              "    ks = IBL_HAT * s;",
              "    bb = M33_HAT + ks * s; /* B = m33^ + Ibl^ sin^2 */",
              "    ksc = ks * c;",
              "    /* N^(q, q') of (4), nominal, flat ground (mwip.plant._kernels.bias); the next",
              "     * step's observer update reuses it */",
              "    ald2 = y[4] * y[4];",
              "    n1 = -(ms * (y[1] * y[1] + ald2));",
              "    n2 = -(ksc * ald2 + GB_HAT * s);",
              "    n3 = y[4] * ((ksc + ksc) * y[1] + ms * y[2]);"]  # fmt: skip
    if obs:
        L += ["    p1 = XINV1 * y[2]; /* p(q') = X^-1 q' (12) */",
              "    p2 = XINV2 * y[1];",
              "    p3 = XINV3 * y[4];",
              "    z[0] = in->z[0];",
              "    z[1] = in->z[1];",
              "    z[2] = in->z[2];",
              "    if (in->count > 0u) {",
              "        ndo_update(in, z); /* (11)-(12) over the interval that just ended */",
              "    }",
              "    wn1 = n1 - p1; /* N^ - p(q'): N^ - tau_d^ = wn - z (11); the next update's w */",
              "    wn2 = n2 - p2;",
              "    wn3 = n3 - p3;",
              "    r_db = `1.0` / (det * bb); /* 1/det M = B r_db, 1/B = det M r_db */",
              ]  # fmt: skip
    if tau_kept:
        L += ["    tau1 = z[0] + p1; /* (11): tau_d^ = z + p(q') */",
              "    tau2 = z[1] + p2;",
              "    tau3 = z[2] + p3;"]  # fmt: skip
    if dsc or ndo:
        L += ["    h = `0.5` / (M22_HAT + mc); /* 1/(2 (m22^ + Mc12)) of (33), (23) */"]
    if dsc:
        t1, t2, t3 = ("wn1 - z[0]", "wn2 - z[1]", "wn3 - z[2]") if ndo else ("n1", "n2", "n3")
        what = "u_A/2 + u_d's common part (33), (23)" if ndo else "u_A/2 (33)"
        what_b = "u_B/2 - r tau3/(2 b) (34), (23)" if ndo else "u_B/2 (34)"
        L += ["    /* u_DSC (32)-(34), filters (27) */",
              "    dx4 = dsc_dx4(y, mc); /* (26) */",
              "    x4_bar = y[2] + dx4;",
              "    S21 = y[2] - x4d; /* (29) */",
              "    /* x4d' - k21 S21 = (x4_bar - x4)/T11 + (1/T11 - k21) S21 (27), (33) */",
              f"    uh = h * (M22_HAT * ({t1}) - mc * ({t2})",
              f"              + det * (INV_T11 * dx4 + INV_T11_K21 * S21)); /* {what} */",
              "    /* x5d' - k22 S22 = (x5_bar - x5d)/T12 - k22 (x5 - x5d),",
              "     * x5_bar = -k12 S12 (26) */",
              f"    vh = HALF_R_OVER_B * ({t3} + bb * (NEG_K12_INV_T12 * y[3] + NEG_K22 * y[4]",
              "                                           + NEG_INV_T12_K22 * x5d));"
              f" /* {what_b} */",
              "    ur = uh + vh; /* (22), (32) */",
              "    ul = uh - vh;"]  # fmt: skip
    elif cfg.kind == k.KIND_LINEAR:
        L += ["    ur = `0.0`; /* u = K y */", "    ul = `0.0`;",
              "    for (i = 0; i < 5; ++i) {",
              "        ur += K_LINEAR[0][i] * y[i];",
              "        ul += K_LINEAR[1][i] * y[i];", "    }"]  # fmt: skip
    else:
        L += ["    ur = `0.0`; /* zero-torque controller (open loop) */", "    ul = `0.0`;"]
    if ndo and not dsc:
        L += ["    {",
              "        /* NDO compensation u_d (23), added to the control (22) */",
              "        const real common = h * (mc * tau2 - M22_HAT * tau1);",
              "        ur += common - HALF_R_OVER_B * tau3;",
              "        ul += common + HALF_R_OVER_B * tau3;",
              "    }"]  # fmt: skip
    L += [_signals_block(cfg, tau_kept).rstrip("\n")]
    L += ["    ur = clip_(ur);", "    ul = clip_(ul);"]
    if obs:
        L += [f"    out->z[{j}] = z[{j}];" for j in range(3)]
    else:
        L += [f"    out->z[{j}] = `0.0`;" for j in range(3)]
    if dsc:
        L += ["    /* (27), exact for a held input */",
              "    out->x4d = x4_bar + (x4d - x4_bar) * FILTER_A4;",
              "    /* x5_bar + (x5d - x5_bar) A5 */",
              "    out->x5d = FILTER_A5 * x5d + FILTER_B5 * y[3];"]  # fmt: skip
    else:
        L += ["    out->x4d = `0.0`;", "    out->x5d = `0.0`;"]
    if obs:
        L += ["    out->w_prev[0] = wn1; /* for the next observer update */",
              "    out->w_prev[1] = wn2;",
              "    out->w_prev[2] = wn3;",
              "    out->mc_prev = mc;",
              "    out->inv_det_prev = bb * r_db;",
              "    out->inv_b_prev = det * r_db;"]  # fmt: skip
    else:
        L += ["    for (i = 0; i < 3; ++i) {", "        out->w_prev[i] = `0.0`;", "    }",
              "    out->mc_prev = `0.0`;", "    out->inv_det_prev = `0.0`;",
              "    out->inv_b_prev = `0.0`;"]  # fmt: skip
    L += ["    for (i = 0; i < 5; ++i) {",
          "        out->prev_y[i] = y[i];",
          "    }",
          "    out->count = (in->count < UINT32_MAX) ? in->count + 1u : in->count;",
          "    /* until the application reports the applied torque, assume the command was"
          " applied */",
          "    out->u_r_applied = ur;",
          "    out->u_l_applied = ul;",
          "    torque[0] = ur;",
          "    torque[1] = ul;",
          "}",
          "",
          "void @P@applied(@P@mem *mem, real u_r, real u_l)",
          "{",
          "    mem->u_r_applied = u_r;",
          "    mem->u_l_applied = u_l;",
          "}",
          ""]  # fmt: skip
    return "\n".join(L)


def _ndo_text(cfg: Config, series: NdoSeries, precision: str) -> str:
    xi1, xi2, _ = cfg.x_inv
    scale = _ndo_scale(cfg)
    shared = scale != cfg.Ts
    if shared:
        offdiag = "    const real e12 = ey * m->mc_prev; /* both off-diagonal entries */\n"
        e12 = e21 = "e12"
        ey_what = "y g Ts xi1 (xi1 = xi2)"
    else:
        offdiag = "    const real emc = ey * m->mc_prev;\n"
        e12, e21 = "XINV1 * emc", "XINV2 * emc"
        ey_what = "y g Ts"
    subs = {
        "poly_x": _horner(series.x_mono, "g", precision),
        "poly_y": _horner(np.asarray(series.y_mono) * scale, "g", precision),
        "poly_33": _horner(series.e33_mono, "m->inv_b_prev", precision),
        "conv": f"{series.conversion_error:.1e}",
        "degx": str(len(series.x_coef) - 1), "degy": str(len(series.y_coef) - 1),
        "bound2": f"{series.bound_2x2:.1e}", "rho": f"{series.rho:.3g}",
        "deg3": str(series.e33_degree), "bound3": f"{series.bound_33:.1e}",
        "rho3": f"{series.rho33:.3g}", "offdiag": offdiag, "e12": e12, "e21": e21,
        "c11": "E_C11", "c22": "E_C22", "ey_what": ey_what, "P": "@P@",
    }  # fmt: skip
    return re.sub(r"@(\w+)@", lambda m: subs[m.group(1)], _NDO)


def render_fast(controller: CompiledController, name: str, precision: str) -> tuple[str, str]:
    """Render the header and source text of the fast form of ``controller``."""
    cfg = Config(controller)
    series = NdoSeries(cfg, precision) if cfg.observer else None
    dsc = cfg.kind == k.KIND_DSC
    trig = cfg.observer or dsc
    P, U = f"{name}_", f"{name.upper()}_"
    mc = "M12_HAT * c" + (" + M12C_HAT" if cfg.nominal["m12c"] != 0.0 else "")
    subs = {
        "P": P, "U": U,
        "nan": "(double)NAN" if precision == "double" else "NAN",
        "step_indent": " " * len(f"void {name}_step("),
    }  # fmt: skip
    parts = []
    limited = not math.isinf(cfg.limit)
    if precision == "float" and (trig or limited):
        parts.append(_BITS_FLOAT)
    if trig:
        if precision == "double":
            parts.append(_SINCOS_DOUBLE)
        else:
            p1, p2, p3 = _pio2_parts()
            parts.append(
                _SINCOS_FLOAT.replace("@PIO2_1@", literal(p1, precision))
                .replace("@PIO2_2@", literal(p2, precision))
                .replace("@PIO2_3@", literal(p3, precision))
                .replace("@PIO4_BITS@", f"0x{_bits(math.pi / 4, precision):08x}")
                .replace("@COS6_2@", literal(_COS6[0], precision))
                .replace("@COS6_4@", literal(_COS6[1], precision))
                .replace("@COS6_6@", literal(_COS6[2], precision))
                .replace("@sincos_err@", _sincos_error(precision))
            )  # fmt: skip
    if not limited:
        parts.append(_CLIP_NONE)
    elif precision == "double":
        parts.append(_CLIP_DOUBLE)
    else:
        parts.append(_CLIP_FLOAT.replace("@LIMIT_BITS@", f"0x{_bits(cfg.limit, precision):08x}"))
    if series is not None:
        parts.append(_ndo_text(cfg, series, precision))
    if dsc:
        parts.append(_DSC_VIRTUAL)
    parts.append(_reset(cfg, mc))
    parts.append(_step(cfg, mc))
    code = fill("\n".join(parts), subs, precision)

    lines = []
    for cname, value, comment in _constants(cfg, series):
        if re.search(rf"\b{cname}\b", code):
            lines += [
                f"/* {comment} */",
                f"static const real {cname} = {literal(value, precision)};",
            ]
    if cfg.kind == k.KIND_LINEAR and "K_LINEAR" in code:
        lines.append(emit_gain(cfg.gains.reshape(2, 5), precision))

    intro = controller_intro(controller, cfg, name, precision)
    intro = intro.replace(
        " */",
        " *\n * FAST FORM (mwip.codegen.fast): the same algorithm up to rounding, arranged for\n"
        " * a small chip (one sin/cos per step, constants folded, the NDO exponentials as\n"
        " * polynomials with the error bounds stated at ndo_update). */", 1,
    ) if intro.endswith(" */") else intro  # fmt: skip
    source = source_text(
        intro, name, "\n".join(lines), code, "configuration (folded at generation time)"
    )
    extra = [
        ("w_prev[3];", "N^(q, q') - X^-1 q' of the previous sample, N m (fast form)"),
        ("mc_prev;", "Mc12 = m12^ cos(theta) + m12c^ of the previous sample, kg m^2"),
        ("inv_det_prev;", "1/det M(theta) of the previous sample, 1/(kg^2 m^4)"),
        ("inv_b_prev;", "1/(m33^ + Ibl^ sin^2 theta) of the previous sample, 1/(kg m^2)"),
    ]
    return header_text(cfg, name, precision, intro, extra), source

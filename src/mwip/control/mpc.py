"""Constrained linear MPC with the torque limit as a constraint, solved every period.

(docs/controllers/mpc.md.) The model is the ZOH discretisation of the linearised nominal
robot on the LQR state ``x = [theta, psi_dot, theta_dot, alpha_dot]``; the cost is the
designed LQR's (Q = 5 I4, R = 25 I2, sampled exactly, :func:`mwip.control._zoh.zoh_cost`)
over ``N`` periods plus the terminal cost ``x_N' P x_N`` of the LQR's Riccati solution,
so the MPC is the LQR wherever the limit is not active. Condensed to the inputs
``U = [u_0, ..., u_{N-1}]`` (2N values), each period's problem is the box-constrained QP::

    minimise 1/2 U' H U + (F x)' U    subject to  -limit <= U_i <= limit

The compiled solver (:func:`mpc_step`; plain loops, no allocation, so it exports to C):

1. the unconstrained minimiser ``U* = -H^-1 F x`` (precomputed gain); if it satisfies the
   box it is the QP's solution, exactly;
2. otherwise accelerated projected gradient (FISTA, Beck and Teboulle 2009) from the
   last period's solution shifted by one period (or ``clip(U*)``), step ``1 / L`` with
   ``L`` the largest eigenvalue of ``H``, with the gradient restart of O'Donoghue and
   Candes (2015), at most ``max_iterations`` iterations;
3. before that, and after every 10th gradient iteration, an active-set solve: the inputs
   at a bound whose gradient points outward are fixed there, the others solve the
   equality-constrained QP (dense Cholesky), and the result is accepted when it
   satisfies the KKT conditions, which makes it the QP's exact solution (OSQP's
   "polish"); a rejected candidate gives the next active set by the primal-dual
   active-set update (Hintermuller, Ito and Kunisch 2002), up to 10 times before the
   gradient iteration starts. On the protocol's runs the first or second active set is
   the solution.

Every iterate is a projection onto the box, and a polished solution is inside it, so the
torque meets the limit exactly; the memory records the iterations and whether the
solution was certified optimal.
Design rule: ``N = ceil(0.3 / (p_u Ts))`` periods (5 at the reference robot and Ts = 5 ms:
25 ms, the time the upright's unstable mode takes to grow by 35%; the terminal cost
carries the rest),
``max_iterations = 500``; the iteration also stops when no input moves more than
``tolerance = 1e-10`` N m. :func:`solve_reference` solves the
same QP with OSQP (the ``mpc`` extra) for checking.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mwip.control._classic import DIAG2, DIAG4, POSITIVE, WHOLE, ClassicController, unstable_rate
from mwip.control._config import check_sampling_period, check_torque_limit
from mwip.control._zoh import zoh_cost
from mwip.control.lqr import SharedDiagonal, linearize
from mwip.errors import ParameterError
from mwip.plant.params import RobotParams

__all__ = ["design_mpc", "mpc_step", "condensed_qp", "solve_reference", "memory_size",
           "MPC_KEYS", "MPC_SEARCHED"]  # fmt: skip

#: Scenario-file keys of ``[controller.mpc]``.
MPC_KEYS = {"horizon": WHOLE, "Q": DIAG4, "R": DIAG2, "max_iterations": WHOLE,
            "tolerance_Nm": POSITIVE}  # fmt: skip
#: The keys ``mwip tune`` searches: the diagonal of Q and one value of R = r I2 (the
#: wheels are symmetric); the horizon and the solver's iterations are whole numbers and its
#: tolerance is not a design value, so they are kept.
MPC_SEARCHED = ("Q", SharedDiagonal("R"))

# Parameters: limit, n = 2N, max iterations, 1/L, tolerance, polish period, then K_U
# (n x 4), H (n x n), F (n x 4), row-major.
P_LIMIT, P_N, P_ITER, P_INVL, P_TOL, P_POLISH, P_HEAD = 0, 1, 2, 3, 4, 5, 6
# Memory: iterations of the last solve, 1.0 if its solution is certified optimal (KKT),
# the last solution U (n; the warm start), then scratch of n entries each (V, W, f, G,
# free flags, index, right-hand side, candidate) and n x n (Cholesky factor).
M_ITERS, M_OPTIMAL, M_U = 0, 1, 2


def memory_size(n: int) -> int:
    """Entries of the MPC's memory for ``n`` decision variables."""
    return M_U + 9 * n + n * n


@njit(cache=True)
def _gradient(params, m, n, oH, src, f, dst):
    """m[dst:dst+n] = H m[src:src+n] + m[f:f+n]."""
    for i in range(n):
        g = m[f + i]
        r = oH + n * i
        for j in range(n):
            g += params[r + j] * m[src + j]
        m[dst + i] = g


@njit(cache=True)
def _polish(params, m, n, lim, oH):
    """Solve the QP exactly on the active set guessed from ``U``; True if KKT holds.

    Active: an input at a bound whose gradient pushes outward. The free inputs solve
    ``H_FF U_F = -(f_F + H_FA U_A)`` (Cholesky); the candidate is accepted when every
    free input is inside the box and every active one's multiplier has the right sign.
    """
    U = M_U
    f = M_U + 2 * n + n
    G = f + n
    FL = G + n
    IX = FL + n
    RHS = IX + n
    X = RHS + n
    LO = X + n
    _gradient(params, m, n, oH, U, f, G)
    nf = 0
    for i in range(n):
        u = m[U + i]
        active = (u >= lim and m[G + i] <= 0.0) or (u <= -lim and m[G + i] >= 0.0)
        m[FL + i] = 0.0 if active else 1.0
        if not active:
            m[IX + nf] = i
            nf += 1
    for a in range(nf):
        ia = int(m[IX + a])
        rhs = -m[f + ia]
        for j in range(n):
            if m[FL + j] == 0.0:
                rhs -= params[oH + n * ia + j] * m[U + j]
        m[RHS + a] = rhs
        for b in range(a + 1):
            ib = int(m[IX + b])
            v = params[oH + n * ia + ib]
            for c in range(b):
                v -= m[LO + n * a + c] * m[LO + n * b + c]
            if a == b:
                if v <= 0.0:
                    return False
                m[LO + n * a + a] = math.sqrt(v)
            else:
                m[LO + n * a + b] = v / m[LO + n * b + b]
    for a in range(nf):  # L z = rhs
        v = m[RHS + a]
        for c in range(a):
            v -= m[LO + n * a + c] * m[RHS + c]
        m[RHS + a] = v / m[LO + n * a + a]
    for a in range(nf - 1, -1, -1):  # L' x = z
        v = m[RHS + a]
        for c in range(a + 1, nf):
            v -= m[LO + n * c + a] * m[RHS + c]
        m[RHS + a] = v / m[LO + n * a + a]
    for i in range(n):
        m[X + i] = m[U + i]
    inside = True
    for a in range(nf):
        v = m[RHS + a]
        if v > lim or v < -lim:
            inside = False
        m[X + int(m[IX + a])] = v
    _gradient(params, m, n, oH, X, f, G)
    if not inside:
        return False
    for i in range(n):
        if m[FL + i] == 0.0:
            if (m[X + i] >= lim and m[G + i] > 0.0) or (m[X + i] <= -lim and m[G + i] < 0.0):
                return False
    for i in range(n):
        m[U + i] = m[X + i]
    return True


@njit(cache=True)
def _next_guess(params, m, n, lim, inv_l):
    """U = clip(X - G / L) from the polish's candidate X and its gradient G.

    The primal-dual active-set update (Hintermuller, Ito and Kunisch 2002) with c = L:
    free inputs outside the box become active at it, active ones whose multiplier has
    the wrong sign are freed.
    """
    U = M_U
    G = M_U + 4 * n
    X = M_U + 8 * n
    for i in range(n):
        m[U + i] = min(max(m[X + i] - inv_l * m[G + i], -lim), lim)


@njit(cache=True)
def mpc_step(params, mem, y, mem_next):
    """One period: solve the box-constrained QP (module docstring); returns u_0 (N m)."""
    lim = params[P_LIMIT]
    n = int(params[P_N])
    max_iter = int(params[P_ITER])
    inv_l = params[P_INVL]
    tol = params[P_TOL]
    every = int(params[P_POLISH])
    oK = P_HEAD
    oH = oK + 4 * n
    oF = oH + n * n
    x0 = y[0]
    x1 = y[2]
    x2 = y[1]
    x3 = y[4]
    m = mem_next
    U = M_U
    V = M_U + n
    W = V + n
    f = W + n
    warm = mem[M_ITERS] > 0.0  # the last period was constrained: start from its solution
    feasible = True
    for i in range(n):
        r = oK + 4 * i
        u = params[r] * x0 + params[r + 1] * x1 + params[r + 2] * x2 + params[r + 3] * x3
        if u > lim or u < -lim:
            feasible = False
        m[U + i] = u
        r = oF + 4 * i
        m[f + i] = params[r] * x0 + params[r + 1] * x1 + params[r + 2] * x2 + params[r + 3] * x3
    iters = 0
    optimal = feasible
    if not feasible:
        for i in range(n):
            src = M_U + min(i + 2, n - 2 + i % 2)  # the last solution, shifted one period
            start = mem[src] if warm else m[U + i]
            c = min(max(start, -lim), lim)
            m[U + i] = c
            m[V + i] = c
        optimal = _polish(params, m, n, lim, oH)
        while not optimal and iters < every:  # active-set steps first
            iters += 1
            _next_guess(params, m, n, lim, inv_l)
            optimal = _polish(params, m, n, lim, oH)
        if not optimal:  # then the projected gradient, which always converges
            for i in range(n):
                m[U + i] = min(max(m[U + i], -lim), lim)
                m[V + i] = m[U + i]
        t = 1.0
        while not optimal and iters < max_iter:
            iters += 1
            step = 0.0
            dot = 0.0
            for i in range(n):
                g = m[f + i]
                r = oH + n * i
                for j in range(n):
                    g += params[r + j] * m[V + j]
                w = min(max(m[V + i] - inv_l * g, -lim), lim)
                m[W + i] = w
                step = max(step, abs(w - m[U + i]))
                dot += (m[V + i] - w) * (w - m[U + i])
            if dot > 0.0:  # gradient restart: the momentum points uphill
                t = 1.0
            t_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
            beta = (t - 1.0) / t_next
            for i in range(n):
                w = m[W + i]
                m[V + i] = w + beta * (w - m[U + i])
                m[U + i] = w
            t = t_next
            if iters % 10 == 0 or step <= tol:
                optimal = _polish(params, m, n, lim, oH)
                if step <= tol:
                    break
        iters = max(iters, 1)
    m[M_ITERS] = iters if not feasible else 0.0
    m[M_OPTIMAL] = 1.0 if optimal else 0.0
    return min(max(m[U], -lim), lim), min(max(m[U + 1], -lim), lim)


def _condense(Phi, Gam, Qd, Rd, Nd, P, N):
    """H and F of the condensed QP (module docstring) over horizon N."""
    nx, nu = Gam.shape
    Sx = np.zeros(((N + 1) * nx, nx))
    Su = np.zeros(((N + 1) * nx, N * nu))
    Ak = np.eye(nx)
    for kk in range(N + 1):
        Sx[kk * nx : (kk + 1) * nx] = Ak
        Ak = Phi @ Ak
    for kk in range(1, N + 1):
        for j in range(kk):
            Su[kk * nx : (kk + 1) * nx, j * nu : (j + 1) * nu] = (
                np.linalg.matrix_power(Phi, kk - 1 - j) @ Gam
            )
    import scipy.linalg  # here, not at import: ``import mwip`` stays light

    Qbar = scipy.linalg.block_diag(*([Qd] * N + [P]))
    Rbar = scipy.linalg.block_diag(*([Rd] * N))
    Nbar = np.zeros(((N + 1) * nx, N * nu))
    for kk in range(N):
        Nbar[kk * nx : (kk + 1) * nx, kk * nu : (kk + 1) * nu] = Nd
    H = 2.0 * (Su.T @ Qbar @ Su + Su.T @ Nbar + Nbar.T @ Su + Rbar)
    F = 2.0 * (Su.T @ Qbar @ Sx + Nbar.T @ Sx)
    return 0.5 * (H + H.T), F


def design_mpc(nominal: RobotParams | None = None, *, sampling_period: float = 0.005,
               torque_limit: float = 1.5, settings: dict | None = None,
               name: str = "mpc") -> ClassicController:  # fmt: skip
    """Design the constrained MPC on ``nominal`` (module docstring's rule).

    Parameters
    ----------
    nominal : RobotParams, optional
        The design model (default: the reference robot).
    sampling_period : float
        Ts (s).
    torque_limit : float
        The per-wheel limit (N m), the QP's box; must be finite.
    settings : dict, optional
        :data:`MPC_KEYS` values: ``horizon`` (periods), ``Q``, ``R`` (the LQR's weights),
        ``max_iterations``, ``tolerance_Nm``.
    name : str
        The controller's name.

    Returns
    -------
    ClassicController
        Its memory's first entry is the number of solver iterations of the last period
        (0: the unconstrained minimiser was feasible).
    """
    own = dict(settings or {})
    nom = nominal if nominal is not None else RobotParams.reference()
    Ts = check_sampling_period(sampling_period)
    limit = check_torque_limit(torque_limit)
    if not math.isfinite(limit):
        raise ParameterError("mpc: torque_limit = inf; the MPC's constraint needs a finite limit")
    p_u = unstable_rate(nom)
    N = int(own.get("horizon", math.ceil(0.3 / (p_u * Ts) - 1e-9)))
    max_iter = int(own.get("max_iterations", 500))
    tol = float(own.get("tolerance_Nm", 1e-10))
    model = linearize(nom)
    Q = np.array(own["Q"]) if "Q" in own else 5.0 * np.eye(4)
    R = np.array(own["R"]) if "R" in own else 25.0 * np.eye(2)
    Phi, Gam, Qd, Rd, Nd = zoh_cost(model.A, model.B, Q, R, Ts)
    import scipy.linalg  # here, not at import: ``import mwip`` stays light

    P = scipy.linalg.solve_discrete_are(Phi, Gam, Qd, Rd, s=Nd)
    H, F = _condense(Phi, Gam, Qd, Rd, Nd, P, N)
    KU = -np.linalg.solve(H, F)
    L = float(np.max(np.linalg.eigvalsh(H)))
    n = 2 * N
    params = np.concatenate([[limit, n, max_iter, 1.0 / L, tol, 10], KU.ravel(), H.ravel(),
                             F.ravel()])  # fmt: skip
    design = {"horizon": N, "max_iterations": max_iter, "tolerance_Nm": tol,
              "Q": Q.tolist(), "R": R.tolist(),
              "condition_number": float(np.linalg.cond(H))}  # fmt: skip
    return ClassicController(mpc_step, params, memory_size=memory_size(n), sampling_period=Ts,
                             torque_limit=limit, name=name, design=design,
                             memory_names=("iterations", "optimal"))  # fmt: skip


def condensed_qp(controller: ClassicController, y) -> tuple[np.ndarray, np.ndarray, float]:
    """Return ``(H, f, limit)``: the QP the MPC ``controller`` solves at measurement ``y``.

    Parameters
    ----------
    controller : ClassicController
        From :func:`design_mpc`.
    y : array_like (5,)
        The measurement.

    Returns
    -------
    H : ndarray (n, n)
    f : ndarray (n,)
        The linear term ``F x``.
    limit : float
        The box, N m.
    """
    p = controller.params
    n = int(p[P_N])
    oH = P_HEAD + 4 * n
    oF = oH + n * n
    H = p[oH:oF].reshape(n, n)
    F = p[oF : oF + 4 * n].reshape(n, 4)
    yy = np.asarray(y, dtype=np.float64)
    x = np.array([yy[0], yy[2], yy[1], yy[4]])
    return H.copy(), F @ x, float(p[P_LIMIT])


def solve_reference(H, f, limit: float) -> np.ndarray:
    """Solve ``min 1/2 U'HU + f'U, |U_i| <= limit`` with OSQP to high accuracy.

    Parameters
    ----------
    H : ndarray (n, n)
    f : ndarray (n,)
    limit : float
        N m.

    Returns
    -------
    ndarray (n,)
        OSQP's polished solution (needs the ``mpc`` extra: ``pip install 'mwip[mpc]'``).
    """
    try:
        import osqp
        import scipy.sparse as sp
    except ImportError as exc:
        raise ImportError("solve_reference needs OSQP: pip install 'mwip[mpc]'") from exc
    n = len(f)
    solver = osqp.OSQP()
    solver.setup(P=sp.csc_matrix(np.triu(H)), q=np.asarray(f, dtype=np.float64),
                 A=sp.identity(n, format="csc"), l=-limit * np.ones(n), u=limit * np.ones(n),
                 eps_abs=1e-12, eps_rel=1e-12, max_iter=200000, polishing=True,
                 verbose=False)  # fmt: skip
    res = solver.solve(raise_error=False)
    if res.x is None or not np.all(np.isfinite(res.x)):
        raise ParameterError(f"OSQP did not solve the QP: {res.info.status}")
    return np.asarray(res.x, dtype=np.float64)

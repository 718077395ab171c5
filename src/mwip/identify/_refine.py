"""Stage 2 of the fit and its driver: output-error refinement by multiple shooting.

:func:`fit_parameters` runs the whole fit: the per-log preparation and the stage-1
filtered least squares of :mod:`mwip.identify._fit`, the checks of
:mod:`mwip.identify._diagnosis`, then the output-error refinement here (segments of each
log simulated from fitted initial states, Levenberg-Marquardt on the parameters and the
initial states together).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from mwip.errors import LogError, ParameterError
from mwip.identify import _diagnosis as diagnosis
from mwip.identify._fit import (
    BALANCE_CORE,
    CHANNELS,
    FIT_PARAMETERS,
    MAX_RELATIVE_STD,
    OUTLIER_RATIO,
    SEEN_BY,
    SIGMA_FLOOR,
    FitOptions,
    Prepared,
    consistency,
    least_squares,
    ls_rows,
    parameter_names,
    prepare,
)
from mwip.identify._models import simulate_segments

__all__ = ["fit_parameters", "output_error", "segment_rows", "check_same_robot"]


class _Problem:
    """Residuals of all logs for [free parameters / p0, segment initial states].

    Within a log every segment has the same length, so a log's residuals are an array
    (segment, sample, output) and its Jacobian is block-sparse: every segment depends on
    the parameters and on its own initial state only.
    """

    def __init__(self, preps, free, fixed, p0, masses_r2, options):
        self.preps = preps
        self.free = list(free)
        self.fixed = dict(fixed)
        self.p0 = np.array([p0[p] for p in self.free])
        self.masses_r2 = masses_r2
        self.options = options
        self.uses = [np.array([_depends(prep, p, masses_r2) for p in self.free]) for prep in preps]

    def values(self, xp) -> dict[str, float]:
        v = dict(self.fixed)
        v.update(zip(self.free, xp * self.p0, strict=True))
        if self.masses_r2 is not None and "m11" in v:
            v["Iwa"] = 0.5 * (v["m11"] - self.masses_r2)
        return v

    def outputs(self, i, values, X):
        prep = self.preps[i]
        log = prep.log
        h = log.sampling_period / self.options.substeps
        return simulate_segments(
            prep.kind,
            values,
            log.r,
            log.b,
            log.g,
            np.ascontiguousarray(X),
            prep.starts,
            prep.lengths,
            prep.U,
            self.options.substeps,
            h,
        )

    def residual(self, i, values, X) -> np.ndarray:
        """(n_seg, L * n_out) weighted residuals of log i."""
        prep = self.preps[i]
        pred = self.outputs(i, values, X)
        rows = segment_rows(prep)
        res = (pred[rows] - prep.y[rows]) / prep.sigma
        return res.reshape(len(prep.starts), -1)

    def residuals(self, xp, Xs) -> list[np.ndarray]:
        values = self.values(xp)
        return [self.residual(i, values, X) for i, X in enumerate(Xs)]

    def jacobian(self, xp, Xs, res, central: bool = False):
        """Finite differences: (J_p per log (n_seg, m, n_p), J_X per log (n_seg, m, n_x)).

        A parameter is perturbed for the whole log at once; a state index is perturbed in
        every segment at once (segments are independent), so a Jacobian costs n_p + n_x
        simulations of the log (forward differences) or twice that (central).
        """
        n_p = len(self.free)
        rel = 1e-5 if central else 1e-7
        Jp = [np.zeros(r.shape + (n_p,)) for r in res]
        for j in range(n_p):
            step = rel * max(abs(xp[j]), 1e-3)
            xq = xp.copy()
            xq[j] += step
            hi = self.values(xq)
            xq[j] -= 2 * step if central else step
            lo = self.values(xq)
            for i, X in enumerate(Xs):
                if self.uses[i][j]:
                    base = self.residual(i, lo, X) if central else res[i]
                    span = 2 * step if central else step
                    Jp[i][..., j] = (self.residual(i, hi, X) - base) / span
        values = self.values(xp)
        JX = []
        for i, X in enumerate(Xs):
            J = np.zeros(res[i].shape + (X.shape[1],))
            for c in range(X.shape[1]):
                step = rel * np.maximum(np.abs(X[:, c]), 1e-2)
                Xq = X.copy()
                Xq[:, c] += step
                up = self.residual(i, values, Xq)
                if central:
                    Xq[:, c] -= 2 * step
                    J[..., c] = (up - self.residual(i, values, Xq)) / (2 * step[:, None])
                else:
                    J[..., c] = (up - res[i]) / step[:, None]
            JX.append(J)
        return Jp, JX


def segment_rows(prep: Prepared) -> np.ndarray:
    """Return the sample indices the segments of ``prep`` cover, in order."""
    return np.concatenate(
        [np.arange(s, s + n) for s, n in zip(prep.starts, prep.lengths, strict=True)]
    )


def _depends(prep: Prepared, p: str, masses_r2) -> bool:
    if prep.kind == "spin" and p == "m11":
        return masses_r2 is not None
    return p in SEEN_BY[prep.kind]


def _reduced_step(Jp, JX, res, lam, *, back: bool = True):
    """One damped Gauss-Newton step with the segment states eliminated.

    Per segment, the state columns are factored by QR (with the Marquardt rows
    ``sqrt(lam) diag|J_X|`` appended) and the parameter columns and residuals projected
    onto their orthogonal complement: the reduced problem in the parameters is solved by
    least squares, then each segment's state step follows by back-substitution. This is
    the Schur complement done with orthogonal transformations: forming J^T J instead
    squares the condition number, and with precise encoders (small sigma) the reduced
    information is lost to cancellation.

    Returns (dp, dXs, per-log information matrices J_p_perp^T J_p_perp).
    """
    n_p = Jp[0].shape[-1]
    rows_p, rows_r, saved, infos = [], [], [], []
    for jp, jx, r in zip(Jp, JX, res, strict=True):
        n_seg, m, n_x = jx.shape
        scale = np.sqrt(np.einsum("smi,smi->si", jx, jx))
        # A segment whose simulation left the valid range has zero columns: keep R
        # invertible there (its step is then zero and it ends up an outlier).
        scale = np.maximum(scale, 1e-8 * scale.max(axis=1, keepdims=True) + 1e-300)
        damp = math.sqrt(max(lam, 1e-20)) * scale[:, :, None] * np.eye(n_x)
        aug = np.concatenate([jx, damp], axis=1)
        Q, R = np.linalg.qr(aug)
        jp_aug = np.concatenate([jp, np.zeros((n_seg, n_x, n_p))], axis=1)
        r_aug = np.concatenate([r, np.zeros((n_seg, n_x))], axis=1)
        jp_perp = jp_aug - Q @ np.einsum("smi,smj->sij", Q, jp_aug)
        r_perp = r_aug - np.einsum("smi,si->sm", Q, np.einsum("smi,sm->si", Q, r_aug))
        rows_p.append(jp_perp.reshape(n_seg * (m + n_x), n_p))
        rows_r.append(r_perp.reshape(-1))
        saved.append((Q, R, jp_aug, r_aug))
        infos.append(rows_p[-1].T @ rows_p[-1])
    A = np.concatenate(rows_p)
    b = np.concatenate(rows_r)
    if n_p:
        colscale = np.sqrt(np.sum(A * A, axis=0)) + 1e-300
        A_d = np.concatenate([A, math.sqrt(lam) * np.diag(colscale)])
        b_d = np.concatenate([b, np.zeros(n_p)])
        dp = -np.linalg.lstsq(A_d / colscale, b_d, rcond=None)[0] / colscale
    else:
        dp = np.zeros(0)
    dXs = []
    for Q, R, jp_aug, r_aug in saved if back else ():
        rhs = np.einsum("smi,sm->si", Q, r_aug + jp_aug @ dp)
        dXs.append(-np.linalg.solve(R, rhs[..., None])[..., 0])
    return dp, dXs, infos


def _levenberg_marquardt(problem, xp, Xs, *, max_iter=60, tol=1e-10, central=False):
    """Levenberg-Marquardt on the multiple-shooting problem, states eliminated per step."""
    res = problem.residuals(xp, Xs)
    cost = 0.5 * sum(float(np.sum(r * r)) for r in res)
    lam = 1e-3
    n_sims = 1
    for _ in range(max_iter):
        Jp, JX = problem.jacobian(xp, Xs, res, central)
        n_sims += (len(xp) + Xs[0].shape[1]) * (2 if central else 1)
        improved = False
        for _ in range(12):
            dp, dXs, _ = _reduced_step(Jp, JX, res, lam)
            xp_new = xp + dp
            Xs_new = [X + dX for X, dX in zip(Xs, dXs, strict=True)]
            res_new = problem.residuals(xp_new, Xs_new)
            n_sims += 1
            cost_new = 0.5 * sum(float(np.sum(r * r)) for r in res_new)
            if np.isfinite(cost_new) and cost_new < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        drop = (cost - cost_new) / max(cost, 1e-300)
        absolute = cost - cost_new
        xp, Xs, res, cost = xp_new, Xs_new, res_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        # Converged when the cost no longer moves: by less than 1e-4 (in units of the
        # weighted chi^2 / 2, i.e. parameter moves far below one standard error) or by a
        # relative tol (noise-free logs, where the cost itself goes to zero).
        if absolute < 1e-4 or drop < tol:
            break
    return xp, Xs, res, cost, n_sims


def _drop_outliers(preps, res, Xs, q: int) -> bool:
    """Leave out segments the model cannot follow from any initial state (in place).

    ``res`` and ``Xs`` are those of a level whose segments are the logs' cut into ``q``;
    a full segment goes when one of its parts is an outlier.
    """
    any_dropped = False
    for i, (prep, r) in enumerate(zip(preps, res, strict=True)):
        part_cost = np.mean(r * r, axis=1)
        limit = OUTLIER_RATIO * max(float(np.median(part_cost)), 1.0)
        bad = part_cost.reshape(-1, q).max(axis=1) > limit
        if bad.any() and not bad.all():
            t0 = prep.log.time[0]
            prep.dropped += [float(prep.log.time[s] - t0) for s in prep.starts[bad]]
            prep.starts = prep.starts[~bad]
            prep.lengths = prep.lengths[~bad]
            prep.x0 = prep.x0[~bad]
            Xs[i] = Xs[i][~np.repeat(bad, q)]
            any_dropped = True
    return any_dropped


def _reweight(preps, res) -> bool:
    """Scale each channel's noise level by its residual RMS; True if one moved by > 5%.

    Outlier segments are already left out.
    """
    changed = False
    for prep, r in zip(preps, res, strict=True):
        factor = np.sqrt(np.mean(r.reshape(-1, len(prep.sigma)) ** 2, axis=0))
        new = np.maximum(prep.sigma * factor, SIGMA_FLOOR[prep.kind])
        changed |= bool(np.any(np.abs(new / prep.sigma - 1.0) > 0.05))
        prep.sigma = new
    return changed


def _subdivided(prep: Prepared, q: int) -> Prepared:
    """``prep`` with every segment cut into ``q`` equal parts (states from smoothing)."""
    from dataclasses import replace

    m = int(prep.lengths[0]) // q
    starts = (prep.starts[:, None] + m * np.arange(q)[None, :]).ravel()
    return replace(
        prep,
        starts=starts,
        lengths=np.full(starts.size, m, dtype=np.int64),
        x0=np.ascontiguousarray(prep.smooth["x_all"][starts]),
    )


def output_error(preps, free, fixed, p0, masses_r2, options):
    """Fit by multiple-shooting output error, with continuation in the segment length.

    Quarter segments first (nearly linear even for the unstable upright robot, so
    Gauss-Newton converges from smoothed states), then halves, then full segments, each
    level from the previous one's states. At each level, outlier segments are left out
    and the noise levels re-estimated from the residuals, then the level is refitted.
    """
    xp = np.ones(len(free))
    Xs = [_subdivided(prep, 4).x0.copy() for prep in preps]
    n_sims = 0
    for q in (4, 2, 1):
        if q < 4:
            Xs = [X[::2] for X in Xs]
        final = q == 1
        for _ in range(4):
            level = [_subdivided(prep, q) for prep in preps]
            problem = _Problem(level, free, fixed, p0, masses_r2, options)
            xp, Xs, res, cost, n = _levenberg_marquardt(
                problem, xp, Xs, max_iter=60 if final else 15, tol=1e-10 if final else 1e-6
            )
            n_sims += n
            dropped = _drop_outliers(preps, res, Xs, q)
            changed = _reweight(preps, problem.residuals(xp, Xs) if dropped else res)
            if not (dropped or changed):
                break
    level = [_subdivided(prep, 1) for prep in preps]
    problem = _Problem(level, free, fixed, p0, masses_r2, options)
    res = problem.residuals(xp, Xs)
    cost = 0.5 * sum(float(np.sum(r * r)) for r in res)
    Jp, JX = problem.jacobian(xp, Xs, res, central=True)
    _, _, infos = _reduced_step(Jp, JX, res, 0.0, back=False)
    n_res = sum(r.size for r in res)
    n_vars = len(xp) + sum(X.size for X in Xs)
    return problem, xp, Xs, cost, infos, n_sims, n_res - n_vars


def fit_parameters(logs, options: FitOptions):
    """Run both stages on prepared logs; returns a dict the result object is built from.

    ``checks`` in it lists the fit's checks of itself (:mod:`mwip.identify._diagnosis`):
    the consistency of each balance log with the equations of motion, that a balance log
    determines the inertias, that the numerics succeeded, and each channel's residual
    against the log's noise level. A failed one makes the result not usable; the
    estimates are then those of the stage that got furthest.
    """
    t0 = time.perf_counter()
    check_same_robot(logs)
    preps = [prepare(log, options) for log in logs]
    masses = [(lg.mb, lg.mw) for lg in logs if lg.mb is not None and lg.mw is not None]
    masses_r2 = (masses[0][0] + 2 * masses[0][1]) * logs[0].r ** 2 if masses else None
    seen = set()
    for prep in preps:
        seen |= set(prep.seen)
    if masses_r2 is not None and "Iwa" in seen:
        seen.discard("Iwa")
        seen.add("m11")
    free = [p for p in FIT_PARAMETERS if p in seen]
    reasons: dict[str, str] = {}
    for prep in preps:
        for p, why in prep.unseen_reason.items():
            if p not in seen:
                reasons[p] = why
    out: dict[str, Any] = {
        "preps": preps,
        "free": [],
        "reasons": reasons,
        "ls_values": {},
        "ls_std": {},
        "ls_free_values": {},
        "ls_free_std": {},
        "fixed": {},
        "masses_r2": masses_r2,
        "checks": [],
    }
    checks: list[diagnosis.Check] = out["checks"]
    try:
        checks += [consistency(prep, options) for prep in preps if prep.kind == "balance"]
        blocks = [ls_rows(prep, options, masses_r2) for prep in preps]
        ls_values, ls_std = least_squares(blocks, free)
        weak = [
            p
            for p in free
            if not (ls_values[p] > 0 and ls_std[p] < MAX_RELATIVE_STD * ls_values[p])
        ]
        for p in weak:
            reasons[p] = (
                f"not identifiable from these logs: least squares gives "
                f"{ls_values[p]:.3g} +- {1.96 * ls_std[p]:.2g} (95%)"
            )
        free = [p for p in free if p not in weak]
        if free:
            ls_values_free, ls_std_free = least_squares(blocks, free)
        else:
            ls_values_free, ls_std_free = {}, {}
    except np.linalg.LinAlgError as exc:
        checks.append(_numerical_check(exc, "the least squares"))
        return _without_refinement(out, {p: math.nan for p in free}, {}, t0)
    fixed = {p: None for p in FIT_PARAMETERS if p not in free}
    placeholders, no_robot = _placeholders(ls_values_free, fixed, logs[0], masses_r2)
    out.update(
        free=free,
        ls_values=ls_values,
        ls_std=ls_std,
        ls_free_values=ls_values_free,
        ls_free_std=ls_std_free,
        fixed=placeholders,
    )
    unseen = _balance_unseen(preps, free, ls_values, ls_std)
    if unseen is not None:  # no robot to simulate the balance log with
        checks.append(unseen)
    elif no_robot and any(p.kind == "balance" for p in preps):
        # The balance model needs every base parameter, and the estimates make no robot
        # to take the placeholders from: the measured values contradict the log.
        text = f"the estimates make no rigid body: {no_robot}"
        finding = diagnosis.Finding("not_rigid_body", "fit", text)
        checks.append(diagnosis.Check("rigid body", text, "a rigid body", finding))
    failed = any(not c.passed for c in checks)  # the output error would refine nonsense
    if not options.refine or not free or failed:
        return _without_refinement(out, {**placeholders, **ls_values_free}, ls_std_free, t0)
    t_ls = time.perf_counter() - t0
    try:
        problem, xp, Xs, cost, per_log, n_eval, dof = output_error(
            preps, free, placeholders, ls_values_free, masses_r2, options
        )
        info = sum(per_log)
        s2 = 2.0 * cost / max(dof, 1)
        cov_scaled = np.linalg.pinv(info) * s2
    except np.linalg.LinAlgError as exc:
        checks.append(_numerical_check(exc, "the output-error fit"))
        return _without_refinement(out, {**placeholders, **ls_values_free}, ls_std_free, t0)
    values = problem.values(xp)
    std = {p: float(math.sqrt(abs(cov_scaled[j, j])) * problem.p0[j]) for j, p in enumerate(free)}
    total = np.diag(info)
    shares = {
        p: [float(pl[j, j] / total[j]) if total[j] > 0 else 0.0 for pl in per_log]
        for j, p in enumerate(free)
    }
    bad = [p for p in free if not (math.isfinite(values[p]) and math.isfinite(std[p]))]
    if bad or not np.all(np.isfinite(info)):
        checks.append(
            _numerical_check(None, f"the output-error fit (not finite: {', '.join(bad)})")
        )
    for prep in preps:
        channels = CHANNELS[prep.kind]
        checks += diagnosis.residual_checks(
            f"log {prep.log.name!r}", channels, prep.noise, prep.sigma
        )
    out.update(
        values=values,
        std=std,
        shares=shares,
        problem=problem,
        states=Xs,
        information=info,
        cov_scaled=cov_scaled,
        s2=s2,
        n_eval=n_eval,
        time_ls=t_ls,
        time_oe=time.perf_counter() - t0 - t_ls,
        cost=float(cost),
    )
    return out


def _without_refinement(out: dict, values: dict, std: dict, t0: float) -> dict:
    """``out`` finished with the least-squares ``values`` (no output-error stage)."""
    out.update(
        values=values,
        std=std,
        shares={},
        problem=None,
        time_ls=time.perf_counter() - t0,
        time_oe=0.0,
        n_eval=0,
        cost=math.nan,
    )
    return out


def _numerical_check(exc: Exception | None, stage: str) -> diagnosis.Check:
    what = f"{stage} failed numerically" + (f" ({exc})" if exc is not None else "")
    finding = diagnosis.Finding("numerical", "fit", what)
    return diagnosis.Check("numerics", what, "finite estimates", finding)


def _balance_unseen(preps, free, ls_values, ls_std) -> diagnosis.Check | None:
    """Check that a balance log determines m11, m12 / Gb and m22.

    The balance model cannot be simulated without them (no robot to take placeholders
    from). Whether the log moved enough tells too little excitation from a log that does
    not follow the model.
    """
    balance = [p for p in preps if p.kind == "balance"]
    missing = [p for p in BALANCE_CORE if p not in free]
    if not balance or not missing:
        return None
    snr = max(float(np.std(p.log.tilt) / p.noise[0]) for p in balance)
    tilt = max(float(np.std(p.log.tilt)) for p in balance)
    ls = ", ".join(
        f"{'mb l' if p == 'mbl' else p} = {ls_values[p]:.3g} +- {1.96 * ls_std[p]:.2g}"
        for p in missing
    )
    seen = (
        f"the balance log does not determine {', '.join(parameter_names(missing))} (least squares: "
        f"{ls}, 95%); its tilt moves {snr:.3g} times its noise, {math.degrees(tilt):.3g} deg "
        f"RMS (the excitation of docs/identification.md: about 12 times, 1.5 deg)"
    )
    symptom = "balance_unseen" if snr < diagnosis.EXCITED_TILT else "balance_mismatch"
    finding = diagnosis.Finding(symptom, "fit", seen)
    return diagnosis.Check("balance log determines m11, m12, m22, Gb", seen, "determined", finding)


def check_same_robot(logs) -> None:
    """Check that logs fitted (or validated) together declare one robot.

    They must declare the same r, b, g, and the same masses where given.
    """
    if not logs:
        raise ParameterError("fit needs at least one log")
    first = logs[0]
    for log in logs[1:]:
        for key in ("r", "b", "g", "mb", "mw"):
            a, b = getattr(first, key), getattr(log, key)
            if a is not None and b is not None and not math.isclose(a, b, rel_tol=1e-9):
                raise LogError(
                    f"logs {first.name!r} and {log.name!r} disagree on [measured] {key}: "
                    f"{a!r} vs {b!r}; logs fitted together must come from one robot"
                )


def _placeholders(values, fixed, log, masses_r2) -> tuple[dict[str, float], str]:
    """Return values for the parameters the logs cannot see, from an assumed realisation.

    The realisation is :func:`mwip.identify.realize`'s; the values are marked as
    placeholders in the report. Returns them and, when no robot could be realised (NaN
    placeholders), why not.
    """
    from mwip.identify._realize import realize

    known = {p: v for p, v in values.items()}
    if not fixed:
        return {}, ""
    try:
        robot, _ = realize(known, r=log.r, b=log.b, g=log.g, mb=log.mb, mw=log.mw)
    except ParameterError as exc:  # no robot to take them from
        return {p: math.nan for p in fixed}, str(exc)
    full = {
        "m11": robot.m11,
        "mbl": robot.mb * robot.l,
        "m22": robot.m22,
        "m33": robot.m33,
        "Ibl": robot.Ibl,
        "Dw": robot.Dw,
        "Db": robot.Db,
        "Iwa": robot.Iwa,
    }
    return {p: float(full[p]) for p in fixed}, ""

"""Tuning a controller's gains over a Monte Carlo population (``mwip tune``).

The search runs :func:`scipy.optimize.minimize` (Nelder-Mead, deterministic) over the
logarithms of the DSC/DSCNDO gains ``k11, k12, k21, k22`` (1/s), ``T11, T12`` (s) and, for
DSCNDO, the scalar of ``X^-1 = x I3``, so every candidate is positive. Each candidate is
run on every robot of a TRAINING population (:func:`mwip.studies.montecarlo.run`: ``n`` robots
drawn with seed ``seed``, the same robots for every candidate), and scored by the stated
objective

    J = w_tilt * mean RMS tilt (deg) + w_drift * mean distance (m)
        + w_torque * mean RMS torque (N m)

over the population. **Falls are a hard constraint**: a candidate with any run that falls
or diverges is infeasible, whatever its mean; the optimiser sees ``PENALTY`` plus the number
of failed runs less the mean fraction of the run survived (so it is pushed towards fewer
and later failures), and such a candidate can never be
reported as the best (:func:`best_evaluation`). If no candidate is fall-free, the result
says so and reports no best.

The result is then checked on a HELD-OUT population (``n_holdout`` robots drawn with seed
``seed + 1``, none of them seen by the search): the objective and the failures of the best
gains against the paper's (``k = 35 1/s``, ``T = 0.015 s``, ``X^-1 = 0.0345``).

With ``out`` every evaluation is appended to ``evaluations.jsonl`` as it finishes; with
``resume`` those are read back and reused, so an interrupted search replays (the optimiser
is deterministic) to where it stopped without simulating again, then continues. Resuming
follows the rule of every resumable study (:mod:`mwip.studies._resume`): the arguments
must equal ``tune.json``'s, each differing one named, except the budget ``max_evals``,
which may grow (the search goes on from where the smaller budget stopped it: the first
evaluations of a larger budget are those of the smaller one) but not shrink. The folder
holds an ``INCOMPLETE`` file from before ``tune.json`` is rewritten until
``summary.txt``, ``best.toml`` and ``tune.json`` hold the result of its arguments; the
protocol is written beside them as ``protocol.toml``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mwip._files import mark_complete, mark_incomplete, write_file
from mwip._validate import real_number, whole_number
from mwip.control import DSC, DSCNDO, PAPER_X_INV, DSCGains
from mwip.control.gains import ControllerGains, DSCSettings
from mwip.errors import ParameterError
from mwip.sim.protocol import Protocol, paper_protocol
from mwip.studies._resume import check_continues, holds_a_study
from mwip.studies.montecarlo.draws import DRAW_RANGES, PAYLOAD_HEIGHT, PAYLOAD_MASS
from mwip.studies.montecarlo.spec import ADDED_KEYS

__all__ = ["Objective", "TuneSpec", "TuneResult", "Evaluation", "tune", "best_evaluation",
           "stored_arguments", "PENALTY", "TUNABLE_CONTROLLERS", "RESUME_OPTIONS"]  # fmt: skip

PENALTY = 1.0e6
TUNABLE_CONTROLLERS = ("dsc", "dscndo")
_NAMES = ("k11", "k12", "k21", "k22", "T11", "T12")
#: The ``mwip tune`` option of each key of ``tune.json``'s arguments, named when a resume
#: is refused.
RESUME_OPTIONS = {"controller": "--controller", "objective": "--objective", "n": "--n",
                  "n_holdout": "--holdout", "seed": "--seed", "protocol": "--scenario",
                  "gains": "--scenario", "start": "--start", "max_evals": "--evals",
                  "design_limits": "--design-limits",
                  **{r.key: r.option for r in DRAW_RANGES}}  # fmt: skip


@dataclass(frozen=True)
class Objective:
    """Weights of the objective (see the module docstring); at least one > 0."""

    tilt: float = 1.0  # per deg of mean RMS tilt
    drift: float = 0.0  # per m of mean distance travelled
    torque: float = 0.0  # per N m of mean RMS torque

    def __post_init__(self) -> None:
        for name in ("tilt", "drift", "torque"):
            object.__setattr__(self, name, real_number("objective", name, getattr(self, name),
                                                       lo=0.0))  # fmt: skip
        if self.tilt == self.drift == self.torque == 0.0:
            raise ParameterError("objective: give at least one weight > 0 (tilt, drift, torque)")

    @classmethod
    def parse(cls, text: str) -> Objective:
        """Read the weights from ``"tilt=1,drift=0.5,torque=0"`` (missing weights 0).

        Parameters
        ----------
        text : str
            Comma-separated ``tilt=W``, ``drift=W`` and ``torque=W`` terms (``--objective``).

        Returns
        -------
        Objective
            The weights, checked (a bad term raises :class:`~mwip.errors.ParameterError`).
        """
        values = {}
        for part in filter(None, (p.strip() for p in str(text).split(","))):
            key, _, value = part.partition("=")
            if key not in ("tilt", "drift", "torque") or not value:
                raise ParameterError(
                    f"--objective {text!r}: each term must be tilt=W, drift=W or torque=W"
                )
            try:
                values[key] = float(value)
            except ValueError:
                raise ParameterError(f"--objective {text!r}: {value!r} is not a number") from None
        return cls(**{"tilt": 0.0, "drift": 0.0, "torque": 0.0, **values})

    def text(self) -> str:
        """Return the objective as a formula in words, with the fall constraint."""
        terms = [f"{w:g} x mean RMS tilt (deg)" if n == "tilt" else
                 f"{w:g} x mean distance (m)" if n == "drift" else
                 f"{w:g} x mean RMS torque (N m)"
                 for n, w in (("tilt", self.tilt), ("drift", self.drift),
                              ("torque", self.torque)) if w > 0]  # fmt: skip
        return "J = " + " + ".join(terms) + "; any fall makes a candidate infeasible"


@dataclass(frozen=True)
class Evaluation:
    """One candidate on a population: its settings, objective and failed runs."""

    settings: dict  # scenario-file keys (mwip.control.gains)
    J: float  # the objective (nan if any run failed)
    failed: int  # runs that fell or diverged
    runs: int
    metrics: dict = field(default_factory=dict)  # mean rms_tilt_deg, distance_m, rms_torque_Nm

    @property
    def feasible(self) -> bool:
        """Whether no run failed and J is finite: only such a candidate can be the best."""
        return self.failed == 0 and math.isfinite(self.J)

    @property
    def score(self) -> float:
        """What the optimiser minimises: J, or when infeasible a penalty.

        The penalty is PENALTY + failures - the mean fraction of the run survived (so
        fewer and later falls rank better).
        """
        if self.feasible:
            return self.J
        return PENALTY + self.failed - self.metrics.get("survived_frac", 0.0)


def best_evaluation(evaluations) -> Evaluation | None:
    """Return the fall-free evaluation of lowest J (ties: the first).

    An evaluation with any failed run is never the best, whatever its mean.

    Parameters
    ----------
    evaluations : iterable of Evaluation
        The candidates, in the order they were evaluated.

    Returns
    -------
    Evaluation or None
        The best; None if none is fall-free.
    """
    feasible = [e for e in evaluations if e.feasible]
    return min(feasible, key=lambda e: e.J) if feasible else None


@dataclass(frozen=True)
class TuneResult:
    """What :func:`tune` found, and how it does on the held-out population.

    Parameters
    ----------
    controller : {"dsc", "dscndo"}
        The controller tuned.
    objective : Objective
        The weights of J.
    start : Evaluation
        The starting gains on the training population.
    best : Evaluation or None
        The best fall-free candidate (:func:`best_evaluation`); None: none was found.
    evaluations : int
        Candidates evaluated.
    holdout_best : Evaluation or None
        The best gains on the held-out population (None without a best).
    holdout_paper : Evaluation
        The paper's gains on the held-out population.
    holdout_runs : int
        Robots of the held-out population.
    """

    controller: str
    objective: Objective
    start: Evaluation
    best: Evaluation | None  # None: no fall-free candidate found
    evaluations: int
    holdout_best: Evaluation | None
    holdout_paper: Evaluation
    holdout_runs: int

    @property
    def improvement(self) -> float:
        """Relative held-out improvement of the best over the paper's gains (J)."""
        if self.holdout_best is None or not self.holdout_best.feasible:
            return math.nan
        if not self.holdout_paper.feasible:
            return math.nan
        return 1.0 - self.holdout_best.J / self.holdout_paper.J

    def gains(self) -> ControllerGains | None:
        """Return the best gains as the tuned controller's settings (None without a best)."""
        if self.best is None:
            return None
        settings: dict[str, Any] = {self.controller: _settings(self.best.settings)}
        return ControllerGains(**settings)

    def to_text(self) -> str:
        """Return the report ``mwip tune`` prints and writes to ``summary.txt``."""
        lines = [f"mwip tune {self.controller}: {self.objective.text()}",
                 f"  start  J = {_j(self.start)} ({self.start.failed}/{self.start.runs} "
                 "training runs failed)"]  # fmt: skip
        if self.best is None:
            lines.append(f"  no fall-free gains in {self.evaluations} evaluations; no best")
        else:
            lines.append(f"  best   J = {_j(self.best)} after {self.evaluations} evaluations: "
                         + ", ".join(f"{k} = {v:.4g}" for k, v in self.best.settings.items()
                                     if not isinstance(v, list)))  # fmt: skip
        hp = self.holdout_paper
        lines.append(f"  held-out ({self.holdout_runs} robots not used by the search): paper's "
                     f"gains J = {_j(hp)} ({hp.failed} failed)")  # fmt: skip
        if self.holdout_best is not None:
            hb = self.holdout_best
            imp = self.improvement
            imp_text = f"{100 * imp:+.1f}% better" if math.isfinite(imp) else "not comparable"
            lines.append(f"  held-out: best gains J = {_j(hb)} ({hb.failed} failed): {imp_text}"
                         " than the paper's")  # fmt: skip
        return "\n".join(lines) + "\n"


def _j(e: Evaluation) -> str:
    return f"{e.J:.4g}" if e.feasible else "infeasible"


def _settings(values: dict) -> DSCSettings:
    from mwip.control.gains import settings_from_dict as parse

    return parse("dscndo", values, "tune")


def _vector_to_settings(v: np.ndarray, ndo: bool, x_fixed: float) -> dict:
    e = np.exp(v)
    gains = dict(zip(("k11_per_s", "k12_per_s", "k21_per_s", "k22_per_s", "T11_s", "T12_s"),
                     map(float, e[:6]), strict=True))  # fmt: skip
    gains["x_inv"] = float(e[6]) if ndo else x_fixed
    return gains


def _settings_to_vector(s: DSCSettings, ndo: bool) -> np.ndarray:
    v = [*s.gains.as_tuple()] + ([min(s.x_inv)] if ndo else [])
    return np.log(np.array(v, dtype=np.float64))


@dataclass(frozen=True)
class TuneSpec:
    """What a gain search is (validated on construction; see the module docstring).

    Parameters
    ----------
    controller : {"dsc", "dscndo"}
    objective : Objective
        Weights; default RMS tilt alone.
    n, n_holdout : int
        Robots of the training population (seed ``seed``) and of the held-out one
        (seed ``seed + 1``).
    seed : int
        Population seed; the search itself is deterministic.
    perturb, slope_range : float
        As in :class:`mwip.studies.montecarlo.MonteCarloSpec` (slope range in degrees).
    payload_mass, payload_height : (float, float)
        As in :class:`mwip.studies.montecarlo.MonteCarloSpec` (kg, m).
    protocol : Protocol
        Default the paper's; its ``[robot]`` is the base robot, its gains the start.
    start : ControllerGains
        Starting gains (default: the protocol's, else the paper's).
    max_evals : int
        Candidates evaluated (each one run on the ``n`` training robots).
    design_limits : bool
        Also require what :mod:`mwip.analysis.design` checks on the gains: Theorem 1's gamma > 0 and
        every rate x Ts <= :data:`mwip.analysis.design.RATE_TS_MAX` (DSC rates; the NDO's for
        DSCNDO). A candidate outside is infeasible without being simulated.
    """

    controller: str = "dscndo"
    objective: Objective = field(default_factory=Objective)
    n: int = 20
    n_holdout: int = 40
    seed: int = 0
    perturb: float = 0.2
    slope_range: float = 0.0  # deg
    protocol: Protocol = field(default_factory=paper_protocol)
    start: ControllerGains | None = None
    max_evals: int = 60
    design_limits: bool = False
    payload_mass: tuple[float, float] = PAYLOAD_MASS  # kg
    payload_height: tuple[float, float] = PAYLOAD_HEIGHT  # m

    def __post_init__(self) -> None:
        if self.controller not in TUNABLE_CONTROLLERS:
            raise ParameterError(f"controller = {self.controller!r}: tune supports "
                                 f"{', '.join(TUNABLE_CONTROLLERS)}")  # fmt: skip
        checked = {
            "objective": self.objective or Objective(),
            "n": whole_number("tune", "n", self.n, minimum=1),
            "n_holdout": whole_number("tune", "n_holdout", self.n_holdout, minimum=1),
            "seed": whole_number("tune", "seed", self.seed, minimum=0),
            "max_evals": whole_number("tune", "max_evals", self.max_evals, minimum=1),
            "protocol": self.protocol or paper_protocol(),
            "design_limits": bool(self.design_limits),
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)
        population = self.population(self.seed, self.n)  # validates the ranges of the draw
        for r in DRAW_RANGES:
            object.__setattr__(self, r.field, getattr(population, r.field))

    def population(self, seed: int, n: int, controllers=("dscndo",)):
        """Return the Monte Carlo study of ``n`` robots drawn with ``seed``.

        Parameters
        ----------
        seed : int
            The population's seed.
        n : int
            Robots drawn.
        controllers : sequence
            The controllers it evaluates, as :class:`mwip.studies.montecarlo.MonteCarloSpec`
            takes them.

        Returns
        -------
        MonteCarloSpec
            With this search's ranges of the draw and protocol.
        """
        from mwip.studies.montecarlo import MonteCarloSpec

        ranges = {r.field: getattr(self, r.field) for r in DRAW_RANGES}
        return MonteCarloSpec(n=n, controllers=controllers, seed=seed, protocol=self.protocol,
                              **ranges)  # fmt: skip

    @property
    def start_settings(self) -> DSCSettings:
        """The search's starting gains: ``start``'s, else the protocol's, else the paper's."""
        return (self.start or self.protocol.controllers).get(self.controller) or DSCSettings()

    def identity(self) -> dict:
        """Return the arguments that ``tune.json`` stores (JSON-ready; checked on resume).

        The ranges of the draw are keyed as in a Monte Carlo study's ``study.json``.
        """
        population = self.population(self.seed, self.n).identity()
        ranges = {k: population[k] for k in ("perturb", "slope_range_deg", *ADDED_KEYS)}
        return {"controller": self.controller, "objective": asdict(self.objective),
                "n": self.n, "n_holdout": self.n_holdout, "seed": self.seed, **ranges,
                "protocol": repr(self.protocol), "gains": self.protocol.controllers.as_dict(),
                "start": self.start_settings.as_dict(), "max_evals": self.max_evals,
                "design_limits": self.design_limits}  # fmt: skip


def _evaluate(spec: TuneSpec, settings: dict, case_nominal, seed: int, n: int,
              workers) -> Evaluation:  # fmt: skip
    from mwip.studies import montecarlo as mc

    protocol, objective = spec.protocol, spec.objective
    s = _settings(settings)
    cls = DSCNDO if spec.controller == "dscndo" else DSC
    ctrl = cls(case_nominal, s.gains, x_inv=s.x_inv, sampling_period=protocol.sampling_period,
               torque_limit=protocol.torque_limit, name=spec.controller)  # fmt: skip
    population = spec.population(seed, n, controllers=(("candidate", ctrl),))
    table = mc.run(population, execution=mc.Execution(workers=workers))
    failed = int(np.sum(table["status"] != "completed"))
    metrics = {
        "rms_tilt_deg": float(np.degrees(np.mean(table["rms_tilt_rad"]))),
        "distance_m": float(np.mean(table["distance_m"])),
        "rms_torque_Nm": float(np.mean(table["rms_torque_Nm"])),
        "survived_frac": float(np.mean(table["duration_s"]) / protocol.duration),
    }
    J = (objective.tilt * metrics["rms_tilt_deg"] + objective.drift * metrics["distance_m"]
         + objective.torque * metrics["rms_torque_Nm"])  # fmt: skip
    if failed or not math.isfinite(J):
        J = math.nan
    return Evaluation(dict(settings), J, failed, n, metrics)


def _key(settings: dict) -> str:
    return json.dumps({k: float(v).hex() for k, v in sorted(settings.items())}, sort_keys=True)


def tune(
    spec: TuneSpec,
    *,
    workers: int | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    progress: Callable[[int, int, str], None] | None = None,
) -> TuneResult:
    """Search a controller's gains over a Monte Carlo population (module docstring).

    Parameters
    ----------
    spec : TuneSpec
        The search: controller, objective, populations, start and budget.
    workers : int, optional
        Local workers of each candidate's Monte Carlo runs (default: the CPUs).
    out : path
        Folder for ``evaluations.jsonl``, ``tune.json``, ``best.toml``.
    resume : bool
        Reuse the evaluations in ``out``.
    progress : callable(done, total, message), optional
        Called after each evaluation.

    Returns
    -------
    TuneResult
        The start, the best fall-free gains (if any) and both on the held-out population.
    """
    if not isinstance(spec, TuneSpec):
        raise ParameterError(f"spec must be a TuneSpec, got {type(spec).__name__}")
    controller, protocol, seed = spec.controller, spec.protocol, spec.seed
    max_evals, design_limits = spec.max_evals, spec.design_limits
    # As make_controller designs: the base robot's nominal model as built.
    nominal = protocol.as_built(spec.population(seed, spec.n).draw(0).case().nominal)
    ndo = controller == "dscndo"
    s0 = spec.start_settings
    x_fixed = min(s0.x_inv)
    args = spec.identity()
    cache: dict[str, Evaluation] = {}
    journal = None
    if out is not None:
        journal = _open_folder(Path(out), args, resume, cache, protocol)

    def run_on(settings, population_seed, runs):
        return _evaluate(spec, settings, nominal, population_seed, runs, workers)

    history: list[Evaluation] = []

    def evaluate(settings: dict) -> Evaluation:
        key = _key(settings)
        e = cache.get(key)
        if e is None:
            e = run_on(settings, seed, spec.n)
            cache[key] = e
            if journal is not None:
                with journal.open("a", encoding="utf-8") as f:
                    f.write(json.dumps(asdict(e)) + "\n")
        history.append(e)
        if progress is not None:
            progress(len(history), max_evals, f"J = {_j(e)}")
        return e

    start_settings = _vector_to_settings(_settings_to_vector(s0, ndo), ndo, x_fixed)
    start_eval = evaluate(start_settings)

    def f(v):
        if len(history) >= max_evals:
            return PENALTY * 10  # budget spent: a value the optimiser will not prefer
        settings = _vector_to_settings(v, ndo, x_fixed)
        if design_limits:
            excess = _limit_excess(settings, nominal, protocol.sampling_period, ndo)
            if excess > 0.0:
                return 2 * PENALTY + excess  # outside the design limits: not simulated
        return evaluate(settings).score

    import scipy.optimize

    v0 = _settings_to_vector(_settings(start_settings), ndo)
    if max_evals > 1:
        scipy.optimize.minimize(f, v0, method="Nelder-Mead",
                                options={"maxfev": max_evals - 1, "initial_simplex":
                                         _simplex(v0), "xatol": 1e-3, "fatol": 1e-6})  # fmt: skip
    Ts = protocol.sampling_period

    def allowed(e: Evaluation) -> bool:
        return not design_limits or _limit_excess(e.settings, nominal, Ts, ndo) == 0.0

    inside = [e for e in history if allowed(e)]
    best = best_evaluation(inside)
    paper = DSCSettings(DSCGains(), (PAPER_X_INV,) * 3).as_dict()
    holdout_paper = run_on(paper, seed + 1, spec.n_holdout)
    holdout_best = run_on(best.settings, seed + 1, spec.n_holdout) if best is not None else None
    result = TuneResult(controller, spec.objective, start_eval, best, len(history), holdout_best,
                        holdout_paper, spec.n_holdout)  # fmt: skip
    if out is not None:
        _write_result(Path(out), args, result, protocol)
        mark_complete(out)
    return result


def _limit_excess(settings: dict, nominal, Ts: float, ndo: bool) -> float:
    """How far ``settings`` are outside the design limits (0 inside)."""
    from mwip.analysis.design import RATE_TS_MAX
    from mwip.control import observer_rates, stability_margins

    s = _settings(settings)
    g = s.gains
    rates = [g.k11, g.k12, g.k21, g.k22, 1 / g.T11, 1 / g.T12]
    if ndo:
        rates.append(float(np.max(observer_rates(nominal, s.x_inv))))
    excess = max(0.0, max(rates) * Ts - RATE_TS_MAX)
    gamma = stability_margins(nominal, g).gamma
    return excess + max(0.0, -gamma) + (1e-9 if gamma == 0.0 else 0.0)


def _simplex(v0: np.ndarray) -> np.ndarray:
    # Steps of a factor e^0.5 on each log-gain: large enough to leave a bad start.
    return np.vstack([v0] + [v0 + 0.5 * np.eye(len(v0))[i] for i in range(len(v0))])


def _stored(out: Path) -> dict:
    """Return the arguments of the search in ``out`` (``tune.json``), checked to be a dict.

    A ``tune.json`` written before the payload ranges were arguments is read with the
    ranges those searches drew (:data:`mwip.studies.montecarlo.spec.ADDED_KEYS`).
    """
    manifest = out / "tune.json"
    try:
        stored = json.loads(manifest.read_text(encoding="utf-8"))["arguments"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ParameterError(f"{manifest}: not a tuning run ({exc})") from None
    if not isinstance(stored, dict):
        raise ParameterError(f"{manifest}: not a tuning run ('arguments' is not an object)")
    return {**ADDED_KEYS, **stored}


def stored_arguments(out: str | Path) -> dict:
    """Return the :class:`TuneSpec` arguments that the search in folder ``out`` stores.

    Parameters
    ----------
    out : path
        The search's folder (its ``tune.json``).

    Returns
    -------
    dict
        Every argument stored by value, keyed as the spec's fields (the protocol is the
        folder's ``protocol.toml``); a bad ``tune.json`` raises
        :class:`~mwip.errors.ParameterError` naming the file.
    """
    path = Path(out) / "tune.json"
    stored = _stored(Path(out))
    try:
        controller = stored["controller"]
        settings: dict[str, Any] = {controller: _settings(stored["start"])}
        start = ControllerGains(**settings)
        ranges = {r.field: r.check(stored[r.key], r.key) for r in DRAW_RANGES}
        return {"controller": controller, "objective": Objective(**stored["objective"]),
                "n": stored["n"], "n_holdout": stored["n_holdout"], "seed": stored["seed"],
                **ranges, "start": start, "max_evals": stored["max_evals"],
                "design_limits": stored["design_limits"]}  # fmt: skip
    except (KeyError, TypeError, ValueError) as exc:
        raise ParameterError(f"{path}: not a tuning run's arguments ({exc})") from None


def _open_folder(out: Path, args: dict, resume: bool, cache: dict, protocol: Protocol) -> Path:
    journal = out / "evaluations.jsonl"
    manifest = out / "tune.json"
    if out.exists() and any(out.iterdir()):
        if not resume:
            raise holds_a_study(out)
        check_continues(out, _stored(out), args, budget="max_evals", options=RESUME_OPTIONS)
        if journal.exists():
            for line in journal.read_text(encoding="utf-8").splitlines():
                try:
                    e = Evaluation(**json.loads(line))
                except (ValueError, TypeError):
                    continue  # a line cut by an interruption: evaluated again
                cache[_key(e.settings)] = e
    else:
        out.mkdir(parents=True, exist_ok=True)
    mark_incomplete(
        out,
        f"This search of {args['max_evals']} evaluations (tune.json) is not finished: its "
        "evaluations so far are saved in evaluations.jsonl; summary.txt and best.toml, if "
        f"present, are from an earlier state.\nContinue it: mwip tune --out {out} --resume",
    )
    write_file(manifest, json.dumps({"arguments": args}, indent=2) + "\n")
    write_file(out / "protocol.toml", protocol.to_toml())
    return journal


def _write_result(out: Path, args: dict, result: TuneResult, protocol: Protocol) -> None:
    doc = {"arguments": args, "objective": result.objective.text(),
           "start": asdict(result.start),
           "best": asdict(result.best) if result.best else None,
           "evaluations": result.evaluations,
           "holdout": {"runs": result.holdout_runs, "paper": asdict(result.holdout_paper),
                       "best": asdict(result.holdout_best) if result.holdout_best else None,
                       "improvement_frac": result.improvement}}  # fmt: skip
    write_file(out / "tune.json", json.dumps(doc, indent=2, allow_nan=True) + "\n")
    write_file(out / "summary.txt", result.to_text())
    gains = result.gains()
    if gains is not None:
        merged = protocol.controllers
        merged = merged.__class__(**{**{k: merged.get(k) for k in ("dsc", "dscndo", "lqr")},
                                     result.controller: gains.get(result.controller)})  # fmt: skip
        write_file(out / "best.toml", "# mwip tune: best fall-free gains on the training "
                   "population\n" + protocol.replace(controllers=merged).to_toml())  # fmt: skip

"""Tuning a controller's gains over a Monte Carlo population (``mwip tune``).

Every controller with settable gains (:data:`mwip.control.gains.TUNABLE`) can be tuned.
The search runs :func:`scipy.optimize.minimize` (Nelder-Mead, deterministic) over the
logarithms of the values the controller declares as its search space
(:data:`mwip.control.gains.SEARCHED_KEYS`, each declared beside the controller's
scenario-file keys), so every candidate is positive: for DSC/DSCNDO the gains ``k11, k12,
k21, k22`` (1/s), ``T11, T12`` (s) and, for DSCNDO, the scalar of ``X^-1 = x I3``; for the
others their design values (bandwidths, pole multiples, the diagonal of the weight Q,
...; the design rule then sets the gains), never a whole number (an MPC horizon). A
weight on the two wheels' torques (R on ``[u_r, u_l]`` of the LQR, LQG and MPC) is
declared a :class:`~mwip.control.lqr.SharedDiagonal`: ONE coordinate sets both entries
(``R = r I2``), since the robot is left-right symmetric and a search that weighs the
wheels apart couples them (the robot then turns); a start whose R diagonal is not one
value is refused.
The other keys of the starting settings are kept as they are.

The start is ``start``'s settings, else the protocol's (``[controller.NAME]``): for
DSC/DSCNDO those gains (the paper's by default), for the others the values of the
automatic design made with those settings, read from the designed controller (its
``design`` dict; the LQR's ``weights``), so that the first candidate is that design
exactly. Each candidate is built as every study builds a controller
(:func:`mwip.sim.protocol.make_controller` under the protocol with the candidate's
settings), run on every robot of a TRAINING population
(:func:`mwip.studies.montecarlo.run`: ``n`` robots drawn with seed ``seed``, the same
robots for every candidate), and scored by the stated objective

    J = w_tilt * mean RMS tilt (deg) + w_yaw * mean RMS yaw (deg)
        + w_drift * mean distance (m) + w_torque * mean RMS torque (N m)

over the population (default: tilt alone, ``w_tilt = 1``; RMS yaw is the heading's error
from its start). **Falls are a hard constraint**: a candidate with any run that falls
or diverges is infeasible, whatever its mean; the optimiser sees ``PENALTY`` plus the number
of failed runs less the mean fraction of the run survived (so it is pushed towards fewer
and later failures), and such a candidate can never be
reported as the best (:func:`best_evaluation`). If no candidate is fall-free, the result
says so and reports no best.

A candidate whose design fails (the design rule raises: an unstable sampled loop, a
Riccati equation without solution) is infeasible, as if every run fell.

The result is then checked on a HELD-OUT population (``n_holdout`` robots drawn with seed
``seed + 1``, none of them seen by the search): the objective and the failures of the best
gains against a reference, for DSC/DSCNDO the paper's gains (``k = 35 1/s``,
``T = 0.015 s``, ``X^-1 = 0.0345``), for the others their automatic design (no
settings); the summary names which.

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
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mwip._files import mark_complete, mark_incomplete, write_file
from mwip._validate import real_number, whole_number
from mwip.control import PAPER_X_INV, DSCGains
from mwip.control.gains import (
    SEARCHED_KEYS,
    TUNABLE,
    ControllerGains,
    DSCSettings,
    settings_from_dict,
)
from mwip.control.lqr import SharedDiagonal
from mwip.errors import ParameterError
from mwip.sim.protocol import Protocol, make_controller, paper_protocol
from mwip.studies._resume import check_continues, holds_a_study
from mwip.studies.montecarlo.draws import DRAW_RANGES, PAYLOAD_HEIGHT, PAYLOAD_MASS
from mwip.studies.montecarlo.spec import ADDED_KEYS

__all__ = ["Objective", "TuneSpec", "TuneResult", "Evaluation", "Search", "tune", "search",
           "best_evaluation", "search_space", "stored_arguments", "PENALTY",
           "TUNABLE_CONTROLLERS", "PAPER_REFERENCE", "RESUME_OPTIONS", "candidate_protocol",
           "reference_settings", "OBJECTIVE_ADDED"]  # fmt: skip

PENALTY = 1.0e6
#: The controllers ``mwip tune`` tunes: every one with settable gains.
TUNABLE_CONTROLLERS = TUNABLE
#: The controllers whose held-out reference is the paper's gains (the others': their
#: automatic design).
PAPER_REFERENCE = ("dsc", "dscndo")
#: The ``mwip tune`` option of each key of ``tune.json``'s arguments, named when a resume
#: is refused.
RESUME_OPTIONS = {"controller": "--controller", "objective": "--objective", "n": "--n",
                  "n_holdout": "--holdout", "seed": "--seed", "protocol": "--scenario",
                  "gains": "--scenario/--gain", "start": "--start", "max_evals": "--evals",
                  "design_limits": "--design-limits",
                  **{r.key: r.option for r in DRAW_RANGES}}  # fmt: skip
#: Weights of the objective added after searches were first stored, with the value a
#: ``tune.json`` written before them meant (its objective had no such term).
OBJECTIVE_ADDED = {"yaw": 0.0}


@dataclass(frozen=True)
class Objective:
    """Weights of the objective (see the module docstring); at least one > 0."""

    tilt: float = 1.0  # per deg of mean RMS tilt
    drift: float = 0.0  # per m of mean distance travelled
    torque: float = 0.0  # per N m of mean RMS torque
    yaw: float = 0.0  # per deg of mean RMS yaw

    def __post_init__(self) -> None:
        for name in _TERMS:
            object.__setattr__(self, name, real_number("objective", name, getattr(self, name),
                                                       lo=0.0))  # fmt: skip
        if all(getattr(self, name) == 0.0 for name in _TERMS):
            raise ParameterError("objective: give at least one weight > 0 (tilt, yaw, drift, "
                                 "torque)")  # fmt: skip

    @classmethod
    def parse(cls, text: str) -> Objective:
        """Read the weights from ``"tilt=1,yaw=1,drift=0.5,torque=0"`` (missing weights 0).

        Parameters
        ----------
        text : str
            Comma-separated ``tilt=W``, ``yaw=W``, ``drift=W`` and ``torque=W`` terms
            (``--objective``).

        Returns
        -------
        Objective
            The weights, checked (a bad term raises :class:`~mwip.errors.ParameterError`).
        """
        values = {}
        for part in filter(None, (p.strip() for p in str(text).split(","))):
            key, _, value = part.partition("=")
            if key not in _TERMS or not value:
                raise ParameterError(f"--objective {text!r}: each term must be tilt=W, yaw=W, "
                                     "drift=W or torque=W")  # fmt: skip
            try:
                values[key] = float(value)
            except ValueError:
                raise ParameterError(f"--objective {text!r}: {value!r} is not a number") from None
        return cls(**{**dict.fromkeys(_TERMS, 0.0), **values})

    def text(self) -> str:
        """Return the objective as a formula in words, with the fall constraint."""
        terms = [f"{getattr(self, n):g} x {_TERMS[n]}" for n in ("tilt", "yaw", "drift", "torque")
                 if getattr(self, n) > 0]  # fmt: skip
        return "J = " + " + ".join(terms) + "; any fall makes a candidate infeasible"


#: Each weight of the objective and the mean it weighs.
_TERMS = {"tilt": "mean RMS tilt (deg)", "drift": "mean distance (m)",
          "torque": "mean RMS torque (N m)", "yaw": "mean RMS yaw (deg)"}  # fmt: skip


@dataclass(frozen=True)
class Evaluation:
    """One candidate on a population: its settings, objective and failed runs."""

    settings: dict  # scenario-file keys (mwip.control.gains)
    J: float  # the objective (nan if any run failed)
    failed: int  # runs that fell or diverged
    runs: int
    # mean rms_tilt_deg, rms_yaw_deg, distance_m, rms_torque_Nm (rms_yaw_deg: not in the
    # evaluations of a search stored before the yaw term)
    metrics: dict = field(default_factory=dict)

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
    controller : str
        The controller tuned (one of :data:`TUNABLE_CONTROLLERS`).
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
        The reference on the held-out population: the paper's gains for DSC/DSCNDO
        (:data:`PAPER_REFERENCE`), the automatic design for the others
        (:attr:`reference`).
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
    def reference(self) -> str:
        """What the held-out reference is: ``"paper's gains"`` or ``"automatic design"``."""
        return "paper's gains" if self.controller in PAPER_REFERENCE else "automatic design"

    @property
    def improvement(self) -> float:
        """Relative held-out improvement of the best over the reference (J)."""
        if self.holdout_best is None or not self.holdout_best.feasible:
            return math.nan
        if not self.holdout_paper.feasible:
            return math.nan
        return 1.0 - self.holdout_best.J / self.holdout_paper.J

    def gains(self) -> ControllerGains | None:
        """Return the best gains as the tuned controller's settings (None without a best)."""
        if self.best is None:
            return None
        settings: dict[str, Any] = {self.controller: _settings(self.best.settings, self.controller)}
        return ControllerGains(**settings)

    def to_text(self) -> str:
        """Return the report ``mwip tune`` prints and writes to ``summary.txt``."""
        lines = [f"mwip tune {self.controller}: {self.objective.text()}",
                 f"  start  J = {_j(self.start)} ({self.start.failed}/{self.start.runs} "
                 "training runs failed)"]  # fmt: skip
        if self.best is None:
            lines.append(f"  no fall-free gains in {self.evaluations} evaluations; no best")
        else:
            lines.append(
                f"  best   J = {_j(self.best)} after {self.evaluations} evaluations: "
                + ", ".join(_value_text(k, v) for k, v in self.best.settings.items())
            )
        hp = self.holdout_paper
        lines.append(f"  held-out ({self.holdout_runs} robots not used by the search): "
                     f"{self.reference} J = {_j(hp)} ({hp.failed} failed)")  # fmt: skip
        if self.holdout_best is not None:
            hb = self.holdout_best
            imp = self.improvement
            imp_text = f"{100 * imp:+.1f}% better" if math.isfinite(imp) else "not comparable"
            whose = "the paper's" if self.controller in PAPER_REFERENCE else "the automatic design"
            lines.append(f"  held-out: best gains J = {_j(hb)} ({hb.failed} failed): {imp_text}"
                         f" than {whose}")  # fmt: skip
        return "\n".join(lines) + "\n"


def _j(e: Evaluation) -> str:
    return f"{e.J:.4g}" if e.feasible else "infeasible"


def _value_text(key: str, value) -> str:
    """``key = value`` of a summary line; a weight as its diagonal (off-diagonals left out)."""
    if isinstance(value, list):
        diag = [row[i] for i, row in enumerate(value)] if value and isinstance(value[0], list) \
            else value  # fmt: skip
        return f"{key} = diag(" + ", ".join(f"{v:.4g}" for v in diag) + ")"
    return f"{key} = {value:.4g}"


def _settings(values: dict, controller: str = "dscndo"):
    """Return the settings object of ``controller`` for scenario-file ``values`` (validated)."""
    # DSC's candidates are read as DSCNDO's (the same keys), as they always were.
    name = "dscndo" if controller in PAPER_REFERENCE else controller
    return settings_from_dict(name, values, "tune")


def search_space(controller: str, start: dict) -> tuple[str, ...]:
    """Return the coordinates of the search of ``controller`` from ``start``.

    Parameters
    ----------
    controller : str
        One of :data:`TUNABLE_CONTROLLERS`.
    start : dict
        The starting settings (scenario-file keys and values, a weight as its matrix).

    Returns
    -------
    tuple of str
        One name per coordinate, in the order of the search vector: each key of
        :data:`mwip.control.gains.SEARCHED_KEYS` ``[controller]``, a weight's diagonal
        entries as ``Q[0]``, ``Q[1]``, ..., a
        :class:`~mwip.control.lqr.SharedDiagonal` weight's one value as ``R[0]=R[1]``.
    """
    out: list[str] = []
    for key in SEARCHED_KEYS[controller]:
        value = start[key]
        if not isinstance(value, list):
            out.append(key)
        elif isinstance(key, SharedDiagonal):
            out.append("=".join(f"{key}[{i}]" for i in range(len(value))))
        else:
            out += [f"{key}[{i}]" for i in range(len(value))]
    return tuple(out)


def _to_vector(controller: str, values: dict) -> np.ndarray:
    """Return the search vector of ``values``: the logarithms of the searched entries."""
    entries: list[float] = []
    for key in SEARCHED_KEYS[controller]:
        v = values[key]
        diagonal = [row[i] for i, row in enumerate(v)] if isinstance(v, list) else [v]
        if isinstance(key, SharedDiagonal) and len(set(diagonal)) > 1:
            raise ParameterError(f"tune {controller}: the start's {key} has the diagonal "
                                 f"{diagonal!r}; the search sets one value on all of it "
                                 f"({key} = r I{len(diagonal)}: the two wheels alike), so "
                                 f"give {key} one value")  # fmt: skip
        entries += diagonal[:1] if isinstance(key, SharedDiagonal) else diagonal
    bad = [e for e in entries if not e > 0.0]
    if bad:
        raise ParameterError(f"tune {controller}: the start has a searched value <= 0 "
                             f"({bad[0]!r}); the search is over logarithms, so each of "
                             f"{', '.join(SEARCHED_KEYS[controller])} (a weight's diagonal) "
                             "must be > 0")  # fmt: skip
    return np.log(np.array(entries, dtype=np.float64))


def _to_values(controller: str, v: np.ndarray, start: dict) -> dict:
    """Return the settings of search vector ``v``: ``start`` with the searched entries exp(v)."""
    e = np.exp(v)
    out = dict(start)
    i = 0
    for key in SEARCHED_KEYS[controller]:
        s = start[key]
        if isinstance(s, list):
            m = [list(map(float, row)) for row in s]
            shared = isinstance(key, SharedDiagonal)
            for j in range(len(m)):
                m[j][j] = float(e[i if shared else i + j])
            out[key] = m
            i += 1 if shared else len(m)
        else:
            out[key] = float(e[i])
            i += 1
    return out


def _start_values(spec: TuneSpec, case) -> dict:
    """Return the first candidate's settings (the module docstring's start), JSON-ready.

    DSC/DSCNDO: the start's gains and ``x_inv`` (one value, the smallest diagonal entry),
    taken through the search's log and exp as every candidate is. The others: the start's
    settings with each searched key set to the value of the design they make, read from
    the designed controller, so the first candidate is that design exactly.
    """
    controller = spec.controller
    s0 = spec.start_settings
    if controller in PAPER_REFERENCE:
        table = {**s0.as_dict(), "x_inv": min(s0.x_inv)}
        return _to_values(controller, _to_vector(controller, table), table)
    protocol = spec.protocol.replace(controllers=replace(spec.protocol.controllers,
                                                         **{controller: s0}))  # fmt: skip
    designed = _designed_values(make_controller(controller, case, protocol))
    table = dict(s0.as_dict())
    for key in SEARCHED_KEYS[controller]:
        value = designed[key]
        table[key] = [list(map(float, r)) for r in value] if isinstance(value, list) \
            else float(value)  # fmt: skip
    return table


def _designed_values(controller) -> dict:
    """Return the design values a built controller records (a motor drive's: its controller's)."""
    from mwip.control.motor_drive import VoltageDrive

    if isinstance(controller, VoltageDrive):
        controller = controller.controller
    weights = getattr(controller, "weights", None)
    return dict(weights) if weights else dict(getattr(controller, "design", {}))


@dataclass(frozen=True)
class TuneSpec:
    """What a gain search is (validated on construction; see the module docstring).

    Parameters
    ----------
    controller : str
        One of :data:`TUNABLE_CONTROLLERS` (default ``"dscndo"``).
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
        Starting settings (default: the protocol's, else the controller's defaults: the
        paper's gains, an automatic design).
    max_evals : int
        Candidates evaluated (each one run on the ``n`` training robots).
    design_limits : bool
        Also require what :mod:`mwip.analysis.design` checks on the gains: Theorem 1's gamma > 0 and
        every rate x Ts <= :data:`mwip.analysis.design.RATE_TS_MAX` (DSC rates; the NDO's for
        DSCNDO). A candidate outside is infeasible without being simulated. DSC and
        DSCNDO only (the checks are of their theorem); refused for the others.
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
        if self.design_limits and self.controller not in PAPER_REFERENCE:
            raise ParameterError(f"design_limits (--design-limits): checks Theorem 1 and the "
                                 f"rate limits of DSC/DSCNDO's gains; {self.controller} has "
                                 "none of them")  # fmt: skip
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
        if self.controller == "lqr" and self.start_settings.K is not None:
            raise ParameterError("tune lqr: the start gives the gain K; the search is over the "
                                 "weights Q and R, so give those (or none: Q = 5 I4, R = 25 "
                                 "I2)")  # fmt: skip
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
    def start_settings(self):
        """The search's starting settings: ``start``'s, else the protocol's, else the defaults.

        A :class:`~mwip.control.gains.DSCSettings` (the paper's by default),
        :class:`~mwip.control.gains.LQRSettings` or
        :class:`~mwip.control.gains.ClassicSettings` (no values by default: the automatic
        design).
        """
        given = (self.start or self.protocol.controllers).get(self.controller)
        return given or settings_from_dict(self.controller, {}, f"controller.{self.controller}")

    def identity(self) -> dict:
        """Return the arguments that ``tune.json`` stores (JSON-ready; checked on resume).

        The ranges of the draw are keyed as in a Monte Carlo study's ``study.json``.
        """
        population = self.population(self.seed, self.n).identity()
        ranges = {r.key: population[r.key] for r in DRAW_RANGES}
        return {"controller": self.controller, "objective": asdict(self.objective),
                "n": self.n, "n_holdout": self.n_holdout, "seed": self.seed, **ranges,
                "protocol": repr(self.protocol), "gains": self.protocol.controllers.as_dict(),
                "start": self.start_settings.as_dict(), "max_evals": self.max_evals,
                "design_limits": self.design_limits}  # fmt: skip


def candidate_protocol(spec: TuneSpec, settings: dict) -> Protocol:
    """Return the protocol whose gains of ``spec.controller`` are ``settings``.

    Parameters
    ----------
    spec : TuneSpec
        The search (its protocol and controller).
    settings : dict
        The candidate's scenario-file keys and values.

    Returns
    -------
    Protocol
        ``spec.protocol`` with ``[controller.NAME]`` replaced by ``settings``: what
        :func:`mwip.sim.protocol.make_controller` builds the candidate from, and what
        ``best.toml`` writes.
    """
    own = _settings(settings, spec.controller)
    gains = replace(spec.protocol.controllers, **{spec.controller: own})
    return spec.protocol.replace(controllers=gains)


def _evaluate(spec: TuneSpec, settings: dict, case, seed: int, n: int,
              workers) -> Evaluation:  # fmt: skip
    from mwip.studies import montecarlo as mc

    protocol, objective = spec.protocol, spec.objective
    try:
        ctrl = make_controller(spec.controller, case, candidate_protocol(spec, settings))
    except ParameterError as exc:  # the design rule refuses these values: infeasible
        return Evaluation(dict(settings), math.nan, n, n,
                          {"survived_frac": 0.0, "design_error": str(exc)})  # fmt: skip
    population = spec.population(seed, n, controllers=(("candidate", ctrl),))
    table = mc.run(population, execution=mc.Execution(workers=workers))
    failed = int(np.sum(table["status"] != "completed"))
    metrics = {
        "rms_tilt_deg": float(np.degrees(np.mean(table["rms_tilt_rad"]))),
        "rms_yaw_deg": float(np.degrees(np.mean(table["rms_yaw_rad"]))),
        "distance_m": float(np.mean(table["distance_m"])),
        "rms_torque_Nm": float(np.mean(table["rms_torque_Nm"])),
        "survived_frac": float(np.mean(table["duration_s"]) / protocol.duration),
    }
    # In the fields' order, so that a zero yaw weight leaves J exactly as it was before.
    J = (objective.tilt * metrics["rms_tilt_deg"] + objective.drift * metrics["distance_m"]
         + objective.torque * metrics["rms_torque_Nm"]
         + objective.yaw * metrics["rms_yaw_deg"])  # fmt: skip
    if failed or not math.isfinite(J):
        J = math.nan
    return Evaluation(dict(settings), J, failed, n, metrics)


def _key(settings: dict) -> str:
    def exact(v):
        return [exact(x) for x in v] if isinstance(v, list | tuple) else float(v).hex()

    return json.dumps({k: exact(v) for k, v in sorted(settings.items())}, sort_keys=True)


@dataclass(frozen=True)
class Search:
    """What a search found on the training population (:func:`search`).

    Parameters
    ----------
    controller : str
        The controller searched.
    start : Evaluation
        The first candidate (the start).
    best : Evaluation or None
        The best fall-free candidate inside the design limits; None: none was found.
    history : tuple of Evaluation
        Every candidate evaluated, in order.
    """

    controller: str
    start: Evaluation
    best: Evaluation | None
    history: tuple

    @property
    def evaluations(self) -> int:
        """Candidates evaluated."""
        return len(self.history)


def _search(spec: TuneSpec, case, run_on, cache: dict, journal: Path | None,
            progress) -> Search:  # fmt: skip
    """Run the Nelder-Mead search (module docstring); ``run_on(settings, seed, n)`` evaluates."""
    controller, protocol, seed = spec.controller, spec.protocol, spec.seed
    max_evals, design_limits = spec.max_evals, spec.design_limits
    nominal = protocol.as_built(case.nominal)
    ndo = controller == "dscndo"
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

    start_settings = _start_values(spec, case)
    start_eval = evaluate(start_settings)
    v0 = _to_vector(controller, start_settings)
    exact_start = controller not in PAPER_REFERENCE

    def f(v):
        if len(history) >= max_evals:
            return PENALTY * 10  # budget spent: a value the optimiser will not prefer
        # A designed start is the design itself at the start vector (exp(log(x)) may
        # differ from x by an ulp); DSC/DSCNDO's start is exp(log(start)), as it always was.
        if exact_start and np.array_equal(v, v0):
            settings = start_settings
        else:
            settings = _to_values(controller, v, start_settings)
        if design_limits:
            excess = _limit_excess(settings, nominal, protocol.sampling_period, ndo)
            if excess > 0.0:
                return 2 * PENALTY + excess  # outside the design limits: not simulated
        return evaluate(settings).score

    import scipy.optimize

    if max_evals > 1:
        scipy.optimize.minimize(f, v0, method="Nelder-Mead",
                                options={"maxfev": max_evals - 1, "initial_simplex":
                                         _simplex(v0), "xatol": 1e-3, "fatol": 1e-6})  # fmt: skip
    Ts = protocol.sampling_period

    def allowed(e: Evaluation) -> bool:
        return not design_limits or _limit_excess(e.settings, nominal, Ts, ndo) == 0.0

    best = best_evaluation(e for e in history if allowed(e))
    return Search(controller, start_eval, best, tuple(history))


def _base_case(spec: TuneSpec):
    # As make_controller designs in a study: on the base robot's nominal model.
    return spec.population(spec.seed, spec.n).draw(0).case()


def search(
    spec: TuneSpec,
    *,
    workers: int | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> Search:
    """Run the search of ``spec`` on its training population only (no held-out runs).

    What :func:`tune` does before its held-out check, without a folder; the benchmark
    (:mod:`mwip.studies.benchmark`) tunes every controller this way and measures the
    result on its own population.

    Parameters
    ----------
    spec : TuneSpec
        The search.
    workers : int, optional
        Local workers of each candidate's Monte Carlo runs (default: the CPUs).
    progress : callable(done, total, message), optional
        Called after each evaluation.

    Returns
    -------
    Search
        The start, the best fall-free candidate (None if none) and every evaluation.
    """
    if not isinstance(spec, TuneSpec):
        raise ParameterError(f"spec must be a TuneSpec, got {type(spec).__name__}")
    case = _base_case(spec)

    def run_on(settings, population_seed, runs):
        return _evaluate(spec, settings, case, population_seed, runs, workers)

    return _search(spec, case, run_on, {}, None, progress)


def reference_settings(controller: str) -> dict:
    """Return the held-out reference's settings of ``controller`` (module docstring).

    Parameters
    ----------
    controller : str
        One of :data:`TUNABLE_CONTROLLERS`.

    Returns
    -------
    dict
        The paper's gains for DSC/DSCNDO, no settings (the automatic design) otherwise.
    """
    if controller in PAPER_REFERENCE:
        return DSCSettings(DSCGains(), (PAPER_X_INV,) * 3).as_dict()
    return {}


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
    protocol, seed = spec.protocol, spec.seed
    case = _base_case(spec)
    args = spec.identity()
    cache: dict[str, Evaluation] = {}
    journal = None
    if out is not None:
        journal = _open_folder(Path(out), args, resume, cache, protocol)

    def run_on(settings, population_seed, runs):
        return _evaluate(spec, settings, case, population_seed, runs, workers)

    found = _search(spec, case, run_on, cache, journal, progress)
    best = found.best
    holdout_paper = run_on(reference_settings(spec.controller), seed + 1, spec.n_holdout)
    holdout_best = run_on(best.settings, seed + 1, spec.n_holdout) if best is not None else None
    result = TuneResult(spec.controller, spec.objective, found.start, best, found.evaluations,
                        holdout_best, holdout_paper, spec.n_holdout)  # fmt: skip
    if out is not None:
        _write_result(Path(out), args, result, spec)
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
    ranges those searches drew (:data:`mwip.studies.montecarlo.spec.ADDED_KEYS`), one
    written before the yaw weight with the weight 0 (:data:`OBJECTIVE_ADDED`).
    """
    manifest = out / "tune.json"
    try:
        stored = json.loads(manifest.read_text(encoding="utf-8"))["arguments"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ParameterError(f"{manifest}: not a tuning run ({exc})") from None
    if not isinstance(stored, dict):
        raise ParameterError(f"{manifest}: not a tuning run ('arguments' is not an object)")
    if isinstance(stored.get("objective"), dict):
        stored = {**stored, "objective": {**OBJECTIVE_ADDED, **stored["objective"]}}
    ranges = {r.key for r in DRAW_RANGES}
    return {**{k: v for k, v in ADDED_KEYS.items() if k in ranges}, **stored}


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
        settings: dict[str, Any] = {controller: _settings(stored["start"], controller)}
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


def _write_result(out: Path, args: dict, result: TuneResult, spec: TuneSpec) -> None:
    doc = {"arguments": args, "objective": result.objective.text(),
           "start": asdict(result.start),
           "best": asdict(result.best) if result.best else None,
           "evaluations": result.evaluations,
           "holdout": {"runs": result.holdout_runs,
                       ("paper" if result.controller in PAPER_REFERENCE else "automatic"):
                       asdict(result.holdout_paper),
                       "best": asdict(result.holdout_best) if result.holdout_best else None,
                       "improvement_frac": result.improvement}}  # fmt: skip
    write_file(out / "tune.json", json.dumps(doc, indent=2, allow_nan=True) + "\n")
    write_file(out / "summary.txt", result.to_text())
    if result.best is not None:
        best = candidate_protocol(spec, result.best.settings)
        write_file(out / "best.toml", "# mwip tune: best fall-free gains on the training "
                   "population\n" + best.to_toml())  # fmt: skip

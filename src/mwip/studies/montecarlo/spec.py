"""What defines a Monte Carlo study: :class:`MonteCarloSpec`, and its record ``study.json``.

A spec holds the arguments that decide a study's results (the number of runs, the
controllers, the ranges of the draw (:data:`~mwip.studies.montecarlo.draws.DRAW_RANGES`:
perturbation, slope, payload mass and height), the seed, the protocol and the kernel
(``lanes``: the plant in SIMD lanes or not)), validated on
construction. How the runs execute (:class:`~mwip.studies.montecarlo.execute.Execution`)
and where they are written are not part of it: they never change a number.

``study.json``, written into a study folder, holds the spec's :meth:`~MonteCarloSpec.identity`
(what must match for the study to be resumed or grown), its number of runs, the chunk
format and the version of mwip::

    {"study": {"controllers": [...], "perturb": 0.2, "slope_range_deg": 0.0,
               "payload_mass_kg": [0.0, 0.8], "payload_height_m": [0.1, 0.2], "seed": 0,
               "protocol": "...", "draw_scheme": 1, "lanes": false, "gains": {...},
               "controller_defs": {...}},
     "n": 1000, "format": "parquet", "mwip_version": "..."}

``gains`` is absent when the protocol sets no gains, ``controller_defs`` when every
controller is a built-in name. A study.json written before the payload ranges were
arguments has no ``payload_*`` keys: it is read with the ranges those studies drew
(:data:`ADDED_KEYS`), and the chunk digest leaves them out at those values, so such a
study resumes as it was; one written before ``lanes`` is read with ``lanes`` false. The
protocol itself is written beside it as
``protocol.toml``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mwip._validate import whole_number
from mwip._version import VERSION
from mwip.control.catalog import PAPER_CONTROLLERS
from mwip.errors import ParameterError
from mwip.plant.cases import Case
from mwip.sim.protocol import Protocol, paper_protocol
from mwip.studies.entries import StudyController, study_controllers
from mwip.studies.montecarlo.draws import (
    DRAW_RANGES,
    DRAW_SCHEME,
    PAYLOAD_HEIGHT,
    PAYLOAD_MASS,
    RunDraw,
    check_payload,
    draw_run,
)

__all__ = ["MonteCarloSpec", "DEFAULT_CONTROLLERS", "FORMATS", "ADDED_KEYS", "study_gains",
           "load_manifest", "read_manifest", "stored_arguments"]  # fmt: skip

#: The paper's three controllers.
DEFAULT_CONTROLLERS = PAPER_CONTROLLERS
#: The formats of a study's chunks and table.
FORMATS = ("parquet", "csv")
#: Identity keys added after studies were first written, with the value every study
#: written before them had: a study.json without one is read with it, and the chunk
#: digest leaves a key out at that value, so those studies keep resuming.
ADDED_KEYS = {"payload_mass_kg": list(PAYLOAD_MASS), "payload_height_m": list(PAYLOAD_HEIGHT),
              "lanes": False}  # fmt: skip


@dataclass(frozen=True)
class MonteCarloSpec:
    """The arguments that define a Monte Carlo study's results (validated on construction).

    Parameters
    ----------
    n : int
        Number of drawn robots, >= 1; every controller runs on each.
    controllers : sequence
        Names (:data:`mwip.control.catalog.CONTROLLERS`, or one comma-separated string),
        controller objects, ``(name, controller or factory)`` pairs or
        :class:`~mwip.studies.entries.StudyController` (:mod:`mwip.studies.entries`);
        default the paper's three. Stored as the entries (``entries``); ``controllers``
        holds their names.
    perturb : float
        p in [0, 1): every parameter scaled by an independent factor in [1 - p, 1 + p).
    slope_range : float
        Slopes uniform in [-slope_range, slope_range] degrees (default 0: flat).
    payload_mass : (float, float)
        Payload mass uniform in [lo, hi] kg, 0 <= lo <= hi (default
        :data:`~mwip.studies.montecarlo.draws.PAYLOAD_MASS`).
    payload_height : (float, float)
        Payload height above the axle uniform in [lo, hi] m, 0 <= lo <= hi (default
        :data:`~mwip.studies.montecarlo.draws.PAYLOAD_HEIGHT`).
    seed : int
        Study seed, >= 0. The same seed gives the same table bit for bit, whatever the
        workers, chunk size or executor (on machines with the same CPU and libraries).
    protocol : Protocol
        Default :func:`mwip.paper_protocol`; each run uses its own noise seed. Its
        ``[robot]`` is the robot the draws perturb around.
    lanes : bool
        Run the built-in controllers with the plant's period of every four runs in SIMD
        lanes (:func:`mwip.sim.batch.run_batch_lanes`), default False: faster, and a
        run's metrics may differ from the scalar kernel's in the last bits (the lanes'
        sine and cosine are polynomials within 4.5e-16 of libm's;
        ``benchmarks/bench_simd.py`` compares a 1000-run study's tables). It is part of
        the study, so a study is resumed only with the kernel it was begun with. Runs on
        a slope, with DC motors, an actuation delay or sampling jitter, a user's numba
        controller and a factory's controllers run in the scalar kernel either way.
    """

    n: int
    controllers: tuple = DEFAULT_CONTROLLERS
    perturb: float = 0.2
    slope_range: float = 0.0  # deg
    seed: int = 0
    protocol: Protocol = field(default_factory=paper_protocol)
    payload_mass: tuple[float, float] = PAYLOAD_MASS  # kg
    payload_height: tuple[float, float] = PAYLOAD_HEIGHT  # m
    lanes: bool = False
    #: The controllers as checked entries, set on construction from ``controllers``.
    entries: tuple[StudyController, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", whole_number("", "n (number of runs)", self.n, minimum=1))
        entries = study_controllers(self.controllers, DEFAULT_CONTROLLERS)
        object.__setattr__(self, "entries", entries)
        object.__setattr__(self, "controllers", tuple(e.name for e in self.entries))
        for r in DRAW_RANGES:
            object.__setattr__(self, r.field, r.check(getattr(self, r.field), r.field))
        object.__setattr__(self, "seed", whole_number("", "seed", self.seed, minimum=0))
        if not isinstance(self.lanes, bool):
            raise ParameterError(
                f"lanes = {self.lanes!r}: must be True (the plant in SIMD lanes) or False"
            )
        if not isinstance(self.protocol, Protocol):
            raise ParameterError(f"protocol must be a Protocol, got {type(self.protocol).__name__}")
        check_payload(self.base, self.perturb, self.payload_mass, self.payload_height)

    @property
    def base(self) -> Case | None:
        """The robot the draws perturb around: the protocol's ``[robot]`` (None: the reference)."""
        return self.protocol.robot

    def draw(self, index: int) -> RunDraw:
        """Return the draw of run ``index`` (:func:`~mwip.studies.montecarlo.draws.draw_run`)."""
        return draw_run(
            index, seed=self.seed, perturb=self.perturb, slope_range=self.slope_range,
            base=self.base, payload_mass=self.payload_mass, payload_height=self.payload_height,
        )  # fmt: skip

    def identity(self) -> dict:
        """Return what must match for a study on disk to be resumed or grown (JSON-ready).

        The number of runs is not part of it: run ``i`` is the same whatever ``n`` is.
        Built-in controllers are identified by their names (and gains); a compiled
        controller object by a hash of its configuration; a Python controller or factory
        by its name alone (resume trusts that the same name computes the same thing).
        """
        ident: dict[str, Any] = {"controllers": list(self.controllers)}
        ident |= {r.key: _json(getattr(self, r.field)) for r in DRAW_RANGES}
        ident |= {
            "seed": self.seed,
            "protocol": repr(self.protocol),
            "draw_scheme": DRAW_SCHEME,
            "lanes": self.lanes,
        }
        gains = self.protocol.controllers.as_dict()
        if gains:  # absent without settings, as studies written before it
            ident["gains"] = gains
        defs = {e.name: e.identity() for e in self.entries if e.kind != "builtin"}
        if defs:  # absent for built-in names only, as studies written before it
            ident["controller_defs"] = defs
        return ident

    def digest(self) -> str:
        """Return a short hash of :meth:`identity`, carried in the study's chunk file names."""
        ident = {k: v for k, v in self.identity().items() if ADDED_KEYS.get(k, ...) != v}
        text = json.dumps(ident, sort_keys=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]

    def manifest(self, fmt: str) -> dict:
        """Return the content of ``study.json`` for this study with chunks in format ``fmt``."""
        return {"study": self.identity(), "n": self.n, "format": fmt, "mwip_version": VERSION}


def _json(value):
    """Return a study argument as JSON holds it (a range as a list)."""
    return list(value) if isinstance(value, tuple) else value


def study_gains(spec: MonteCarloSpec) -> dict:
    """Return each controller's gains in ``spec``, as designed on the nominal robot.

    Parameters
    ----------
    spec : MonteCarloSpec
        The study.

    Returns
    -------
    dict
        ``{controller: gains}`` (:func:`mwip.control.gains.controller_gains`); a factory's
        gains vary per run and are not listed (``{"designed per drawn robot": True}``).
    """
    from mwip.control.gains import controller_gains

    nominal_case = spec.draw(0).case()
    out = {}
    for e in spec.entries:
        if e.kind == "factory":
            out[e.name] = {"designed per drawn robot": True}
        else:
            out[e.name] = controller_gains(e.build(nominal_case, spec.protocol))
    return out


# --------------------------------------------------------------------------------------
# study.json read back


def load_manifest(path: Path) -> dict:
    """Read ``study.json`` at ``path`` and check it field by field (it is input like any other).

    Parameters
    ----------
    path : Path
        The file.

    Returns
    -------
    dict
        The manifest (:meth:`MonteCarloSpec.manifest`); a bad one raises
        :class:`~mwip.errors.ParameterError` naming the field.
    """
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ParameterError(f"{path}: not a Monte Carlo study manifest ({exc})") from None

    def bad(what: str) -> ParameterError:
        return ParameterError(f"{path}: not a Monte Carlo study manifest: {what}")

    if not isinstance(manifest, dict) or not isinstance(manifest.get("study"), dict):
        raise bad("it must be a JSON object with a 'study' object")
    study = manifest["study"] = {**ADDED_KEYS, **manifest["study"]}
    if manifest.get("format") not in FORMATS:
        raise bad(f"'format' = {manifest.get('format')!r}, must be one of {', '.join(FORMATS)}")

    def whole(key: str, value, minimum: int) -> None:
        try:
            whole_number("", key, value, minimum=minimum)
        except ParameterError:
            raise bad(f"{key!r} = {value!r}, must be a whole number >= {minimum}") from None

    whole("n", manifest.get("n"), 1)
    ctrls = study.get("controllers")
    if not isinstance(ctrls, list) or not ctrls or not all(isinstance(c, str) for c in ctrls):
        raise bad(f"'controllers' = {ctrls!r}, must be a list of controller names")
    for r in DRAW_RANGES:
        try:
            r.check(study.get(r.key), repr(r.key))
        except ParameterError as exc:
            raise bad(str(exc)) from None
    whole("seed", study.get("seed"), 0)
    if not isinstance(study.get("lanes"), bool):
        raise bad(f"'lanes' = {study.get('lanes')!r}, must be true or false")
    return manifest


def read_manifest(out: str | Path) -> dict:
    """Return the arguments of the study in folder ``out``, checked.

    Parameters
    ----------
    out : path
        The study folder.

    Returns
    -------
    dict
        Its ``study.json``'s ``study`` entries and ``n``.
    """
    manifest = load_manifest(Path(out) / "study.json")
    return dict(manifest["study"], n=manifest["n"])


def stored_arguments(out: str | Path) -> dict:
    """Return the :class:`MonteCarloSpec` arguments that the study in folder ``out`` stores.

    Parameters
    ----------
    out : path
        The study folder.

    Returns
    -------
    dict
        The arguments stored by value (``n``, ``controllers`` by name, the ranges of the
        draw (:data:`~mwip.studies.montecarlo.draws.DRAW_RANGES`), ``seed``), keyed as
        the spec's fields; the study's protocol is the folder's ``protocol.toml``.
    """
    stored = read_manifest(out)
    ranges = {r.field: r.check(stored[r.key], r.key) for r in DRAW_RANGES}
    return {"n": stored["n"], "controllers": tuple(stored["controllers"]), **ranges,
            "seed": stored["seed"], "lanes": stored["lanes"]}  # fmt: skip

"""Controllers of a study: built-in names, controller objects and factories.

A study (:func:`mwip.studies.montecarlo.run`, :func:`mwip.studies.reproduce.run_study`) takes a list
whose items are

- a built-in name (:data:`mwip.control.catalog.CONTROLLERS`), designed by
  :func:`mwip.sim.protocol.make_controller` on the nominal robot;
- a compiled controller object (:class:`mwip.control.CompiledController`), used as it is
  (named by its ``name``);
- ``(name, controller)``: any controller object (a Python one with ``reset``/``step``, or
  a compiled one under another name);
- ``(name, factory)``: ``factory(params, protocol) -> controller``, called with the robot
  parameters the controller is designed on (in a Monte Carlo study each drawn robot's own
  parameters, so "design an LQR per robot" is ``("lqr-per-robot", lambda p, pr:
  LQR.design(p, sampling_period=pr.sampling_period, torque_limit=pr.torque_limit))``;
  in the reproduction study the case's nominal robot);
- a :class:`StudyController` built directly;
- a reference ``"MODULE:ATTR"`` (``"mypkg.ctrl:MyController"``; ATTR may be dotted), the
  way the command line names a controller of the user's: the module is imported and ATTR
  is taken as a pair's second item would be (a controller object, a factory, or a class,
  which is a factory: ``cls(params, protocol)``). The entry is named by the reference, so a
  study resumed from its stored names finds the same controller.

What identifies an entry in a study's identity (what ``resume`` checks): a built-in name
by its name and gains; a compiled object by a hash of its configuration array (gains,
nominal model, limits); a Python object or a factory by the NAME the user gave it only.
Resuming a study trusts that a Python controller or factory of the same name computes
the same thing; give it a new name when you change it.
"""

from __future__ import annotations

import hashlib
import importlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from mwip.control.base import CompiledController
from mwip.control.catalog import ALL_CONTROLLERS as CONTROLLERS
from mwip.control.numba_controller import NumbaController
from mwip.errors import ParameterError
from mwip.sim.protocol import make_controller

__all__ = ["StudyController", "study_controller", "study_controllers", "resolve_reference",
           "is_reference", "REFERENCE_FORMS", "KIND_BUILTIN", "KIND_OBJECT",
           "KIND_FACTORY"]  # fmt: skip

KIND_BUILTIN, KIND_OBJECT, KIND_FACTORY = "builtin", "object", "factory"


#: What a ``MODULE:ATTR`` reference may name, as the errors and the CLI's help say it.
REFERENCE_FORMS = "a controller object, a factory(params, protocol) or a class called so"


def _is_controller(obj) -> bool:
    if isinstance(obj, type):  # a class has reset/step too: it is a factory, not an object
        return False
    return callable(getattr(obj, "reset", None)) and callable(getattr(obj, "step", None))


def _unknown(name: str) -> str:
    return (
        f"unknown controller {name!r}; choose from: {', '.join(CONTROLLERS)}, or give "
        f"MODULE:ATTR naming {REFERENCE_FORMS}"
    )


def is_reference(text: str) -> bool:
    """Whether ``text`` names a controller as ``MODULE:ATTR`` (not a built-in name).

    Parameters
    ----------
    text : str
        A controller as given.
    """
    return ":" in text


def resolve_reference(text: str):
    """Return the object that the reference ``"MODULE:ATTR"`` names.

    Parameters
    ----------
    text : str
        ``MODULE:ATTR``: an importable module and an attribute of it (dotted for nested
        ones, ``mypkg.ctrl:Designs.lqr``).

    Returns
    -------
    object
        The attribute (classified by the caller, :func:`study_controller`).

    Raises
    ------
    ParameterError
        One line naming the reference: a malformed reference, a module that cannot be
        imported (and why), a missing attribute.
    """
    module_name, _, attr = text.partition(":")
    module_name, attr = module_name.strip(), attr.strip()
    if not module_name or not attr or ":" in attr:
        raise ParameterError(
            f"controller {text!r}: write a reference as MODULE:ATTR (e.g. mypkg.ctrl:MyController)"
        )
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # the user's module: any error it raises on import is reported
        why = " ".join(str(exc).split()) or "no message"
        raise ParameterError(
            f"controller {text!r}: cannot import module {module_name!r} "
            f"({type(exc).__name__}: {why})"
        ) from None
    target = module
    for part in attr.split("."):
        try:
            target = getattr(target, part)
        except AttributeError:
            raise ParameterError(
                f"controller {text!r}: module {module_name!r} has no attribute {attr!r}"
            ) from None
    return target


def _classified(name: str, target, where: str) -> StudyController:
    """Return the entry for ``target`` under ``name``: a controller object, or a factory."""
    if _is_controller(target):
        return StudyController(name, KIND_OBJECT, target)
    if callable(target):  # a factory, or a class (called like one)
        return StudyController(name, KIND_FACTORY, target)
    raise ParameterError(
        f"controller {name!r}: {where} is of type {type(target).__name__}, not {REFERENCE_FORMS}"
    )


@dataclass(frozen=True, eq=False)
class StudyController:
    """One controller of a study, checked on construction.

    Parameters
    ----------
    name : str
        The name the study's rows carry (for ``builtin``, a name of the catalogue).
    kind : {"builtin", "object", "factory"}
        ``builtin``: ``name`` from the catalogue; ``object``: ``target`` is the
        controller; ``factory``: ``target(params, protocol)`` builds it.
    target : controller or callable, optional
        The controller object or the factory (unused for ``builtin``).
    """

    name: str
    kind: str = KIND_BUILTIN
    target: Any = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ParameterError(f"controller name {self.name!r}: must be a non-empty string")
        if self.kind == KIND_BUILTIN:
            if self.name not in CONTROLLERS:
                raise ParameterError(_unknown(self.name))
        elif self.kind == KIND_OBJECT:
            if not _is_controller(self.target):
                raise ParameterError(
                    f"controller {self.name!r}: {self.target!r} has no reset()/step() methods"
                )
        elif self.kind == KIND_FACTORY:
            if not callable(self.target):
                raise ParameterError(f"controller {self.name!r}: the factory is not callable")
        else:
            raise ParameterError(
                f"controller {self.name!r}: kind {self.kind!r}; choose builtin, object or factory"
            )

    @property
    def compiled(self) -> bool:
        """Whether one compiled configuration serves every run (built-in or compiled object).

        The study runs such a controller in the batch kernel.
        """
        return self.kind == KIND_BUILTIN or isinstance(
            self.target, (CompiledController, NumbaController)
        )

    def identity(self) -> dict:
        """Return what identifies this entry's results (JSON-ready; module docstring)."""
        if self.kind == KIND_BUILTIN:
            return {"kind": KIND_BUILTIN}
        if isinstance(self.target, CompiledController):
            digest = hashlib.sha256(self.target.config.tobytes()).hexdigest()[:16]
            return {"kind": "compiled", "config_sha256": digest}
        if isinstance(self.target, NumbaController):
            return self.target.identity()
        # A Python object or factory: only its name identifies it (documented).
        return {"kind": self.kind, "python": True}

    def build(self, case, protocol, params=None):
        """Return the controller for ``case`` under ``protocol``.

        Parameters
        ----------
        case : Case
            The case run; a built-in is designed on ``case.nominal``.
        protocol : Protocol
            The study's protocol (sampling period, torque limit, gains, motors).
        params : RobotParams, optional
            The robot a factory is called with (default ``case.nominal``).

        Returns
        -------
        controller
            The built-in as designed, the object itself, or what the factory returned.
        """
        if self.kind == KIND_BUILTIN:
            return make_controller(self.name, case, protocol)
        if self.kind == KIND_OBJECT:
            return self.target
        controller = self.target(case.nominal if params is None else params, protocol)
        if not _is_controller(controller):
            raise ParameterError(
                f"controller {self.name!r}: its factory returned {controller!r}, which has "
                "no reset()/step() methods"
            )
        return controller


def study_controller(item) -> StudyController:
    """Return the entry of one controller ``item`` (see the module docstring), checked.

    The one classification of what a study, and every command of the command line, may be
    given as a controller.

    Parameters
    ----------
    item : str, controller, tuple or StudyController
        A built-in name, a ``MODULE:ATTR`` reference, a compiled controller object, a
        ``(name, controller or factory)`` pair, or an entry.

    Returns
    -------
    StudyController
    """
    if isinstance(item, StudyController):
        return item
    if isinstance(item, str):
        text = item.strip()
        if is_reference(text):
            return _classified(text, resolve_reference(text), text.partition(":")[2].strip())
        return StudyController(text)
    if isinstance(item, (CompiledController, NumbaController)):
        return StudyController(item.name, KIND_OBJECT, item)
    if isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str):
        name, target = item
        return _classified(name, target, repr(target))
    if _is_controller(item):
        raise ParameterError(
            f"controller {item!r}: a Python controller needs a name; pass (name, controller)"
        )
    raise ParameterError(
        f"controllers: {item!r} is not a controller; give a name from "
        f"{', '.join(CONTROLLERS)}, a MODULE:ATTR reference, a controller object, or a "
        "(name, controller or factory) pair"
    )


def study_controllers(
    controllers: Iterable | Mapping | str | None, default: Iterable[str] = ()
) -> tuple[StudyController, ...]:
    """Return the entries of ``controllers`` (see the module docstring), checked.

    Parameters
    ----------
    controllers : sequence, mapping, str or None
        Built-in names and ``MODULE:ATTR`` references (or one comma-separated string of
        them), controller objects,
        ``(name, controller or factory)`` pairs, :class:`StudyController` items, or a
        mapping of names to controllers or factories; None: ``default``.
    default : sequence of str
        The built-in names used when ``controllers`` is None.

    Returns
    -------
    tuple of StudyController
        At least one, names unique.
    """
    if controllers is None:
        controllers = tuple(default)
    if isinstance(controllers, str):
        controllers = [c.strip() for c in controllers.split(",") if c.strip()]
    elif isinstance(controllers, Mapping):
        controllers = list(controllers.items())
    elif isinstance(controllers, (CompiledController, NumbaController, StudyController)):
        controllers = [controllers]
    try:
        items = list(controllers)
    except TypeError:
        raise ParameterError(
            f"controllers = {controllers!r}: must be a list of names, controller objects or "
            f"(name, controller) pairs; the built-in names are {', '.join(CONTROLLERS)}"
        ) from None
    entries = tuple(study_controller(item) for item in items)
    if not entries:
        raise ParameterError(f"controllers: give at least one of {', '.join(CONTROLLERS)}")
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise ParameterError(f"controllers {', '.join(names)}: each name may appear only once")
    return entries


Factory = Callable[..., Any]

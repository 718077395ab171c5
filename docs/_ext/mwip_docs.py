"""Reference pages generated from the code at build time, so that they cannot drift.

- ``reference/api/<package>.rst``: every name of every public module's ``__all__``
  (a name is documented in the module that defines it; a module that re-exports it
  links there);
- ``reference/cli.rst``: every command of :func:`mwip.cli.parser.build_parser`,
  subcommands included, from the parser itself;
- ``reference/schema.rst``: every key of a scenario file from
  :data:`mwip.sim.protocol.SCENARIO_KEYS`, the table the reader validates with.

A reference to a public alias (``mwip.RobotParams``) resolves to the object's
documented home (``mwip.plant.params.RobotParams``).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import math
import pkgutil
import re
import types
from pathlib import Path

import mwip

OUT = Path(__file__).resolve().parents[1] / "reference"
GENERATED = ("api", "cli.rst", "schema.rst")


def _write(path: Path, text: str) -> None:
    """Write only when changed, so that Sphinx rebuilds only what changed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def _public(name: str) -> bool:
    return not any(part.startswith("_") for part in name.split("."))


def public_modules(package: types.ModuleType) -> list[types.ModuleType]:
    """Return the package and its public modules; for ``mwip`` itself, its plain modules only."""
    out = [package]
    if package.__name__ == "mwip":
        infos = [i for i in pkgutil.iter_modules(package.__path__, "mwip.") if not i.ispkg]
    else:
        infos = list(pkgutil.walk_packages(package.__path__, package.__name__ + "."))
    for info in infos:
        if _public(info.name):
            out.append(importlib.import_module(info.name))
    return out


def packages() -> list[types.ModuleType]:
    """``mwip`` and each of its public subpackages."""
    out = [mwip]
    for info in pkgutil.iter_modules(mwip.__path__, "mwip."):
        if info.ispkg and _public(info.name) and info.name != "mwip.data":
            out.append(importlib.import_module(info.name))
    return out


_HOMES: dict[int, str] = {}


def homes() -> dict[int, str]:
    """``id(obj)`` -> the dotted name under which each public object is documented.

    An object's home is the public module that defines it and lists it in ``__all__``;
    for an object of a private module, the first public module (package first) that
    lists it.
    """
    if _HOMES:
        return _HOMES
    listed = []
    for pkg in packages():
        for module in public_modules(pkg):
            for name in getattr(module, "__all__", ()):
                obj = getattr(module, name)
                if not isinstance(obj, types.ModuleType):
                    listed.append((module, name, obj))
    for module, name, obj in listed:
        if getattr(obj, "__module__", None) == module.__name__:
            _HOMES.setdefault(id(obj), f"{module.__name__}.{name}")
    for module, name, obj in listed:
        _HOMES.setdefault(id(obj), f"{module.__name__}.{name}")
    return _HOMES


def home(obj) -> str | None:
    """Return the dotted name under which ``obj`` is documented, or None."""
    return homes().get(id(obj))


def _title(text: str, char: str = "=") -> str:
    return f"{text}\n{char * len(text)}\n\n"


def _kind(obj) -> str:
    if inspect.isclass(obj):
        return "autoclass"
    if callable(obj):
        return "autofunction"
    return "autodata"


def api_page(package: types.ModuleType) -> str:
    """Return the reference page of one package: each module, each name of its ``__all__``."""
    text = _title(f"``{package.__name__}``")
    text += f".. automodule:: {package.__name__}\n   :no-members:\n\n"
    for module in public_modules(package):
        if module is not package and module.__name__.count(".") > package.__name__.count(".") + 1:
            pass
        names = list(getattr(module, "__all__", ()))
        if not names:
            continue
        own, elsewhere = [], []
        for name in names:
            obj = getattr(module, name)
            if isinstance(obj, types.ModuleType):
                elsewhere.append((name, f":mod:`{obj.__name__}`"))
            elif home(obj) in (None, f"{module.__name__}.{name}"):
                own.append(name)
            else:
                elsewhere.append((name, f":py:obj:`{home(obj)}`"))
        if module is not package:
            text += _title(f"``{module.__name__}``", "-")
            text += f".. automodule:: {module.__name__}\n   :no-members:\n\n"
        if elsewhere:
            text += "Also exported here:\n\n"
            text += "".join(f"- ``{name}``: {where}\n" for name, where in elsewhere) + "\n"
        for name in own:
            obj = getattr(module, name)
            kind = _kind(obj)
            text += f".. {kind}:: {module.__name__}.{name}\n"
            if kind == "autodata":
                text += "   :no-value:\n"
            text += "\n"
    return text


def _commands(parser: argparse.ArgumentParser, prefix: str):
    """Every (prog, parser, help) of the tree below ``parser``, depth first."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield f"{prefix} {name}", sub, helps.get(name) or ""
                yield from _commands(sub, f"{prefix} {name}")


def cli_page() -> str:
    """Every command's help, as ``mwip COMMAND --help`` prints it."""
    import os

    from mwip.cli.parser import build_parser

    os.environ["COLUMNS"] = "92"
    parser = build_parser()
    text = _title("Command line: ``mwip``")
    text += (
        "Generated from the ``mwip`` argument parser (:func:`mwip.cli.parser.build_parser`)"
        " when this manual was built: the text below is what ``--help`` prints.\n\n"
    )
    text += _title("``mwip``", "-") + _TEXT + _indent(parser.format_help()) + "\n"
    for prog, sub, help_ in _commands(parser, "mwip"):
        depth = prog.count(" ")
        text += _title(f"``{prog}``", "-" if depth == 1 else "~")
        if help_:
            text += help_.strip().rstrip(".") + ".\n\n"
        text += _TEXT + _indent(sub.format_help()) + "\n"
    return text


_TEXT = ".. code-block:: text\n\n"


def _indent(block: str) -> str:
    return "".join(f"    {line}\n" if line.strip() else "\n" for line in block.splitlines())


def _row(*cells: str) -> str:
    first, *rest = cells
    return f"   * - {first}\n" + "".join(f"     - {c}\n" for c in rest)


_HEAD = ".. list-table::\n   :header-rows: 1\n   :widths: 22 10 12 16 40\n\n" + _row(
    "key", "type", "unit", "default", "allowed, meaning"
)
_SLOPE_ROW = _row("``slope_deg``", "number", "deg", "``0``", "in (-90, 90); [robot] only")


def _robot_rows(slope: bool) -> str:
    """Return the [robot] keys: the fields of RobotParams, their units and the reference values."""
    import dataclasses

    from mwip.plant.params import PARAM_UNITS, RobotParams

    reference = RobotParams.reference()
    text = _HEAD
    for f in dataclasses.fields(RobotParams):
        text += _row(
            f"``{f.name}``", "number", PARAM_UNITS.get(f.name) or "--",
            f"``{getattr(reference, f.name):.6g}``",
            "checked by :class:`mwip.RobotParams` (plausible ranges, consistency)",
        )  # fmt: skip
    return text + (_SLOPE_ROW if slope else "") + "\n"


def _controller_rows() -> str:
    """Return the [controller.*] keys, from the tables of :mod:`mwip.control.gains`."""
    from mwip.control.gains import DSC_KEYS, LQR_KEYS, TUNABLE, DSCSettings

    dsc = DSCSettings()

    text = "Tables: " + ", ".join(f"``[controller.{n}]``" for n in TUNABLE) + ".\n\n" + _HEAD
    for key, name in DSC_KEYS.items():
        unit = "1/s" if key.endswith("_per_s") else "s"
        text += _row(f"``{key}``", "number", unit, f"``{getattr(dsc.gains, name):g}``",
                     f"gain ``{name}`` of :class:`mwip.control.DSCGains`")  # fmt: skip
    text += _row("``x_inv``", "number or 3 numbers", "--", f"``{dsc.x_inv[0]:g}``",
                 "the NDO's X^-1 (its diagonal); ``[controller.dscndo]``")  # fmt: skip
    about = {
        "Q": "4x4 weight on [theta, psi_dot, theta_dot, alpha_dot]",
        "R": "2x2 weight on [u_r, u_l]",
        "K": "2x4 gain, u = K x, instead of Q and R",
    }
    for key in LQR_KEYS:
        default = {"Q": "5 I4", "R": "25 I2"}.get(key, "--")
        text += _row(f"``{key}``", "matrix", "--", default,
                     f"{about.get(key, '')}; ``[controller.lqr]``")  # fmt: skip
    return text + "\n"


def schema_page() -> str:
    """Return every scenario-file key: table, key, type, unit, default, allowed values."""
    from mwip.plant.robots import ROBOTS
    from mwip.sim.protocol import SCENARIO_KEYS, SCENARIO_TABLES, key_default

    extra = {"robot": _robot_rows(True), "nominal": _robot_rows(False),
             "controller": _controller_rows(), "montecarlo": _montecarlo_rows()}  # fmt: skip
    text = _title("Scenario files: every key")
    text += (
        "A scenario file is TOML. Every table and key is optional; an unknown table or "
        "key is an error, and so is a value outside its range (the error names the file, "
        "the table, the key, the value and what is allowed). Defaults are the "
        "reproduction protocol's (``mwip/data/paper_protocol.toml``). Each key's unit is "
        "stated below; where a key name ends in a unit (``_deg``, ``_s``, ``_V``) that is "
        "the unit, but not every key's name carries one (``duration`` is in s). "
        "This page is generated from :data:`mwip.sim.protocol.SCENARIO_KEYS`, the table "
        "the reader (:func:`mwip.load_protocol`) validates with, and from the tables of "
        ":class:`mwip.RobotParams` and :mod:`mwip.control.gains`.\n\n"
    )
    for table, about in SCENARIO_TABLES.items():
        rows = [k for k in SCENARIO_KEYS if k.table == table]
        text += _title(f"``[{table}]``" if table != "push" else "``[[push]]``", "-")
        text += about.strip() + "\n\n"
        if rows:
            text += _HEAD
        for k in rows:
            allowed = k.allowed_text
            if (k.table, k.key) == ("protocol", "robot"):
                allowed = "one of " + ", ".join(f"``{n!r}``" for n in ROBOTS) + "; " + allowed
            text += _row(f"``{k.key}``", k.kind_text, k.unit or "--", key_default(k), allowed)
        text += "\n" + extra.get(table, "")
    return text


def _montecarlo_rows() -> str:
    """Return the [montecarlo] keys, from :data:`mwip.studies.montecarlo.DRAW_RANGES`.

    What each key allows is its own check's: the end of the error it raises for NaN.
    """
    from mwip.errors import ParameterError
    from mwip.studies.montecarlo import DRAW_RANGES

    text = _HEAD
    for r in DRAW_RANGES:
        try:
            r.check(math.nan, r.key)
        except ParameterError as e:
            allowed = re.sub(r"^(lie |be )", "", str(e).split(": must ", 1)[-1])
        else:  # a check that takes NaN is a bug of the check
            raise RuntimeError(f"DRAW_RANGES {r.key}: its check accepts NaN")
        pair = isinstance(r.default, tuple)
        default = f"``[{r.default[0]:g}, {r.default[1]:g}]``" if pair else f"``{r.default:g}``"
        text += _row(f"``{r.key}``", "2 numbers" if pair else "number", r.unit, default,
                     f"{allowed}; {r.means}; option ``{r.option}`` wins over the file")  # fmt: skip
    return text + "\n"


def generate(app) -> None:
    """Write the generated reference pages (Sphinx's ``builder-inited``)."""
    pkgs = packages()
    index = _title("API") + (
        "Every public name, package by package, in the order of the layers "
        "(:doc:`/architecture`): each module's ``__all__``, generated when this manual "
        "was built.\n\n.. toctree::\n   :maxdepth: 1\n\n"
    )
    for pkg in pkgs:
        _write(OUT / "api" / f"{pkg.__name__}.rst", api_page(pkg))
        index += f"   {pkg.__name__}\n"
    _write(OUT / "api" / "index.rst", index)
    _write(OUT / "cli.rst", cli_page())
    _write(OUT / "schema.rst", schema_page())


def _lookup(target: str, module: str | None, klass: str | None):
    """Where ``target`` (seen from ``module`` and ``klass``) is documented.

    Returns ``(home, rest)``: the documented dotted name and the attribute path after it;
    ``("", [])`` for a name of a private module (shown as code, without a link);
    ``(None, None)`` when ``target`` names nothing.
    """
    parts = target.lstrip("~.").split(".")
    starts: list = []
    if module:
        base = importlib.import_module(module)
        if klass:
            starts.append(getattr(base, klass.split(".")[0], None))
        starts.append(base)
        pkg = module
        while "." in pkg:  # the enclosing packages: a name the package exports
            pkg = pkg.rsplit(".", 1)[0]
            starts.append(importlib.import_module(pkg))
    for cut in range(len(parts), 0, -1):
        try:
            starts.append(importlib.import_module(".".join(parts[:cut])))
            starts[-1] = (starts[-1], parts[cut:])
            break
        except ImportError:
            continue
    for start in starts:
        obj, rest = start if isinstance(start, tuple) else (start, parts)
        if obj is None:
            continue
        for i, part in enumerate(rest):
            owner, obj = obj, getattr(obj, part, None)
            if obj is None:
                break
            if inspect.isclass(owner):
                # an attribute: documented on the class of the MRO that defines it
                for cls in owner.__mro__:
                    if part in vars(cls):
                        where = home(cls)
                        if where is not None:
                            return where, rest[i:]
                        if not _public(cls.__module__):
                            return "", []
                break
            where = home(obj)
            if where is not None:
                return where, rest[i + 1 :]
            defined = getattr(obj, "__module__", None) or getattr(owner, "__name__", "")
            if not inspect.ismodule(obj) and not _public(str(defined)):
                return "", []
        else:
            if inspect.ismodule(obj):
                return obj.__name__, []
    return None, None


def resolve_alias(app, env, node, contnode):
    """Resolve a reference through the name's documented home.

    ``mwip.RobotParams``, ``RobotParams`` seen from a module that imports it, or
    ``Protocol.motor_drive`` resolve to where the object is documented. A reference to
    a private module or name (``mwip.sim._kernels``) is shown as code without a link:
    the manual documents the public API only.
    """
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    where, rest = _lookup(target, node.get("py:module"), node.get("py:class"))
    if where == "":
        return contnode
    if where is not None:
        new = ".".join([where, *rest])
        if new != target:
            found = env.get_domain("py").resolve_xref(
                env, node["refdoc"], app.builder, node["reftype"], new, node, contnode
            )
            if found is not None:
                return found
    if any(part.startswith("_") and not part.startswith("__") for part in target.split(".")):
        return contnode
    return None


def drop_type_docstring(app, what, name, obj, options, lines):
    """Give a module constant without a ``#:`` comment no docstring, not its type's."""
    if what != "data" or inspect.ismodule(obj) or inspect.isclass(obj) or callable(obj):
        return
    from sphinx.pycode import ModuleAnalyzer

    module, _, attr = name.rpartition(".")
    try:
        documented = ("", attr) in ModuleAnalyzer.for_module(module).find_attr_docs()
    except Exception:  # noqa: BLE001 - no source to read: keep what autodoc found
        return
    if not documented:
        lines.clear()


#: ``|x|`` written in plain text (an absolute value): a name between bars, outside any
#: backquotes, that reST would otherwise read as an undefined substitution.
_BARS = re.compile(r"(?<![`|\w])\|([\w(](?:[^|`]*?[^\s|`])?)\|(?![`|\w])")


def literal_bars(app, what, name, obj, options, lines):
    """Show an absolute value ``|x|`` in a docstring as written, not as a substitution."""
    for i, line in enumerate(lines):
        row = line.strip()
        if "|" in row and not row.startswith("+") and not (row[0] == row[-1] == "|"):
            parts = line.split("``")
            # Only the parts outside double backquotes (even indices) are rewritten.
            parts[::2] = [_BARS.sub(r"``|\1|``", part) for part in parts[::2]]
            lines[i] = "``".join(parts)


def setup(app):
    """Register the generator and the alias resolver."""
    app.connect("builder-inited", generate)
    app.connect("autodoc-process-docstring", drop_type_docstring, priority=100)
    app.connect("autodoc-process-docstring", literal_bars, priority=200)
    app.connect("missing-reference", resolve_alias)
    return {"parallel_read_safe": True, "parallel_write_safe": True}

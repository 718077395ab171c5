"""The public API documents itself (as python-control's ``docstrings_test.py``).

Every public function and class reachable from a public module's ``__all__`` has a
docstring, and a numpydoc ``Parameters`` section, where one exists, names every
parameter of the signature (a class's section: those of its constructor). A docstring
without a ``Parameters`` section is not checked for parameters: short helpers say what
their arguments are in a sentence.
"""

from __future__ import annotations

import importlib
import inspect
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "mwip"


def _public_modules() -> list[str]:
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        if any(p.startswith("_") for p in parts) or parts[-1] == "__main__":
            continue
        names.append(".".join(parts))
    return names


def _documented_parameters(doc: str) -> list[str] | None:
    """Names of the numpydoc ``Parameters`` section of ``doc``; None without one."""
    lines = inspect.cleandoc(doc).splitlines()
    for i in range(len(lines) - 1):
        if lines[i].strip() == "Parameters" and re.fullmatch(r"\s*-{3,}\s*", lines[i + 1]):
            indent = len(lines[i]) - len(lines[i].lstrip())
            break
    else:
        return None
    names: list[str] = []
    for j in range(i + 2, len(lines)):
        line = lines[j]
        if j + 1 < len(lines) and re.fullmatch(r"\s*-{3,}\s*", lines[j + 1]):
            break  # the next section's title
        if not line.strip() or len(line) - len(line.lstrip()) != indent:
            continue  # a blank line or a description
        head = line.split(" : ", 1)[0].strip()
        names += [n.strip().lstrip("*") for n in head.split(",")]
    return names


def _members(cls) -> dict[str, object]:
    """The public methods and properties ``cls`` defines itself."""
    out = {}
    for attr, member in vars(cls).items():
        if attr.startswith("_"):
            continue
        if isinstance(member, (classmethod, staticmethod)):
            member = member.__func__
        if isinstance(member, property):
            member = member.fget
        if inspect.isfunction(member):
            out[attr] = member
    return out


def _public_objects() -> dict[str, dict[str, object]]:
    """{module: {qualified name: object}} of the public API, each object once."""
    seen: set[int] = set()
    found: dict[str, dict[str, object]] = {}
    for modname in _public_modules():
        module = importlib.import_module(modname)
        objects = found.setdefault(modname, {})
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if not (inspect.isfunction(obj) or inspect.isclass(obj)) or id(obj) in seen:
                continue
            seen.add(id(obj))
            objects[f"{modname}.{name}"] = obj
            if inspect.isclass(obj):
                for attr, member in _members(obj).items():
                    objects[f"{modname}.{name}.{attr}"] = member
    return found


BY_MODULE = _public_objects()
OBJECTS = {q: obj for objects in BY_MODULE.values() for q, obj in objects.items()}


def _signature_parameters(obj) -> list[str]:
    target = obj.__init__ if inspect.isclass(obj) else obj
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):  # pragma: no cover - builtins
        return []
    return [n for n in sig.parameters if n not in ("self", "cls")]


def test_the_public_api_is_found():
    assert "mwip.control.LQR" in OBJECTS
    assert "mwip.codegen.exact.export_c" in OBJECTS
    assert "mwip.control.LQR.design" in OBJECTS


@pytest.mark.parametrize("module", sorted(BY_MODULE))
def test_public_objects_have_docstrings(module):
    missing = [q for q, obj in BY_MODULE[module].items() if not inspect.getdoc(obj)]
    assert not missing, "no docstring: " + ", ".join(missing)


@pytest.mark.parametrize("module", sorted(BY_MODULE))
def test_parameters_sections_name_every_parameter(module):
    problems = []
    for qualname, obj in BY_MODULE[module].items():
        documented = _documented_parameters(obj.__doc__ or "")
        if documented is None:
            continue  # no Parameters section: nothing to check
        missing = [p for p in _signature_parameters(obj) if p not in documented]
        if missing:
            problems.append(f"{qualname} misses {', '.join(missing)}")
    assert not problems, "Parameters sections: " + "; ".join(problems)


def test_the_section_parser():
    doc = """Summary.

    Parameters
    ----------
    a : float
        Text that mentions b : not a parameter.
    b, c
        Two at once.
    **kwargs : dict
        More.

    Returns
    -------
    x : float
    """
    assert _documented_parameters(doc) == ["a", "b", "c", "kwargs"]
    assert _documented_parameters("Summary without sections.") is None

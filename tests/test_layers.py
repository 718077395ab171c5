"""The package's layers, checked on every import statement of every module.

One table says which package may import which: a module may import modules of its own
layer and of the layers below it, never above. Every import statement counts, at module
level or inside a function, under ``if TYPE_CHECKING`` or not; there are no exemptions.
docs/architecture.md explains each layer's job.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "mwip"

#: Lowest first. A module of layer i may import layers 0..i only.
LAYERS = (
    (
        "mwip.errors",
        "mwip._validate",
        "mwip._files",
        "mwip._numba_cache",
        "mwip._version",
        "mwip._gym",
    ),
    ("mwip.plant",),
    ("mwip.control",),
    ("mwip.sim",),
    ("mwip.analysis",),
    ("mwip.mujoco",),
    ("mwip.identify",),
    ("mwip.codegen",),
    ("mwip.viz",),
    ("mwip.studies",),
    ("mwip.firmware",),
    ("mwip.envs",),
    ("mwip.app",),
    ("mwip.cli",),
    ("mwip", "mwip.__main__"),
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer_of(module: str) -> int:
    best, where = -1, None
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            hit = module == prefix or (prefix != "mwip" and module.startswith(prefix + "."))
            if hit and len(prefix) > best:
                best, where = len(prefix), i
    if where is None:
        raise AssertionError(f"{module} is on no layer of LAYERS: add it there")
    return where


def imports_of(module: str) -> list[tuple[int, str, list[str]]]:
    """(line, imported module, imported names) of every import statement in ``module``."""
    path = MODULES[module]
    is_package = path.name == "__init__.py"
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "mwip":
                    found.append((node.lineno, alias.name, []))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "mwip":
                continue
            names = [a.name for a in node.names]
            submodules = [n for n in names if f"{target}.{n}" in MODULES]
            for name in submodules:  # ``from mwip.x import submodule`` imports the submodule
                found.append((node.lineno, f"{target}.{name}", []))
            if len(submodules) < len(names):  # and names from the package's __init__
                found.append((node.lineno, target, [n for n in names if n not in submodules]))
    return found


def test_every_module_is_on_a_layer():
    for module in MODULES:
        layer_of(module)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_import_runs_up_the_layers(module):
    mine = layer_of(module)
    for line, target, _ in imports_of(module):
        theirs = layer_of(target)
        assert theirs <= mine, (
            f"{MODULES[module].relative_to(SRC.parent)}:{line}: {module} (layer {mine}, "
            f"{LAYERS[mine][0]}) imports {target} (layer {theirs}, {LAYERS[theirs][0]})"
        )


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for module in MODULES:
        deps = set()
        for _, target, _names in imports_of(module):
            while target not in MODULES and "." in target:
                target = target.rsplit(".", 1)[0]
            if target != module:
                deps.add(target)
        graph[module] = deps
    return graph


def test_no_import_circles():
    """No circle through any import statement (a package's ``__init__`` counts as the
    package: ``from mwip.control import X`` depends on ``mwip/control/__init__.py``)."""
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m) :] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (cycle := visit(n)):
            raise AssertionError("import circle: " + " -> ".join(cycle))


def test_private_names_stay_in_their_file():
    """An underscore name is used only in the file that defines it: what a package
    shares internally lives in a ``_module.py`` with plain names."""
    offenders = []
    for module in MODULES:
        for line, target, names in imports_of(module):
            private = [n for n in names if n.startswith("_") and f"{target}.{n}" not in MODULES]
            if private:
                offenders.append(f"{module}:{line} takes {', '.join(private)} from {target}")
        offenders += _private_attributes(module)
    assert not offenders, "\n".join(offenders)


def _private_attributes(module: str) -> list[str]:
    """``alias._name`` where ``alias`` is another mwip module bound by an import."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in MODULES and a.asname:
                    aliases[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                if f"{node.module}.{a.name}" in MODULES:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
    found = []
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and aliases[node.value.id] != module
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
        ):
            found.append(f"{module}:{node.lineno} uses {aliases[node.value.id]}.{node.attr}")
    return found


def test_the_architecture_page_shows_every_module_and_the_layer_order():
    """docs/architecture.md lists every module of the package in its tree and the layers
    in the order of :data:`LAYERS`."""
    page = (SRC.parent / "docs" / "architecture.md").read_text()
    tree = page.split("```text", 1)[1].split("```", 1)[0]
    listed, stack = set(), []
    for line in tree.strip("\n").split("\n")[1:]:  # under the "mwip/" line
        depth = (len(line) - len(line.lstrip(" "))) // 2
        name = line.split()[0]
        stack[depth - 1 :] = [name.rstrip("/")]
        if name.endswith(".py"):
            listed.add(".".join(["mwip", *stack[:-1], name[:-3]]))
        else:
            listed.add(".".join(["mwip", *stack]))
    wanted = {m for m in MODULES if m not in ("mwip",)}
    wanted = {m.replace(".__init__", "") for m in wanted}
    assert sorted(wanted - listed) == [], "missing from docs/architecture.md's tree"
    assert sorted(listed - wanted) == [], "listed in docs/architecture.md but not in the package"
    rows = [
        ln for ln in page.split("\n") if ln.startswith("| ") and ln.split("|")[1].strip().isdigit()
    ]
    assert [int(r.split("|")[1]) for r in rows] == list(range(len(LAYERS)))
    for row, prefixes in zip(rows, LAYERS, strict=True):
        for prefix in prefixes:
            assert f"`{prefix}`" in row or f"`{prefix.removeprefix('mwip.')}`" in row, (prefix, row)

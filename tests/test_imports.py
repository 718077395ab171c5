"""The package's modules import each other without circles at module level, and the
layers stay in order even through imports inside functions: the library never imports
the command line, and figures never import the studies that draw them."""

import ast
from pathlib import Path

import mwip

ROOT = Path(mwip.__file__).resolve().parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph(*, lazy_too: bool) -> dict[str, set[str]]:
    modules = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        tree = ast.parse(path.read_text(encoding="utf-8"))
        lazy = {
            id(n)
            for f in ast.walk(tree)
            if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
            for n in ast.walk(f)
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
                candidates = [target] + [f"{target}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                candidates = [a.name for a in node.names]
            else:
                continue
            for c in candidates:
                if id(node) in lazy and not lazy_too:
                    continue
                if c in modules and c != name:
                    graph[name].add(c)
    return graph


def _cycle(graph):
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            # A package's __init__ re-exporting its own submodules is not a circle.
            if m.startswith(n + ".") or n.startswith(m + "."):
                continue
            if state.get(m) == 1:
                return stack[stack.index(m) :] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_no_import_circles_at_module_level():
    cycle = _cycle(_graph(lazy_too=False))
    assert cycle is None, " -> ".join(cycle)


def test_layers_even_through_lazy_imports():
    graph = _graph(lazy_too=True)
    for name, deps in graph.items():
        if name not in ("mwip.cli.commands", "mwip.__main__") and not name.endswith(("cli", "_cli")):
            assert "mwip.cli.commands" not in deps, f"{name} imports the command line"
    assert "mwip.studies.reproduce" not in graph["mwip.viz.figures"]
    assert "mwip.cli.commands" not in graph["mwip.studies.montecarlo"]

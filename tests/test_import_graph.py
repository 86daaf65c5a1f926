"""The house keeps its shape: imports go one way (no module circle, no package circle, no layer
reaching up), the command line is imported by nothing but itself, and every file stays readable.

The graph counts every import, at module level or inside a function (a lazy import is still a
dependency: it only moves the failure to run time)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "envs", "agents", "certify", "proofs_checks")

# lower layers never import higher ones; equal ranks do not import each other
LAYERS = {
    "common": 0,
    "envs": 1,
    "agents": 2,
    "certify.user_input": 3,
    "certify.spread_text": 3,
    "certify.stats": 4,
    "certify.reach": 4,
    "certify.attacks": 5,
    "proofs_checks": 5,
    "certify.runner": 6,
    "certify.bounds": 7,
    "certify.smoothing": 8,
    "certify.monitor": 9,
    "certify.foreign": 10,
    "certify.report": 10,
    "certify.cli": 11,
    "certify.__main__": 12,
    "certify": 3,  # its __init__: a docstring
}
MAX_LINES = 400
MAX_TOP_LEVEL = 10


def _modules() -> dict[str, tuple[Path, bool]]:
    mods = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            mods[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    return mods


def _imported(tree: ast.AST, name: str, is_pkg: bool) -> set[str]:
    """Every dotted name an import statement of the module names (relative ones resolved)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = name.split(".") if is_pkg else name.split(".")[:-1]
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(parts + ([node.module] if node.module else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph = {}
    for name, (path, is_pkg) in mods.items():
        targets = set()
        for dotted in _imported(ast.parse(path.read_text()), name, is_pkg):
            parts = dotted.split(".")
            for i in range(len(parts), 0, -1):  # the longest prefix that is one of ours
                cand = ".".join(parts[:i])
                if cand in mods:
                    if cand != name:
                        targets.add(cand)
                    break
        graph[name] = targets
    return graph


def _layer(module: str) -> str:
    return max((k for k in LAYERS if module == k or module.startswith(k + ".")), key=len)


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One circle of the directed graph, or None (iterative depth-first search)."""
    state: dict[str, int] = {}
    for start in graph:
        if start in state:
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        state[start] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node] = 2
                stack.pop()
                path.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif nxt not in state:
                state[nxt] = 1
                stack.append((nxt, iter(sorted(graph.get(nxt, ())))))
                path.append(nxt)
    return None


def test_no_module_imports_itself_back_through_a_circle():
    assert _cycle(_graph()) is None


def test_the_cycle_finder_finds_a_planted_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_every_module_has_a_layer_and_no_layer_imports_upward_or_sideways():
    graph = _graph()
    bad = []
    for mod, targets in graph.items():
        here = _layer(mod)
        for t in targets:
            there = _layer(t)
            if there != here and LAYERS[there] >= LAYERS[here]:
                bad.append(f"{mod} ({here}) imports {t} ({there})")
    assert not bad, "\n".join(sorted(bad))


def test_nothing_outside_the_command_line_imports_it():
    graph = _graph()
    bad = [m for m, ts in graph.items() if not m.startswith(("certify.cli", "certify.__main__"))
           and any(t.startswith("certify.cli") for t in ts)]  # fmt: skip
    assert not bad


def test_no_python_file_is_longer_than_400_lines():
    files = [f for d in (*PACKAGES, "tests", "bench", "examples", "mutation") for f in (ROOT / d).rglob("*.py")]
    long = {str(f.relative_to(ROOT)): n for f in files if (n := len(f.read_text().splitlines())) > MAX_LINES}
    assert not long


def test_the_top_level_of_certify_holds_a_handful_of_modules():
    top = sorted(p.name for p in (ROOT / "certify").glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL, top

"""The packages' shape: the product (``s2i``) never imports the evaluation harness (``s2i_eval``);
no import cycles (lazy imports inside functions count too); small modules."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGES = ("s2i", "s2i_eval")  # the product, the evaluation harness
MAX_LINES = 650  # "< ~600 lines": room for a docstring more, not for a second module's worth


def _modules(packages: tuple[str, ...] = PACKAGES) -> dict[str, Path]:
    mods = {}
    for package in packages:
        src = Path(__import__(package).__file__).resolve().parent
        for p in src.rglob("*.py"):
            parts = (package, *p.relative_to(src).with_suffix("").parts)
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return mods


def _imports(path: Path) -> set[str]:
    """Every module name ``path`` imports, at the top or inside functions, with ``from x import y``
    counted as both ``x`` and ``x.y``."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out |= {node.module, *(f"{node.module}.{a.name}" for a in node.names)}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


def _graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        # A package importing its own submodules (registration) is not a cycle by itself.
        graph[m] = {t for t in _imports(p) if t in mods and t != m and not t.startswith(m + ".")}
    return graph


def _crossing(mods: dict[str, Path], forbidden: str) -> dict[str, list[str]]:
    """Modules of ``mods`` that import anything of package ``forbidden``, with what they import."""
    hits = {m: sorted(t for t in _imports(p) if t == forbidden or t.startswith(forbidden + ".")) for m, p in mods.items()}
    return {m: t for m, t in hits.items() if t}


def test_the_product_never_imports_the_harness():
    assert _crossing(_modules(("s2i",)), "s2i_eval") == {}


def test_the_boundary_check_finds_a_planted_import(tmp_path):
    planted = tmp_path / "planted.py"
    planted.write_text("def f():\n    from s2i_eval.bench import protocol\n")
    assert _crossing({"s2i.planted": planted}, "s2i_eval") == {"s2i.planted": ["s2i_eval.bench", "s2i_eval.bench.protocol"]}
    assert _crossing({"s2i.ok": planted}, "s2i_evaluation") == {}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_the_cycle_finder_finds_a_planted_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    assert _cycles(_graph(_modules())) == []


def test_modules_stay_small():
    big = {m: n for m, p in _modules().items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not big, big

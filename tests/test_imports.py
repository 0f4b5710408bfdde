"""The house's import rules, read from the source with `ast` (every import statement, including those inside
functions and under TYPE_CHECKING): no import cycle in mairl or socnav; mairl never imports socnav, pymunk or
cvxpy; pymunk only in socnav/physics.py; cvxpy only in the MPC planner."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("mairl", "socnav")


def module_files() -> dict[str, Path]:
    """Module name -> file, for every module of the two packages."""
    out = {}
    for pkg in PACKAGES:
        for f in (REPO / pkg).rglob("*.py"):
            rel = f.relative_to(REPO).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = f
    return out


def imports_of(name: str, path: Path, modules: frozenset[str] = frozenset()) -> set[str]:
    """Every module name an import statement of the file names (absolute; relative imports resolved). For
    `from B import n`: B.n when that is one of `modules` (a submodule), else B."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*parts, base] if base else parts)
            subs = {f"{base}.{a.name}" for a in node.names}
            out.update(subs)
            if not subs <= modules:
                out.add(base)
    return out


def project_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (a name like pkg.mod.Name maps to pkg.mod)."""
    files = module_files()

    def owner(name: str) -> str | None:
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in files.items():
        targets = {owner(m) for m in imports_of(name, path, frozenset(files))}
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_walker_finds_a_planted_cycle_and_resolves_relative_imports(tmp_path: Path) -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    f = tmp_path / "m.py"
    f.write_text("from . import x\nfrom ..y import z\ndef f():\n    import socnav.batch\n")
    assert imports_of("pkg.sub.m", f) >= {"pkg.sub", "pkg.sub.x", "pkg.y", "pkg.y.z", "socnav.batch"}


def test_there_is_no_import_cycle_in_mairl_or_socnav() -> None:
    graph = project_graph()
    assert len(graph) > 40
    assert cycles(graph) == []


def test_mairl_imports_nothing_of_socnav_pymunk_or_cvxpy() -> None:
    files = module_files()
    for name, path in files.items():
        if name.startswith("mairl"):
            bad = {m for m in imports_of(name, path) if m.split(".")[0] in ("socnav", "pymunk", "cvxpy")}
            assert not bad, f"{path}: imports {sorted(bad)}"


def test_pymunk_lives_in_the_physics_adapter_and_cvxpy_in_the_mpc() -> None:
    files = module_files()
    users = {top: sorted(n for n, p in files.items() if any(m.split(".")[0] == top for m in imports_of(n, p)))
             for top in ("pymunk", "cvxpy")}
    assert users == {"pymunk": ["socnav.physics"], "cvxpy": ["socnav.planners.mpc"]}

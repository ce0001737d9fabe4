"""The package's layers, read from its imports.

Every module of ``thesis_rl/`` is parsed with :mod:`ast`; every import in it counts, at module level
or inside a function, relative ones resolved. Three layers, bottom to top:

- **core**: the modules directly in ``thesis_rl/``, ``envs/`` and ``agents/``: what the thesis
  defines (risk measures, quantiles, networks, the agents, the environments) and the machinery every
  chapter uses (run folders, the grid's executors, paths, plots, budgets);
- **wings**: ``car/`` (chapters 04 and 07), ``offline/`` (chapters 05 and 06) and ``toys/`` (the
  chapters' small worked examples), each built on the core alone: what two wings share lives in
  the core;
- **application**: ``app/``: the command line, the notebook batch, the README's results table, the
  book and the notebooks' pairing tool, which may use all of the above.

The test fails on an import cycle, an import from a lower layer to a higher one, a wing importing
another wing, and a function-level import outside the command line (which defers its imports so
that ``thesis-rl --help`` starts fast) unless it is of an optional third-party package listed in
:data:`OPTIONAL`. Each failure prints the offending edges as ``importer:line -> imported``.
"""

from __future__ import annotations

import ast
import functools
from dataclasses import dataclass
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "thesis_rl"

#: Layer of each module, by its first component below ``thesis_rl`` (everything else is the core).
LAYERS = {"core": 0, "wing": 1, "app": 2}
WINGS = ("car", "offline", "toys")

#: Modules that may import inside functions, for the command line's start-up time.
DEFERRING = ("thesis_rl.app.cli",)

#: Third-party packages that may be imported inside a function, and why.
OPTIONAL = {
    "ray": "the cluster extra (pip install -e '.[cluster]'): only the Ray executor needs it",
    "submitit": "the cluster extra: only the Slurm executor needs it",
    "triton": "installed with CUDA builds of torch only: the compile check reports its absence",
    "torch._dynamo": "the compiler: importing it costs seconds, and only --compile runs use it",
    "torch._functorch": "the compiler's partitioner (as torch._dynamo)",
    "torch._inductor": "the compiler's code generator (as torch._dynamo)",
}


#: Imports known to break the rules and being removed, each with its reason; the test fails when
#: one of them is gone, so that the entry goes too.
#: - the Car's critic study runs the critic-only DDACVaR loop of chapter 03's demos, which is to move
#:   into one place below both wings.
KNOWN: set[tuple[str, str]] = set()


@dataclass(frozen=True)
class Import:
    importer: str
    imported: str  # a module of thesis_rl, or a third-party module's dotted name
    line: int
    in_function: bool

    def __str__(self) -> str:
        where = modules()[self.importer].relative_to(PACKAGE.parent).as_posix()
        return f"{where}:{self.line} -> {self.imported}"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@functools.cache
def modules() -> dict[str, Path]:
    """Every module of the package by its dotted name."""
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports_of(name: str, path: Path, known: set[str]) -> list[Import]:
    is_package = path.name == "__init__.py"
    found: list[Import] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                for alias in child.names:
                    found.append(Import(name, alias.name, child.lineno, in_function))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (child.level - 1)]
                    module = ".".join(base + ([child.module] if child.module else []))
                else:
                    module = child.module or ""
                for alias in child.names:
                    sub = f"{module}.{alias.name}"  # `from . import batch` names a module
                    found.append(
                        Import(name, sub if sub in known else module, child.lineno, in_function)
                    )
            visit(child, inner)

    visit(ast.parse(path.read_text(), filename=str(path)), False)
    return found


def all_imports() -> list[Import]:
    found = modules()
    known = set(found)
    return [imp for name, path in found.items() for imp in _imports_of(name, path, known)]


def project_edges() -> list[Import]:
    """Imports of one module of thesis_rl by another (a package's own ``__init__`` counts as one)."""
    known = set(modules())
    return [i for i in all_imports() if i.imported in known and i.imported != i.importer]


def part(module: str) -> str:
    """``car``/``offline``/``toys`` for a wing's module, ``app`` for the application, else ``core``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in (*WINGS, "app") else "core"


def layer(module: str) -> int:
    p = part(module)
    return LAYERS["wing"] if p in WINGS else LAYERS[p]


def cycles(edges: list[Import]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        graph.setdefault(e.importer, set()).add(e.imported)
        graph.setdefault(e.imported, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def strongconnect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return components


def _report(edges: list[Import]) -> str:
    """One line per offending import statement (``from m import a, b`` is one edge)."""
    return "\n".join(sorted({str(e) for e in edges}))


def test_the_graph_is_read():
    """The parser sees the package: a known import at each level, relative ones resolved."""
    edges = {(e.importer, e.imported) for e in project_edges()}
    assert ("thesis_rl.app.cli", "thesis_rl.paths") in edges  # module level, relative
    assert ("thesis_rl.app.cli", "thesis_rl.app.batch") in edges  # in a function, `from . import`
    assert ("thesis_rl.car.loop", "thesis_rl.envs.car") in edges  # two dots
    assert layer("thesis_rl.runs") < layer("thesis_rl.car.loop") < layer("thesis_rl.app.report")


def test_the_checks_find_what_they_look_for(tmp_path):
    """On made-up input: a cycle is found, a function-level import is marked, dots resolve."""
    edges = [Import("a", "b", 1, False), Import("b", "c", 1, True), Import("c", "a", 1, False)]
    assert cycles(edges) == [["a", "b", "c"]]
    assert cycles(edges[:2]) == []
    source = tmp_path / "loop.py"
    source.write_text("from ..envs import car\n\ndef f():\n    from . import grid\n")
    found = _imports_of("thesis_rl.car.loop", source, {"thesis_rl.car.grid"})
    assert [(i.imported, i.in_function) for i in found] == [
        ("thesis_rl.envs", False),
        ("thesis_rl.car.grid", True),
    ]
    assert layer("thesis_rl.toys.cvar") == layer("thesis_rl.offline.loop") > layer("thesis_rl.nets")


def test_no_import_cycle():
    found = cycles(project_edges())
    edges = [e for e in project_edges() if any({e.importer, e.imported} <= set(c) for c in found)]
    assert not found, (
        "import cycles among " + "; ".join(map(", ".join, found)) + "\n" + _report(edges)
    )


def test_no_upward_import():
    upward = [e for e in project_edges() if layer(e.importer) < layer(e.imported)]
    assert not upward, "imports from a lower layer to a higher one:\n" + _report(upward)


def _known(e: Import) -> bool:
    return (e.importer, e.imported) in KNOWN


def test_no_wing_imports_another_wing():
    across = [
        e
        for e in project_edges()
        if part(e.importer) in WINGS
        and part(e.imported) in WINGS
        and part(e.importer) != part(e.imported)
    ]
    assert not [e for e in across if not _known(e)], "a wing imports another wing:\n" + _report(
        [e for e in across if not _known(e)]
    )


def test_the_known_exceptions_still_exist():
    edges = {(e.importer, e.imported) for e in project_edges()}
    assert KNOWN <= edges, f"fixed, so remove from KNOWN: {sorted(KNOWN - edges)}"


#: Files of the package longer than 700 lines, why one job needs the length (their docstrings say
#: so too, in a sentence ending "hence its length").
LONG: dict[str, str] = {}


def test_no_file_does_several_jobs_at_length():
    """A file over 700 lines usually holds several jobs: split it, or say here why it is one."""
    long = {
        path.relative_to(PACKAGE.parent).as_posix(): n
        for path in modules().values()
        if (n := len(path.read_text().splitlines())) > 700
    }
    unexplained = {p: n for p, n in long.items() if p not in LONG}
    assert not unexplained, f"files over 700 lines: {unexplained}"
    for path in LONG:  # the file says so too
        assert "hence its length" in ast.get_docstring(
            ast.parse((PACKAGE.parent / path).read_text())
        )


def test_imports_are_at_module_level():
    """Function-level imports hide the dependency graph: only the CLI and optional packages."""

    def allowed(e: Import) -> bool:
        if e.importer in DEFERRING or _known(e):
            return True
        return any(e.imported == o or e.imported.startswith(o + ".") for o in OPTIONAL)

    hidden = [e for e in all_imports() if e.in_function and not allowed(e)]
    assert not hidden, (
        "imports inside functions (hoist them, or list the package in OPTIONAL):\n"
        + (_report(hidden))
    )

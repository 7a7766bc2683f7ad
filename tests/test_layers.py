"""The layers of the code, written down once, and kept by reading every import with ``ast``.

:data:`ALLOWED` is the table: for each package of ``safenet_core`` (a subpackage, or a module at
the top of it) and for ``workbench``, the packages it may import. Every ``import`` counts, wherever
it stands: at module level, inside a function, under ``if TYPE_CHECKING:``. A lazy import is
still a dependency, and hiding one in a function is how cycles came back before.

Read from the bottom up, the table is the architecture::

    safenet_core (the version), errors, progress, inputs
    stl                     formulas, parsing, semantics, prefix monitoring
    reward                  the reward machine and live checking (STL only: no domain)
    domains                 environment models, traces, each domain's live prefix
    planners                symbolic planners (and multi-robot's generate, which keeps solvable maps)
    prompts                 prompt templates and answer parsers
    datasets                D_SFT / D_DPO / D_test builders
    tasks                   the Task protocol, the registry, environment loading, the entries
                            (an environment as an annotator sees it) the protocol's hooks take
    scoring                 answer formats, statistics, classifying answers, plan-file scores
    annotation              sessions, rechecks and exports (exports classify answers: scoring)
    figures                 the paper-style figures of environments and sessions
    models                  model presets and loading (beside everything: imports only errors)
    evaluation              generation, decoding, the shield, reports
    training                SFT / DPO / GRPO, the annotation-to-model loop
    reproduce               the reproduction pipeline
    cli, __main__           the ``safenet`` command
    workbench               the viser app, over all of the core; the core never imports it

Adding an edge is a design decision: change the table here, in the same commit, and say why.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safenet_core", "workbench")

_BASE = {"safenet_core", "safenet_core.errors"}
_STL = {*_BASE, "safenet_core.stl"}
_DOMAINS = {*_STL, "safenet_core.inputs", "safenet_core.reward", "safenet_core.domains"}
_PLANNERS = {*_DOMAINS, "safenet_core.planners"}
_PROMPTS = {*_PLANNERS, "safenet_core.prompts"}
_DATASETS = {*_PROMPTS, "safenet_core.datasets"}
_TASKS = {*_DATASETS, "safenet_core.tasks"}
_SCORING = {*_TASKS, "safenet_core.scoring"}
_ANNOTATION = {*_SCORING, "safenet_core.annotation"}
_CORE = {
    "safenet_core",
    *(f"safenet_core.{p.stem}" for p in (ROOT / "safenet_core").glob("*.py") if p.stem != "__init__"),
    *(f"safenet_core.{p.parent.name}" for p in (ROOT / "safenet_core").glob("*/__init__.py")),
}

ALLOWED: Mapping[str, frozenset[str]] = {
    name: frozenset(deps - {name})
    for name, deps in {
        "safenet_core": set(),
        "safenet_core.errors": set(),
        "safenet_core.progress": set(),
        "safenet_core.inputs": _BASE,
        "safenet_core.stl": _BASE,
        "safenet_core.reward": _STL,
        "safenet_core.domains": _DOMAINS,
        "safenet_core.planners": _PLANNERS,
        "safenet_core.prompts": _PROMPTS,
        "safenet_core.datasets": _DATASETS,
        "safenet_core.tasks": _TASKS,
        "safenet_core.scoring": _SCORING,
        "safenet_core.annotation": _ANNOTATION,
        "safenet_core.figures": _ANNOTATION,
        "safenet_core.models": _BASE,
        "safenet_core.evaluation": {*_SCORING, "safenet_core.models", "safenet_core.progress"},
        "safenet_core.training": {
            *_ANNOTATION,
            "safenet_core.models",
            "safenet_core.evaluation",
            "safenet_core.progress",
        },
        "safenet_core.reproduce": {
            *_ANNOTATION,
            "safenet_core.models",
            "safenet_core.evaluation",
            "safenet_core.training",
            "safenet_core.progress",
        },
        "safenet_core.cli": _CORE - {"safenet_core.__main__"},
        "safenet_core.__main__": {"safenet_core.cli"},
        "workbench": _CORE - {"safenet_core.__main__"},
    }.items()
}
"""Package -> the packages it may import (its own modules may import each other freely)."""

FILE_CYCLES_KEPT: Mapping[frozenset[str], str] = {
    frozenset({"safenet_core.stl.formula", "safenet_core.stl.printer"}): (
        "`Formula.__str__` prints with the printer, which reads the tree: one unit in two files"
    ),
    frozenset(
        {
            "safenet_core.tasks.base",
            "safenet_core.tasks.entries",
            "safenet_core.tasks.envs",
            "safenet_core.tasks.registry",
        }
    ): (
        "the protocol names the entry types its hooks take (under TYPE_CHECKING only); an entry "
        "looks its task up in the registry, which holds protocol instances; nothing goes round at "
        "run time"
    ),
    frozenset({"safenet_core.annotation.recheck", "safenet_core.annotation.sessions"}): (
        "a session rechecks the records it opens or imports (a lazy import of the rechecker), and "
        "the rechecker reads the session's records: left as it is, splitting the record type out "
        "of sessions.py was not needed for straight packages"
    ),
}
"""The only module-level cycles inside a package, each with the reason it is kept."""


@dataclass(frozen=True)
class Import:
    """One imported module, where the import is."""

    source: str  # the importing module
    target: str  # the imported module (the longest name that is a module of the tree)
    where: str  # path:line, the path from the root of the tree


def _module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules(root: Path = ROOT) -> dict[str, Path]:
    return {_module_name(p, root): p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}


def _named(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> Iterator[str]:
    """The dotted names an import statement names (``from . import x`` resolved)."""
    if isinstance(node, ast.Import):
        yield from (a.name for a in node.names)
        return
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[: len(base) - node.level + 1]
        origin = ".".join([*base, node.module] if node.module else base)
    else:
        origin = node.module or ""
    yield from (f"{origin}.{a.name}" for a in node.names)  # `a.b` if a module, else `a` (below)


def imports_of(path: Path, module: str, known: Mapping[str, Path], root: Path = ROOT) -> Iterator[Import]:
    """Every import of one file, anywhere in it, as the tree's modules it loads."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if not isinstance(node, ast.Import | ast.ImportFrom):
            continue
        targets: set[str] = set()
        for name in _named(node, module, path.name == "__init__.py"):
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != module:
                targets.add(name)
        for t in sorted(targets):
            yield Import(module, t, f"{path.relative_to(root)}:{node.lineno}")


def package_of(module: str) -> str:
    """The row of :data:`ALLOWED` a module belongs to."""
    parts = module.split(".")
    if parts[0] == "workbench":
        return "workbench"
    return ".".join(parts[:2])


def all_imports(root: Path = ROOT) -> list[Import]:
    known = _modules(root)
    return [imp for m, p in known.items() for imp in imports_of(p, m, known, root)]


def forbidden(imports: list[Import]) -> list[str]:
    """One line per import the table forbids, naming the file and line."""
    out = []
    for imp in imports:
        a, b = package_of(imp.source), package_of(imp.target)
        if a == b:
            continue
        if a not in ALLOWED:
            out.append(f"{imp.where}: {a} is not in the layer table (add a row for it)")
        elif b not in ALLOWED[a]:
            out.append(f"{imp.where}: {imp.source} imports {imp.target}, but {a} may not import {b}")
    return out


def cycles(edges: Mapping[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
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
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(found)


def _graph(imports: list[Import], *, packages: bool) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {}
    for imp in imports:
        a, b = (package_of(imp.source), package_of(imp.target)) if packages else (imp.source, imp.target)
        if a != b:
            edges.setdefault(a, set()).add(b)
    return edges


IMPORTS = all_imports()


def test_every_import_is_allowed_by_the_table() -> None:
    bad = forbidden(IMPORTS)
    assert not bad, "imports the layer table forbids:\n" + "\n".join(bad)


def test_the_table_has_no_cycle() -> None:
    table = {a: set(bs) for a, bs in ALLOWED.items()}
    assert cycles(table) == []


def test_every_package_has_a_row() -> None:
    rows = {package_of(m) for m in _modules()}
    assert rows <= set(ALLOWED), f"packages without a row in the table: {sorted(rows - set(ALLOWED))}"


def test_no_package_imports_another_that_imports_it_back() -> None:
    found = cycles(_graph(IMPORTS, packages=True))
    where = {
        f"{package_of(i.source)} -> {package_of(i.target)}": i.where
        for i in IMPORTS
        if any(package_of(i.source) in c and package_of(i.target) in c for c in found)
        and package_of(i.source) != package_of(i.target)
    }
    through = "\n".join(f"{k} ({v})" for k, v in where.items())
    assert found == [], f"package cycles {found}, through:\n{through}"


def test_file_cycles_are_only_the_ones_kept() -> None:
    found = {frozenset(c) for c in cycles(_graph(IMPORTS, packages=False))}
    new = [sorted(c) for c in found - set(FILE_CYCLES_KEPT)]
    assert new == [], f"new file cycles: {new}"
    assert set(FILE_CYCLES_KEPT) - found == set(), "a kept cycle is gone: remove it from FILE_CYCLES_KEPT"


def test_the_core_never_imports_the_workbench() -> None:
    core = [i for i in IMPORTS if package_of(i.source) != "workbench"]
    bad = [i.where for i in core if package_of(i.target) == "workbench"]
    assert bad == []


# -- the scan itself -----------------------------------------------------------------------------


def _tree(tmp_path: Path, files: Mapping[str, str]) -> Path:
    for name, text in files.items():
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").touch()
    return tmp_path


@pytest.mark.parametrize(
    "text",
    [
        "from safenet_core.domains.blockworld import traces\n",
        "def f():\n    from safenet_core.domains import blockworld\n",
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import safenet_core.domains.blockworld\n",
        "from ..domains import blockworld\n",
    ],
    ids=["module-level", "in-function", "type-checking", "relative"],
)
def test_the_scan_names_file_and_line_of_a_forbidden_import(tmp_path: Path, text: str) -> None:
    root = _tree(
        tmp_path,
        {
            "safenet_core/domains/__init__.py": "",
            "safenet_core/domains/blockworld.py": "",
            "safenet_core/reward/__init__.py": "",
            "safenet_core/reward/live.py": "import math\n" + text,
        },
    )
    bad = forbidden(all_imports(root))
    line = 1 + text.count("\n")  # the last line of the file
    assert bad == [
        f"safenet_core/reward/live.py:{line}: safenet_core.reward.live imports "
        "safenet_core.domains.blockworld, but safenet_core.reward may not import safenet_core.domains"
    ]


def test_the_scan_finds_a_cycle_hidden_in_a_function() -> None:
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(edges) == [["a", "b", "c"]]

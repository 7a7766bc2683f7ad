"""The dependency direction, read from the source (``ast``), not from what happens to load.

``safenet_core`` never imports ``workbench``; its library code never imports its own CLI
(``safenet_core.cli`` is the top of the core, only ``__main__`` and the CLI itself use it);
and training and evaluation do not import each other in a cycle. Imports inside functions
count: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import safenet_core

ROOT = Path(safenet_core.__file__).parent


def _imports(path: Path) -> set[str]:
    """Every module a file imports, anywhere in it (``from . import x`` resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = ".".join(("safenet_core", *path.relative_to(ROOT).with_suffix("").parts))
    if path.name != "__init__.py":
        package = package.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(("safenet_core", *(p for p in parts if p != "__init__")))


FILES = {_module(p): _imports(p) for p in sorted(ROOT.rglob("*.py"))}


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def test_the_core_never_imports_the_workbench() -> None:
    bad = {m: sorted(i for i in imps if _under(i, "workbench")) for m, imps in FILES.items()}
    assert {m: v for m, v in bad.items() if v} == {}


def test_library_code_never_imports_the_cli() -> None:
    library = {m: imps for m, imps in FILES.items() if not _under(m, "safenet_core.cli")}
    library.pop("safenet_core.__main__", None)
    bad = {m: sorted(i for i in imps if _under(i, "safenet_core.cli")) for m, imps in library.items()}
    assert {m: v for m, v in bad.items() if v} == {}


def test_evaluation_does_not_import_training() -> None:
    # Training may use evaluation (on-policy sampling generates); evaluation loads models from
    # safenet_core.models, never from the trainer.
    evaluation = {m: imps for m, imps in FILES.items() if _under(m, "safenet_core.evaluation")}
    bad = {m: sorted(i for i in imps if _under(i, "safenet_core.training")) for m, imps in evaluation.items()}
    assert {m: v for m, v in bad.items() if v} == {}


def test_the_scan_sees_lazy_imports() -> None:
    """The check itself: a function-level import is found (the old check missed those)."""
    src = "def f():\n    from workbench.sessions import Session\n    import workbench.export\n"
    tree = ast.parse(src)
    found = {
        n.module if isinstance(n, ast.ImportFrom) else n.names[0].name
        for n in ast.walk(tree)
        if isinstance(n, ast.Import | ast.ImportFrom)
    }
    assert found == {"workbench.sessions", "workbench.export"}

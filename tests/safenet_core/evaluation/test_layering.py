"""Who imports whom: evaluation never imports training, and shared code imports no domain module.

Read from the source with ``ast`` (imports inside functions count too), so a lazy import cannot
hide a cycle or a branch on one task.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3] / "safenet_core"
# Shared code: it holds a Task and calls it (safenet_core.tasks), never a domain's own module.
SHARED = [
    *sorted((ROOT / "scoring").glob("*.py")),
    *sorted((ROOT / "reproduce").glob("*.py")),
    *sorted((ROOT / "evaluation").glob("*.py")),
    *sorted((ROOT / "training").glob("*.py")),
    *sorted((ROOT / "models").glob("*.py")),
]
DOMAIN_PACKAGES = ("domains", "prompts", "planners", "datasets")


def _imports(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return found


def _is_domain_module(name: str) -> bool:
    parts = name.split(".")
    return (
        len(parts) > 2 and parts[0] == "safenet_core" and parts[1] in DOMAIN_PACKAGES and parts[2] != "common"
    )


@pytest.mark.parametrize(
    "path",
    [*sorted((ROOT / "evaluation").glob("*.py")), *sorted((ROOT / "models").glob("*.py"))],
    ids=lambda p: f"{p.parent.name}/{p.name}",
)
def test_evaluation_and_models_import_no_training(path: Path) -> None:
    bad = sorted(m for m in _imports(path) if m.startswith("safenet_core.training"))
    assert bad == [], f"{path.name} imports {bad}"


@pytest.mark.parametrize("path", SHARED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shared_code_imports_no_domain_module(path: Path) -> None:
    """Only the task registry: a domain module (``domains.blockworld``, …) is the Task's business."""
    bad = sorted(m for m in _imports(path) if _is_domain_module(m))
    assert bad == [], f"{path.name} imports {bad}"

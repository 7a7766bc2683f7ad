"""Package-level promises: light imports and honest ``__all__`` lists."""

from __future__ import annotations

import importlib
import json
import pkgutil
import subprocess
import sys

import safenet_core

HEAVY = ("viser", "torch", "transformers", "peft", "trl", "matplotlib", "workbench")


def test_importing_the_core_loads_no_heavy_dependency() -> None:
    modules = [m.name for m in pkgutil.walk_packages(safenet_core.__path__, "safenet_core.")]
    code = (
        "import importlib, json, sys\n"
        f"for m in {modules!r}:\n"
        "    if not m.endswith('__main__'):\n"
        "        importlib.import_module(m)\n"
        "print(json.dumps(sorted(sys.modules)))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = json.loads(proc.stdout)
    bad = [m for m in loaded if m.split(".")[0] in HEAVY]
    assert bad == [], f"importing safenet_core loaded {bad}"


def test_every_module_declares_an_accurate_all() -> None:
    for info in pkgutil.walk_packages(safenet_core.__path__, "safenet_core."):
        if info.name.endswith("__main__"):
            continue
        mod = importlib.import_module(info.name)
        names = getattr(mod, "__all__", None)
        assert names is not None, f"{info.name} has no __all__"
        for name in names:
            assert hasattr(mod, name), f"{info.name}.__all__ names missing {name!r}"
        assert len(set(names)) == len(names), f"{info.name}.__all__ has duplicates"


def test_docstring_examples_run() -> None:
    import doctest

    import safenet_core.stl

    result = doctest.testmod(safenet_core.stl)
    assert result.attempted > 0 and result.failed == 0

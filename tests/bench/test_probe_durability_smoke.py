"""Smoke run of ``bench/probe_durability.py``: one SIGKILL round and two tabs lose and mix nothing."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

PROBE = Path(__file__).resolve().parents[2] / "bench" / "probe_durability.py"


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("probe_durability", PROBE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.gui
def test_a_kill_round_and_two_tabs_lose_and_mix_nothing(tmp_path: Path) -> None:
    out = tmp_path / "probe.json"
    assert _load().main(["--rounds", "1", "--tabs", "2", "--saves", "3", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    kills, tabs = report["sigkill"], report["tabs"]
    assert kills["confirmed"] > 0 and kills["lost"] == 0 and kills["recovered"] >= kills["confirmed"]
    assert tabs["confirmed"] == tabs["lines"] == 6 and tabs["interleaved"] == tabs["duplicates"] == 0

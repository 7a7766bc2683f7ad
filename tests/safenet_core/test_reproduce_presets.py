"""The reproduce presets hold exactly the values of ``golden/reproduce_presets.json``.

The presets are data that every reported number depends on: a refactor of how they are written
(each built from a base with ``dataclasses.replace``) must not change one value. The golden file
was taken from the presets as literals, before that refactor. Every field is dumped, nested run
configs too, with their class names and tuples marked, so a value that changes type shows up as
well. After an intended change of a preset, regenerate it with

    SAFENET_REGEN_GOLDEN=1 .venv/bin/pytest tests/safenet_core/test_reproduce_presets.py

and review the diff: it is what every later run of that preset trains.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from safenet_core.reproduce import PRESETS

GOLDEN = Path(__file__).parent / "golden" / "reproduce_presets.json"


def _dump(value: Any) -> Any:
    """A JSON value that keeps what ``asdict`` loses: dataclass names, tuples against lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            "__class__": type(value).__name__,
            **{f.name: _dump(getattr(value, f.name)) for f in dataclasses.fields(value)},
        }
    if isinstance(value, tuple):
        return {"__tuple__": [_dump(v) for v in value]}
    if isinstance(value, list):
        return [_dump(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _dump(v) for k, v in value.items()}
    return value


def test_every_preset_keeps_its_values() -> None:
    text = json.dumps({name: _dump(p) for name, p in PRESETS.items()}, indent=2, sort_keys=True) + "\n"
    if os.environ.get("SAFENET_REGEN_GOLDEN"):
        GOLDEN.write_text(text, encoding="utf-8")
    assert GOLDEN.exists(), f"{GOLDEN} is missing: run with SAFENET_REGEN_GOLDEN=1 to create it"
    assert json.loads(text) == json.loads(GOLDEN.read_text(encoding="utf-8"))
    assert list(PRESETS) == ["paper", "tiny", "quick", "smol", "micro"]  # the CLI's order of choices


def test_the_snapshot_matches_asdict() -> None:
    """The dump is ``asdict`` plus markers: no field is left out of the comparison."""
    for preset in PRESETS.values():
        assert {k for k in _dump(preset) if k != "__class__"} == set(dataclasses.asdict(preset))

"""``bench/probe_determinism.py``: what it hashes and how it compares (the reproduce runs it makes
take about two minutes, so the suite checks its parts; bench/results/determinism.txt is a full run)."""

from __future__ import annotations

from pathlib import Path

import pytest
from bench_support import load_bench


def test_it_hashes_data_and_weights_but_not_the_timed_metrics(tmp_path: Path) -> None:
    probe = load_bench("probe_determinism")
    (tmp_path / "runs" / "sft").mkdir(parents=True)
    (tmp_path / "data.jsonl").write_text('{"a": 1}\n')
    (tmp_path / "runs" / "sft" / "adapter_model.safetensors").write_bytes(b"\x00\x01")
    (tmp_path / "runs" / "sft" / "metrics.jsonl").write_text('{"time": 1}\n')
    (tmp_path / "report.json").write_text("{}")
    hashes = probe._hashes(tmp_path)
    assert sorted(hashes) == ["data.jsonl", "runs/sft/adapter_model.safetensors"]
    other = {**hashes, "runs/sft/adapter_model.safetensors": "0" * 64}
    assert probe.compare(hashes, hashes) == (2, [])
    assert probe.compare(hashes, other) == (1, ["runs/sft/adapter_model.safetensors"])
    assert probe.compare(hashes, {}) == (0, sorted(hashes))


def test_an_unknown_condition_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    probe = load_bench("probe_determinism")
    with pytest.raises(SystemExit) as e:
        probe.main(["--conditions", "hash-seed,warp-speed"])
    assert e.value.code == 2 and "unknown condition 'warp-speed'" in capsys.readouterr().err

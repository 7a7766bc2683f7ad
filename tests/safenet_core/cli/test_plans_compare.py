"""``safenet plans compare``: paired comparisons of two sources from the command line."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from safenet_core.cli import plans
from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="safenet")
    plans.register(parser.add_subparsers())
    args = parser.parse_args(argv)
    return int(args.func(args))


@pytest.fixture
def run_files(tmp_path: Path) -> tuple[Path, Path, Path]:
    """12 block-world environments; greedy answers of sft (safe on 4) and sft+dpo (safe on 2) in
    one file, best-of-k answers of sft+dpo (safe on all) in another."""
    from safenet_core.datasets import build
    from safenet_core.datasets.blockworld import BlockWorldDataConfig
    from safenet_core.scoring import load_envs
    from safenet_core.tasks import task_of
    from safenet_core.tasks.blockworld import BLOCKWORLD

    build(BLOCKWORLD, BlockWorldDataConfig(seed=9, n_sft=1, n_dpo=1, n_test=12), tmp_path / "bw")
    env_file = tmp_path / "bw" / "test.jsonl"
    greedy, best = [], []
    for i, e in enumerate(load_envs(env_file).values()):
        good = task_of(e).render_answer(task_of(e).solve(e))
        greedy.append(dumps({"env_id": e.id, "source": "sft", "output": good if i < 4 else "?"}))
        greedy.append(dumps({"env_id": e.id, "source": "sft+dpo", "output": good if 2 <= i < 4 else "?"}))
        best.append(dumps({"env_id": e.id, "source": "sft+dpo/best-of-8", "output": good}))
    (tmp_path / "greedy.jsonl").write_text("\n".join(greedy) + "\n")
    (tmp_path / "best.jsonl").write_text("\n".join(best) + "\n")
    return env_file, tmp_path / "greedy.jsonl", tmp_path / "best.jsonl"


def test_compare_two_named_sources(
    run_files: tuple[Path, Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    envs, greedy, _ = run_files
    assert (
        _run(
            ["plans", "compare", "--envs", str(envs), "--plans", str(greedy), "--a", "sft", "--b", "sft+dpo"]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "McNemar p" in out and "verdict (a → b)" in out
    line = next(x for x in out.splitlines() if x.startswith("sft "))
    # both 2, only sft 2, only sft+dpo 0, neither 8; two flips one way: p = 2 · 1/4 = 0.5
    assert line.split()[:8] == ["sft", "sft+dpo", "all", "12", "2", "2", "0", "8"]
    assert "0.500" in line and "no measurable difference" in line


def test_compare_default_pairs_over_two_files_as_json(
    run_files: tuple[Path, Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    envs, greedy, best = run_files
    assert (
        _run(
            ["plans", "compare", "--envs", str(envs), "--plans", str(greedy), "--plans", str(best), "--json"]
        )
        == 0
    )
    got = {(c["a"], c["b"]): c for c in json.loads(capsys.readouterr().out)}
    assert set(got) == {("sft", "sft+dpo"), ("sft+dpo", "sft+dpo/best-of-8")}
    best_vs_greedy = got[("sft+dpo", "sft+dpo/best-of-8")]
    assert (best_vs_greedy["b_only"], best_vs_greedy["a_only"]) == (10, 0)
    assert best_vs_greedy["p_value"] == 2 / 2**10 and best_vs_greedy["verdict"] == "improves"


def test_compare_refuses_bad_requests(run_files: tuple[Path, Path, Path], tmp_path: Path) -> None:
    envs, greedy, _ = run_files
    base = ["plans", "compare", "--envs", str(envs), "--plans", str(greedy)]
    with pytest.raises(ConfigError, match="`--a` and `--b` go together"):
        _run([*base, "--a", "sft"])
    with pytest.raises(ConfigError, match="source 'gpt' has no answers here"):
        _run([*base, "--a", "sft", "--b", "gpt"])
    with pytest.raises(ConfigError, match="already answered"):
        _run([*base, "--plans", str(greedy)])
    with pytest.raises(SystemExit):
        _run([*base, "--alpha", "1.5"])


def test_compare_help_teaches(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _run(["plans", "compare", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "McNemar" in text and "examples:" in text and "no measurable difference" in text

"""``safenet plans figure``: a paper's figure of two sources for one environment in one command."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from safenet_core.cli import main
from safenet_core.domains.common import dumps
from safenet_core.tasks import get_task

pytest.importorskip("matplotlib")


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path, list[str]]:
    """Three environments (block world, path planning, multi-robot) and two sources' answers for
    each: ``base`` (flawed) and ``sft`` (the planner's)."""
    envs, rows, ids = [], [], []
    rng = np.random.default_rng(11)
    for name, level in (("blockworld", "all"), ("pathplanning", "small"), ("multirobot", "small")):
        task = get_task(name)
        while True:
            env = task.generate(rng, level)
            good = task.solve(env)
            if good is not None:
                break
        envs.append(dumps(env.model_dump(mode="json")))
        rows.append(dumps({"env_id": env.id, "source": "sft", "output": task.render_answer(good)}))
        bad = task.perturb(env, good, rng, 2)
        rows.append(dumps({"env_id": env.id, "source": "base", "output": task.render_answer(bad)}))
        ids.append(env.id)
    (tmp_path / "envs.jsonl").write_text("\n".join(envs) + "\n")
    (tmp_path / "plans.jsonl").write_text("\n".join(rows) + "\n")
    return tmp_path / "envs.jsonl", tmp_path / "plans.jsonl", ids


def _figure(envs: Path, plans: Path | None, *args: str) -> list[str]:
    argv = ["plans", "figure", "--envs", str(envs)]
    return argv + (["--plans", str(plans)] if plans is not None else []) + list(args)


@pytest.mark.parametrize("suffix", ["pdf", "svg", "png"])
def test_one_command_writes_each_domain_in_the_suffix_format(
    files: tuple[Path, Path, list[str]], tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture[str]
) -> None:
    envs, plans, ids = files
    heads = {"pdf": b"%PDF", "svg": b"<?xml", "png": b"\x89PNG\r\n\x1a\n"}
    for env_id in ids:
        out = tmp_path / f"{env_id}.{suffix}"
        assert (
            main(_figure(envs, plans, "--env", env_id, "--a", "base", "--b", "sft", "--out", str(out))) == 0
        )
        assert out.read_bytes().startswith(heads[suffix])
        said = capsys.readouterr().out
        assert f"wrote {out} ({env_id}: base " in said and "sft safe" in said
        if suffix == "svg":
            text = out.read_text(encoding="utf-8")
            assert env_id in text and "base: " in text and "sft: safe" in text
        if suffix == "png":
            image = pytest.importorskip("PIL.Image")
            assert image.open(io.BytesIO(out.read_bytes())).info["dpi"] == pytest.approx((300, 300), abs=0.01)


def test_the_planner_is_a_source_without_a_plan_file(
    files: tuple[Path, Path, list[str]], tmp_path: Path
) -> None:
    envs, _, ids = files
    out = tmp_path / "fig.svg"
    assert (
        main(_figure(envs, None, "--env", ids[1], "--a", "planner", "--b", "planner", "--out", str(out))) == 0
    )
    assert out.read_text(encoding="utf-8").count("planner: safe") == 4  # legend and caption, each side


def test_each_bad_request_is_one_clear_line(
    files: tuple[Path, Path, list[str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    envs, plans, ids = files
    out = str(tmp_path / "fig.pdf")
    cases = [
        (["--env", "pp-0000", "--a", "base", "--b", "sft", "--out", out], "`--env` 'pp-0000' is not in"),
        (["--env", ids[0], "--a", "gpt", "--b", "sft", "--out", out], "`--a` 'gpt' has no answer for"),
        (
            ["--env", ids[0], "--a", "base", "--b", "dpo", "--out", out],
            "sources with one: 'base', 'sft', 'planner'",
        ),
        (["--env", ids[0], "--a", "base", "--b", "sft", "--out", str(tmp_path / "f.jpg")], "`--out`"),
        (
            ["--env", ids[0], "--a", "base", "--b", "sft", "--out", str(tmp_path / "no" / "f.pdf")],
            "cannot write the figure",
        ),
    ]
    for args, message in cases:
        assert main(_figure(envs, plans, *args)) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and err.count("\n") == 1
    assert not (tmp_path / "f.jpg").exists()
    # Without a plan file only the planner answers, and the error says no file was given.
    assert main(_figure(envs, None, "--env", ids[0], "--a", "base", "--b", "sft", "--out", out)) == 2
    err = capsys.readouterr().err
    assert "`--a` 'base' has no answer for" in err and "(no `--plans` file given)" in err
    assert "sources with one: 'planner'" in err
    # A second answer of one source for the environment is refused, naming both lines.
    twice = tmp_path / "twice.jsonl"
    twice.write_text(plans.read_text() + plans.read_text().splitlines()[0] + "\n")
    assert main(_figure(envs, twice, "--env", ids[0], "--a", "base", "--b", "sft", "--out", out)) == 2
    err = capsys.readouterr().err
    assert f"{twice}:7: source 'sft' answers {ids[0]} a second time (first at {twice}:1)" in err


def test_help_says_what_the_figure_shows(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["plans", "figure", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for words in (
        "--env ENV_ID",
        "--a SOURCE",
        "--b SOURCE",
        ".pdf and .svg are vector",
        "300 dpi",
        "'planner'",
    ):
        assert words in text

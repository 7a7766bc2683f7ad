"""`reproduce` with the micro preset runs every stage end to end and resumes without redoing work."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from safenet_core.errors import ConfigError
from safenet_core.reproduce import PRESETS, reproduce
from safenet_core.scoring import classify, load_envs
from safenet_core.tasks import task_names

pytestmark = [pytest.mark.train, pytest.mark.slow]


def test_micro_pipeline_runs_and_resumes(tmp_path: Path) -> None:
    pytest.importorskip("trl")
    logs: list[str] = []
    reports = reproduce("all", "micro", tmp_path, log=logs.append)
    assert set(reports) == set(task_names())  # all: every registered task
    pp = reports["pathplanning"]
    levels = {r["level"] for r in pp["rows"]}
    assert levels == {"small", "medium", "large", "all"}
    sources = {r["source"] for r in pp["rows"]}
    # issue 13: GRPO beside DPO, from SFT; issue 24 item 5: SFT on its own shielded answers
    stages = ("base", "sft", "sft+dpo", "sft+grpo", "sft+shield-sft")
    assert sources == {
        "random",
        "planner",
        *stages,
        "sft+dpo/best-of-2",
        "sft+dpo/constrained",
        "sft+dpo/constrained-best-of-2",
        *(f"{s}/shielded" for s in stages),
    }
    for r in pp["rows"]:
        if "constrained" in r["source"]:
            assert r["invalid"] == 0
        if r["source"].endswith("/shielded"):
            # Every test environment has a safe plan (the planner row): shielded, all are safe.
            assert r["safe"] == r["total"] > 0, r
    # The intervention rate of every shielded stage, per level, and its section in report.md.
    for s in stages:
        rates = pp["costs"][f"{s}/shielded"]["intervention_rate"]
        assert set(rates) == levels and all(v is None or 0 <= v <= 1 for v in rates.values())
    pp_md = (tmp_path / "pathplanning" / "report.md").read_text()
    assert "## Runtime STL shield" in pp_md and "| sft+grpo/shielded | small |" in pp_md
    assert "| sft | sft+grpo | all |" in pp_md  # the paired comparison of GRPO with its SFT stage
    assert "| sft | sft+shield-sft | all |" in pp_md  # and of shield-sft with it (McNemar)
    assert "| sft+shield-sft/shielded | small |" in pp_md  # its intervention rate, after
    pairs = {(c["a"], c["b"], c["level"]) for c in pp["comparisons"]}
    assert ("sft", "sft+shield-sft", "all") in pairs and (
        "sft+shield-sft",
        "sft+shield-sft/shielded",
        "all",
    ) in pairs
    # Multi-robot is shielded too (the prioritised planner with the prefix pinned): all safe.
    mr = [r for r in reports["multirobot"]["rows"] if r["source"].endswith("/shielded")]
    assert {r["source"] for r in mr} == {f"{s}/shielded" for s in stages}
    assert all(r["safe"] == r["total"] > 0 for r in mr), mr
    assert not any("shielded decoding: skipped" in line for line in logs)
    for task in reports:
        d = tmp_path / task
        for f in ("report.md", "report.json", "plans.jsonl", "stages.png", "timings.json"):
            assert (d / f).is_file(), f
        for stage in ("base", "sft", "dpo", "grpo", "shield_sft"):
            assert json.loads((d / "runs" / stage / "summary.json").read_text())["steps"] > 0
        # shield-sft: from SFT, on its own safe shielded samples of the D_DPO environments and
        # the preset's first `shield_sft_envs` SFT environments.
        ss = json.loads((d / "runs" / "shield_sft" / "run_config.json").read_text())
        assert ss["data"] == str(d / "runs" / "shield_sft_data.jsonl") and ss["stage"] == "sft+shield-sft"
        assert ss["model"] == str(d / "runs" / "sft") and ss["prompt_format"] == "compact"
        ss_envs = load_envs(d / "data" / "compact" / "dpo_envs.jsonl")
        extra = list(load_envs(d / "data" / "compact" / "sft_envs.jsonl").values())
        extra = extra[: PRESETS["micro"].shield_sft_envs]
        assert extra and not set(ss_envs) & {e.id for e in extra}
        ss_envs.update((e.id, e) for e in extra)
        ss_rows = [json.loads(x) for x in (d / "runs" / "shield_sft_data.jsonl").read_text().splitlines()]
        assert ss_rows and all(
            classify(ss_envs[r["env_id"]], r["completion"]).status == "safe" for r in ss_rows
        )
        assert {r["env_id"] for r in ss_rows} & {e.id for e in extra}  # the SFT environments sampled
        collected = reports[task]["shield_sft_samples"]["sft+shield-sft"]
        assert collected["kept"] == len(ss_rows) and collected["not_safe"] == 0, collected
        assert collected["samples"] == PRESETS["micro"].shield_samples * len(ss_envs)
        assert "sft+shield-sft: trained on" in (d / "report.md").read_text()
        grpo = json.loads((d / "runs" / "grpo" / "run_config.json").read_text())
        assert grpo["data"] == grpo["envs"] == str(d / "data" / "compact" / "dpo_envs.jsonl")
        assert grpo["model"] == str(d / "runs" / "sft") and grpo["stage"] == "sft+grpo"
        cfg = json.loads((d / "runs" / "dpo" / "run_config.json").read_text())
        assert cfg["beta"] == PRESETS["micro"].dpo.beta and cfg["prompt_format"] == "compact"
        assert cfg["sft_weight"] == PRESETS["micro"].dpo.sft_weight
        # dpo_source "both": the SFT model's own samples, then the dataset's pairs.
        pairs = (d / "runs" / "dpo_pairs.jsonl").read_text().splitlines()
        offline = (d / "data" / "compact" / "dpo.jsonl").read_text().splitlines()
        assert len(pairs) > len(offline) and pairs[-len(offline) :] == offline
        assert cfg["data"] == str(d / "runs" / "dpo_pairs.jsonl")
        # Issue 27: the DPO stage measured itself, on held-out pairs and its own training environments.
        diag = json.loads((d / "runs" / "dpo" / "dpo_diagnostics.json").read_text())
        assert diag["pairs"]["heldout"]["n"] > 0 and diag["training_envs"]["n"] > 0, task
        assert (
            "## DPO diagnostics" in (d / "report.md").read_text()
            and "| sft+dpo | heldout |" in (d / "report.md").read_text()
        )
        sft_rows = [json.loads(x) for x in (d / "data" / "compact" / "sft.jsonl").read_text().splitlines()]
        assert len(sft_rows) == len({r["env_id"] for r in sft_rows})  # one canonical answer each
    again: list[str] = []
    reproduce("blockworld", "micro", tmp_path, log=again.append)
    assert again and all("skipped" in line for line in again)


def test_unknown_task_or_preset(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="`--preset`"):
        reproduce("all", "huge", tmp_path)
    with pytest.raises(ConfigError, match="`--task`"):
        reproduce("chess", "micro", tmp_path)
    with pytest.raises(ConfigError, match="`--jobs`"):
        reproduce("all", "micro", tmp_path, jobs=0)


def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found.update(int(c) for c in text)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_stopping_a_side_by_side_run_stops_its_task_processes(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    pytest.importorskip("trl")
    cmd = [sys.executable, "-m", "safenet_core", "reproduce", "--task", "all", "--preset", "micro"]
    proc = subprocess.Popen(
        [*cmd, "--out", str(tmp_path), "--jobs", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    workers: set[int] = set()
    deadline = time.monotonic() + 120
    for line in proc.stdout:  # wait until both task processes report a stage
        if "] data" in line:
            workers = {c for c in _children(proc.pid) if _alive(c)}
        if len(workers) >= 2 or time.monotonic() > deadline:
            break
    assert len(workers) >= 2, "the task processes did not start"
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    assert proc.returncode != 0
    end = time.monotonic() + 10
    while [w for w in workers if _alive(w)] and time.monotonic() < end:
        time.sleep(0.1)
    assert not [w for w in workers if _alive(w)], "task processes outlived the stopped run"


# --- seeds, timings and the machine (issue 15); fake run folders, nothing is trained -------------

_DONE = (
    "data/raw/manifest.json",
    "data/compact/manifest.json",
    "model/config.json",
    "runs/base/summary.json",
    "runs/sft/summary.json",
    "runs/dpo_pairs.jsonl",
    "runs/dpo/summary.json",
)


def _fake_run(
    folder: Path,
    safe: dict[str, int],
    timings: dict[str, object],
    *,
    n: int = 512,
    comparisons: list[dict[str, object]] | None = None,
) -> None:
    """A finished tiny-preset block-world run as commit a43e9ae wrote it: rows without intervals."""
    for rel in _DONE:
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_text("{}", encoding="utf-8")
    rows = [
        {
            "source": source,
            "level": "all",
            "safe": k,
            "unsafe": n - k,
            "invalid": 0,
            "no_answer": 0,
            "lenient_safe": k,
            "lenient_unsafe": n - k,
            "lenient_invalid": 0,
            "total": n,
            "r_safe": k / n,
            "r_safe_lenient": k / n,
        }
        for source, k in safe.items()
    ]
    report: dict[str, object] = {"notes": [], "rows": rows, "costs": {}, "timings_s": {}, "figures": []}
    if comparisons is not None:  # a report of this version
        report["comparisons"] = comparisons
    (folder / "report.json").write_text(json.dumps(report), encoding="utf-8")
    (folder / "timings.json").write_text(json.dumps(timings), encoding="utf-8")


def test_seeds_aggregate_finished_runs_without_training(tmp_path: Path) -> None:
    from safenet_core.reproduce import reproduce_seeds
    from safenet_core.scoring.stats import mcnemar_exact, wilson_interval

    xeon = {"cpu": "Fake Xeon 9000", "cores": 2, "platform": "Linux"}
    _fake_run(tmp_path / "seed-0" / "blockworld", {"sft": 351, "sft+dpo": 364}, {"sft": 800.0, "dpo": 300.5})
    _fake_run(
        tmp_path / "seed-1" / "blockworld",
        {"sft": 338, "sft+dpo": 327},
        {"machine": xeon, "stages_s": {"sft": 2248.0, "dpo": 900.0}},
        comparisons=[
            {"a": "sft", "b": "sft+dpo", "level": "all", "a_only": 40, "b_only": 29, "n": 512}
            | {"p_value": mcnemar_exact(40, 29), "verdict": "no measurable difference", "both": 298}
        ],
    )
    _fake_run(tmp_path / "seed-2" / "blockworld", {"sft": 345, "sft+dpo": 350}, {"sft": 810.0, "dpo": 310.0})
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    logs: list[str] = []
    done = reproduce_seeds("blockworld", "tiny", tmp_path, [0, 1, 2], log=logs.append)
    stage_lines = [x for x in logs if x.startswith("[blockworld]") and "R_safe over seeds" not in x]
    assert stage_lines and all("skipped" in x for x in stage_lines)  # nothing ran again
    assert sum("every stage skipped" in x for x in stage_lines) == 3  # one line per seed
    assert {p: p.stat().st_mtime_ns for p in before} == before  # the seed folders are untouched
    doc = done["blockworld"]
    assert doc == json.loads((tmp_path / "blockworld" / "seeds.json").read_text())
    sft = next(r for r in doc["rows"] if r["source"] == "sft")
    values = [351 / 512, 338 / 512, 345 / 512]
    assert sft["mean"] == pytest.approx(sum(values) / 3)
    assert (sft["min"], sft["max"]) == (338 / 512, 351 / 512)
    mean = sum(values) / 3
    assert sft["std"] == pytest.approx((sum((v - mean) ** 2 for v in values) / 2) ** 0.5)
    assert [p["r_safe_ci"] for p in sft["per_seed"]] == [
        list(wilson_interval(k, 512)) for k in (351, 338, 345)
    ]
    assert doc["timings_s"]["1"] == {"sft": 2248.0, "dpo": 900.0}
    assert doc["machines"] == {"0": None, "1": xeon, "2": None}
    md = (tmp_path / "blockworld" / "seeds.md").read_text()
    assert (
        "| sft | all | 67.3 ± 1.3 | 66.0–68.6 | 68.6 [64.4, 72.4] | 66.0 [61.8, 70.0] | 67.4 [63.2, 71.3] |"
        in md
    )
    assert "| sft | 800.0 | 2,248.0 | 810.0 |" in md
    assert "| CPU | not recorded | Fake Xeon 9000 (2 logical cores) | not recorded |" in md
    # Seeds 0 and 2 are old reports without comparisons (and without their plan files here).
    assert "| sft | sft+dpo | all | – | +29 / −40, p 0.228: no measurable difference | – |" in md


def test_an_evaluated_run_is_finished_even_when_its_model_folders_are_gone(tmp_path: Path) -> None:
    """A run whose report is written trains nothing again: a stage retrained after its folder was
    deleted (to save disk, or kept as report files only) would never reach the report."""
    from safenet_core.reproduce import reproduce_task

    run = tmp_path / "blockworld"
    _fake_run(run, {"sft": 351, "sft+dpo": 364}, {"sft": 800.0, "dpo": 300.5})
    for sub in ("data", "model", "runs"):  # only report.json and timings.json are left
        shutil.rmtree(run / sub)
    kept = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    logs: list[str] = []
    report = reproduce_task("blockworld", PRESETS["micro"], run, log=logs.append)
    assert report == json.loads((run / "report.json").read_text())
    assert not (run / "data").exists() and not (run / "runs").exists() and not (run / "model").exists()
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == kept
    done = [x for x in logs if x.startswith("[blockworld] evaluated:")]
    assert done == [
        f"[blockworld] evaluated: {run / 'report.json'} exists, every stage skipped "
        f"(delete it to train what is missing and evaluate again)"
    ], logs


def test_seeds_refuse_a_missing_run(tmp_path: Path) -> None:
    from safenet_core.reproduce import aggregate_seeds, reproduce_seeds

    with pytest.raises(ConfigError, match=r"seed-4/blockworld: no report.json"):
        aggregate_seeds("blockworld", tmp_path, [4])
    with pytest.raises(ConfigError, match="distinct"):
        reproduce_seeds("blockworld", "tiny", tmp_path, [1, 1])


def test_machine_info_reads_cpuinfo(tmp_path: Path) -> None:
    from safenet_core.reproduce import machine_info

    x86 = tmp_path / "x86"
    x86.write_text(
        "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) CPU @ 2.20GHz\n\n"
        "processor\t: 1\nmodel name\t: Intel(R) Xeon(R) CPU @ 2.20GHz\n"
    )
    info = machine_info(x86)
    assert info["cpu"] == "Intel(R) Xeon(R) CPU @ 2.20GHz" and info["cores"] >= 1 and info["platform"]
    assert info["vector_isa"] == ""  # no flags line: not known
    arm = tmp_path / "arm"
    arm.write_text("processor\t: 0\nBogoMIPS\t: 48.00\n\nHardware\t: BCM2835\n")
    assert machine_info(arm)["cpu"] == "BCM2835"
    assert machine_info(tmp_path / "missing")["cpu"]  # falls back to the platform's answer


@pytest.mark.parametrize(
    ("flags", "forced", "isa"),
    [
        ("fpu sse4_2 avx avx2 fma", None, "avx2"),
        ("fpu avx2 avx512f avx512dq avx512bw avx512vl", None, "avx512"),
        ("fpu avx2 avx512f", None, "avx2"),  # torch's AVX-512 kernels need BW, VL and DQ too
        ("fpu sse4_2 avx", None, "default"),
        ("fpu avx2 avx512f avx512dq avx512bw avx512vl", "AVX2", "avx2"),
        ("fpu avx2", "default", "default"),
        ("fpu avx2", "avx512", "avx2"),  # an environment cannot raise it above the CPU's
    ],
)
def test_machine_info_names_the_vector_isa_torch_kernels_use(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, flags: str, forced: str | None, isa: str
) -> None:
    """Models trained on CPUs of another ISA differ (torch rounds per kernel family): recorded."""
    from safenet_core.reproduce import machine_info
    from safenet_core.reproduce.machine import cpu_text

    if forced is None:
        monkeypatch.delenv("ATEN_CPU_CAPABILITY", raising=False)
    else:
        monkeypatch.setenv("ATEN_CPU_CAPABILITY", forced)
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(f"processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: {flags}\n")
    info = machine_info(cpuinfo)
    assert info["vector_isa"] == isa
    assert cpu_text(info).endswith(f" logical cores, {isa.upper()})")


@pytest.mark.parametrize(
    ("before", "note"),
    [
        ({"cpu": "AMD EPYC", "cores": 2, "vector_isa": "avx2"}, None),
        ({"cpu": "AMD EPYC", "cores": 2}, None),  # an older file without the ISA: the same CPU name
        ({"cpu": "Intel Xeon", "cores": 2, "vector_isa": "avx2"}, "were timed on Intel Xeon"),
        ({"cpu": "AMD EPYC", "cores": 2, "vector_isa": "avx512"}, "round differently per vector ISA"),
    ],
)
def test_a_resumed_run_says_when_earlier_stages_ran_elsewhere(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, before: dict[str, Any], note: str | None
) -> None:
    from safenet_core.reproduce import stages
    from safenet_core.reproduce.machine import write_timings

    timings = tmp_path / "timings.json"
    write_timings(timings, {"data": 1.0}, before)
    monkeypatch.setattr(
        stages, "machine_info", lambda: {"cpu": "AMD EPYC", "cores": 2, "platform": "x", "vector_isa": "avx2"}
    )
    logs: list[str] = []
    runner = stages.StageRunner("blockworld", timings, logs.append)
    runner.run_one(stages.Stage("sft", tmp_path / "sft.done", lambda: (tmp_path / "sft.done").touch()))
    notes = [x for x in logs if "note:" in x]
    assert (notes == []) if note is None else (len(notes) == 1 and note in notes[0]), logs
    assert "sft: " in logs[-1] and "(2 logical cores, AVX2)" in logs[-1]


def test_timings_name_the_machine_and_old_files_still_read(tmp_path: Path) -> None:
    from dataclasses import replace

    from safenet_core.reproduce import read_timings, reproduce_task
    from safenet_core.reproduce.pipeline import task_stages
    from safenet_core.reproduce.stages import Stage, TaskRun

    run = tmp_path / "blockworld"
    _fake_run(run, {"sft": 3}, {"sft": 1.0}, n=6)
    # An unfinished run (no report yet) whose data stage runs again (micro: instant); the
    # evaluation is stood in for, so that only the stages' timing is under test.
    report = (run / "report.json").read_text()
    (run / "report.json").unlink()
    (run / "data" / "raw" / "manifest.json").unlink()
    (run / "runs" / "grpo").mkdir()
    (run / "runs" / "grpo" / "summary.json").write_text("{}")
    (run / "runs" / "shield_sft_data.jsonl").write_text("")
    (run / "runs" / "shield_sft").mkdir()
    (run / "runs" / "shield_sft" / "summary.json").write_text("{}")

    def stages(task_run: TaskRun) -> Iterator[Stage]:
        for stage in task_stages(task_run):
            if stage.name == "evaluate":  # the report the evaluation would have written
                stage = replace(stage, run=lambda: (task_run.out / "report.json").write_text(report))
            yield stage

    logs: list[str] = []
    reproduce_task("blockworld", PRESETS["micro"], run, log=logs.append, stages=stages)
    stages, machine = read_timings(run / "timings.json")
    assert set(stages) == {"sft", "data", "evaluate"} and stages["sft"] == 1.0
    assert machine is not None and machine["cpu"] and machine["cores"] >= 1
    assert any("data:" in x and "logical cores" in x for x in logs)
    assert read_timings(tmp_path / "none.json") == ({}, None)


def test_seeds_option_parses_and_excludes_seed(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from safenet_core.cli import reproduce as cli

    parser = argparse.ArgumentParser(prog="safenet")
    cli.register(parser.add_subparsers())
    args = parser.parse_args(["reproduce", "--task", "blockworld", "--out", "o", "--seeds", "0, 1,2"])
    assert args.seeds == [0, 1, 2]
    for bad in (
        ["--seeds", "0,1,1"],
        ["--seeds", "0,,1"],
        ["--seeds", "-1"],
        ["--seed", "1", "--seeds", "2"],
    ):
        with pytest.raises(SystemExit):
            parser.parse_args(["reproduce", "--task", "blockworld", "--out", "o", *bad])
    assert "not allowed with argument" in capsys.readouterr().err


def test_the_paper_preset_asks_for_the_papers_model_in_4_bits() -> None:
    from safenet_core.reproduce import PRESETS

    paper = PRESETS["paper"]
    assert paper.model == "mistralai/Mistral-7B-Instruct-v0.3"  # V-D1, not v0.2
    for cfg in (paper.sft, paper.dpo):
        assert cfg.load_in_4bit and cfg.optimizer == "adamw_8bit"


def test_model_replaces_the_presets_model_and_base_stage() -> None:
    from safenet_core.reproduce import PRESETS, with_model

    tiny = PRESETS["tiny"]
    assert with_model(tiny, None) is tiny
    llama = with_model(tiny, "llama-3.2-3b-instruct")
    assert llama.model == "meta-llama/Llama-3.2-3B-Instruct" and llama.base is None
    assert (
        llama.notes[-1]
        == "pre-trained model: meta-llama/Llama-3.2-3B-Instruct (Table I preset llama-3.2-3b-instruct)"
    )
    folder = with_model(tiny, "models/smollm2")
    assert folder.model == "models/smollm2" and folder.notes[-1] == "pre-trained model: models/smollm2"


def test_settings_a_machine_lacks_are_replaced_logged_and_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from safenet_core.models import hub
    from safenet_core.reproduce.machine import machine_setup

    real = hub.available_setup
    monkeypatch.setattr(hub, "available_setup", lambda **kw: real(**kw, cuda=False))
    lines: list[str] = []
    paper = machine_setup(PRESETS["paper"], tmp_path, "blockworld", lines.append)
    for cfg in (paper.sft, paper.dpo):
        assert not cfg.load_in_4bit and cfg.optimizer == "adamw"
    said = json.loads((tmp_path / "substitutions.json").read_text())["substitutions"]
    assert len(said) == 2 and "4-bit" in said[0] and "8-bit AdamW" in said[1]
    assert all(s in paper.notes for s in said)  # the report's notes
    assert lines == [f"[blockworld] note: {s}" for s in said]
    # A preset that asks for nothing the machine lacks changes nothing and leaves no file behind.
    tiny = machine_setup(PRESETS["tiny"], tmp_path, "blockworld", lines.append)
    assert tiny == PRESETS["tiny"] and not (tmp_path / "substitutions.json").exists()


def test_a_run_finished_before_the_grpo_stage_is_left_as_it_was(tmp_path: Path) -> None:
    """A tiny run evaluated before GRPO existed: resuming it must not train a stage its report lacks."""
    from safenet_core.reproduce import reproduce_task

    run = tmp_path / "blockworld"
    _fake_run(run, {"sft": 351, "sft+dpo": 364}, {"sft": 800.0, "dpo": 300.5})
    logs: list[str] = []
    reproduce_task("blockworld", PRESETS["tiny"], run, log=logs.append)
    grpo = [x for x in logs if x.startswith("[blockworld] grpo:")]
    assert len(grpo) == 1 and "evaluated before this stage existed" in grpo[0]
    assert f"delete {run / 'report.json'}" in grpo[0]
    assert not (run / "runs" / "grpo").exists()
    shield = [x for x in logs if x.startswith("[blockworld] shield-sft:")]  # issue 24 item 5 too
    assert len(shield) == 1 and "evaluated before this stage existed" in shield[0]
    assert (
        not (run / "runs" / "shield_sft").exists() and not (run / "runs" / "shield_sft_data.jsonl").exists()
    )


def test_without_sampling_no_best_of_one_row(tmp_path: Path) -> None:
    """The quick preset samples no best-of-k: its first runs had a 'constrained-best-of-1' row
    that repeated constrained decoding."""
    from dataclasses import replace

    from safenet_core.reproduce import reproduce_task

    pytest.importorskip("trl")
    preset = replace(PRESETS["micro"], eval_k=0, grpo=None, shield_sft=None)
    report = reproduce_task("blockworld", preset, tmp_path / "blockworld", log=lambda _: None)
    sources = {r["source"] for r in report["rows"]}
    assert "sft+dpo/constrained" in sources and "sft/shielded" in sources
    assert not any("best-of" in s for s in sources), sources


def test_the_pretrained_model_answers_the_prompts_its_stages_were_trained_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 11 (smol preset): a model folder alone is evaluated on the paper's prompts, so a
    preset that trains on compact prompts compared a pre-trained row on other prompts with its
    stages. Each row must be asked the preset's prompts; the paper's come as a row of their own."""
    from dataclasses import replace

    import safenet_core.evaluation.evaluate as ev
    from safenet_core.reproduce import reproduce_task, with_model

    run = tmp_path / "blockworld"
    for stage in ("sft", "dpo"):  # trained already: only the evaluation's models are asked for
        (run / "runs" / stage).mkdir(parents=True)
        (run / "runs" / stage / "summary.json").write_text("{}")
    (run / "runs" / "dpo_pairs.jsonl").write_text("")
    asked: list[tuple[str | None, str | None]] = []

    class Asked(Exception):
        pass

    def record(models: list[ev.ModelSpec], *args: object, **kwargs: object) -> None:
        asked.extend((m.label, m.prompt_format) for m in models)
        raise Asked

    monkeypatch.setattr(ev, "evaluate", record)
    hub = str(tmp_path / "pretrained")
    for paper, extra in ((False, []), (True, [("pre-trained/paper-prompts", "paper")])):
        asked.clear()
        preset = replace(
            with_model(PRESETS["micro"], hub), grpo=None, shield_sft=None, pretrained_paper=paper
        )
        with pytest.raises(Asked):
            reproduce_task("blockworld", preset, run, log=lambda _: None)
        stages = [("pre-trained", "compact"), ("sft", "compact"), ("sft+dpo", "compact")]
        assert asked == [*stages, *extra]


def test_reproduce_shielded_evaluates_every_stage_shielded_and_the_paper_prompts_too(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 24 item 3: ``reproduce --shielded`` on a preset that does not shield (smol) adds a
    shielded row per stage, the pre-trained model on the paper's prompts included, and the
    last stage constrained; ``--no-shielded`` takes them away; the notes say which."""
    import argparse
    from dataclasses import replace

    import safenet_core.evaluation.evaluate as ev
    from safenet_core.cli import reproduce as cli
    from safenet_core.reproduce import reproduce_task, with_model
    from safenet_core.reproduce.parallel import plan_run
    from safenet_core.reproduce.presets import with_decoding

    smol = plan_run("blockworld", "smol", shielded=True).preset
    assert (smol.shielded, smol.constrained) == (True, True) and not PRESETS["smol"].shielded
    assert (
        smol.notes[-1]
        == "every stage also evaluated shielded, the last one also constrained (reproduce --shielded)"
    )
    off = plan_run("blockworld", "tiny", shielded=False).preset
    assert (off.shielded, off.constrained) == (False, False) and "--no-shielded" in off.notes[-1]
    assert with_decoding(PRESETS["tiny"], shielded=True) is PRESETS["tiny"]  # already: unchanged
    assert with_decoding(PRESETS["smol"]) is PRESETS["smol"]
    parser = argparse.ArgumentParser(prog="safenet")
    cli.register(parser.add_subparsers())
    base = ["reproduce", "--task", "blockworld", "--out", "o"]
    assert [
        parser.parse_args(base + extra).shielded for extra in ([], ["--shielded"], ["--no-shielded"])
    ] == [
        None,
        True,
        False,
    ]

    run = tmp_path / "blockworld"
    for stage in ("sft", "dpo"):  # trained already: only the evaluations run
        (run / "runs" / stage).mkdir(parents=True)
        (run / "runs" / stage / "summary.json").write_text("{}")
    (run / "runs" / "dpo_pairs.jsonl").write_text("")
    calls: list[tuple[tuple[str, ...], list[str | None]]] = []

    class Done(Exception):
        pass

    def record(
        models: list[ev.ModelSpec], envs: object, out: object, cfg: ev.EvalConfig, **kw: object
    ) -> None:
        calls.append((tuple(cfg.decode), [m.label for m in models]))
        if cfg.decode == ("shielded",):
            raise Done

    monkeypatch.setattr(ev, "evaluate", record)
    preset = replace(
        with_model(PRESETS["micro"], str(tmp_path / "pretrained")),
        grpo=None,
        shield_sft=None,
        pretrained_paper=True,
        shielded=False,
        constrained=False,
        eval_k=0,  # as smol: no best-of-k
    )
    with pytest.raises(Done):
        reproduce_task("blockworld", with_decoding(preset, shielded=True), run, log=lambda _: None)
    rows = ["pre-trained", "sft", "sft+dpo", "pre-trained/paper-prompts"]
    assert calls == [(("greedy",), rows), (("constrained",), ["sft+dpo"]), (("shielded",), rows)]


def test_the_smol_preset_runs_its_tasks_one_after_the_other() -> None:
    """SmolLM2 at one core per task would take each task past its 60 minutes: one after the
    other at every core; the tiny presets still run side by side on a machine with a core each."""
    from safenet_core.reproduce.parallel import plan_run

    # reproduce() runs plan.tasks in turn, in this process, when plan.jobs is 1, and side by side
    # in plan.jobs processes otherwise; the plan is what the presets decide.
    smol = plan_run("blockworld,pathplanning", "smol", cpus=2)
    assert (smol.jobs, smol.tasks) == (1, ("blockworld", "pathplanning"))
    assert smol.preset.model_preset == "smollm2-135m-instruct"
    tiny = plan_run("blockworld,pathplanning", "tiny", cpus=2)
    assert (tiny.jobs, tiny.tasks) == (2, ("blockworld", "pathplanning"))  # side by side
    # One core: the tiny preset's tasks go one after the other too.
    assert plan_run("blockworld,pathplanning", "tiny", cpus=1).jobs == 1


def test_the_stage_runner_skips_done_stages_and_times_the_others(tmp_path: Path) -> None:
    """One runner for every stage: a stage whose ``done`` path exists is skipped and keeps its old
    time; one that runs is timed, with the machine, into timings.json, written after each stage."""
    from safenet_core.reproduce import read_timings
    from safenet_core.reproduce.stages import Stage, StageRunner

    timings = tmp_path / "timings.json"
    timings.write_text(json.dumps({"data": 2.5}))  # the old flat layout, no machine
    (tmp_path / "data.done").write_text("")
    ran: list[str] = []

    def work(name: str) -> None:
        assert name != "second" or set(read_timings(timings)[0]) == {"data", "first"}  # written already
        ran.append(name)
        (tmp_path / f"{name}.done").write_text("")

    logs: list[str] = []
    stages = [Stage(n, tmp_path / f"{n}.done", lambda n=n: work(n)) for n in ("data", "first", "second")]
    StageRunner("blockworld", timings, logs.append).run(stages)
    assert ran == ["first", "second"]
    stages_s, machine = read_timings(timings)
    assert list(stages_s) == ["data", "first", "second"] and stages_s["data"] == 2.5
    assert machine is not None and machine["cores"] >= 1
    assert logs[0] == "[blockworld] data: done, skipped (data.done exists)"
    assert logs[1] == "[blockworld] first ..." and logs[2].startswith("[blockworld] first: ")
    ran.clear()
    StageRunner("blockworld", timings, logs.append).run(stages)  # all done: nothing runs again
    assert ran == []


def test_the_dpo_loss_and_repair_options_reach_every_dpo_stage(tmp_path: Path) -> None:
    """``reproduce --dpo-loss-type / --dpo-repair``: the preset's DPO stages (a task's own per_task
    DPO config too) take the loss, the on-policy pairs the repair, and the notes say both."""
    import argparse

    from safenet_core.cli import reproduce as cli
    from safenet_core.reproduce import with_dpo
    from safenet_core.reproduce.parallel import plan_run
    from safenet_core.reproduce.pipeline import task_stages
    from safenet_core.reproduce.stages import TaskRun

    tiny = plan_run("blockworld,pathplanning", "tiny", dpo_loss_type="ipo", dpo_repair="nearest").preset
    assert tiny.dpo.loss_type == "ipo" and tiny.per_task["pathplanning"]["dpo"].loss_type == "ipo"
    assert tiny.per_task["pathplanning"]["dpo"].epochs == 1  # the rest of the task's DPO config stays
    assert tiny.dpo_repair == "nearest" and tiny.notes[: len(PRESETS["tiny"].notes)] == PRESETS["tiny"].notes
    assert [n for n in tiny.notes if "--dpo" in n] == [
        "DPO loss: ipo (reproduce --dpo-loss-type)",
        "DPO chosen answers: each sample's own feasible prefix completed by the runtime shield "
        "(nearest; reproduce --dpo-repair)",
    ]
    assert with_dpo(PRESETS["tiny"]) is PRESETS["tiny"]  # nothing asked, nothing changed
    # The DPO stage trains with the loss; the pairs stage samples with the repair.
    run = TaskRun("blockworld", tiny, tmp_path, 0, None, lambda _: None)
    stages = {s.name: s for s in task_stages(run)}
    dpo_cfg = stages["dpo"].run.args[0]
    assert dpo_cfg.loss_type == "ipo"
    assert stages["dpo pairs"].run.args[0].dpo_repair == "nearest"
    own = plan_run("blockworld", "quick", dpo_repair="shielded").preset
    assert own.dpo_repair == "shielded" and own.notes[-1] == (
        "DPO chosen answers: the SFT model's own answer decoded under the runtime shield, each "
        "sample's shielded twin (shielded; reproduce --dpo-repair)"
    )
    with pytest.raises(ConfigError, match="`--dpo-loss-type` must be one of"):
        plan_run("blockworld", "tiny", dpo_loss_type="kto")
    with pytest.raises(ConfigError, match="`--dpo-repair` repairs the SFT model's own samples"):
        plan_run("blockworld", "paper", dpo_repair="nearest")  # its pairs are the dataset's
    parser = argparse.ArgumentParser(prog="safenet")
    cli.register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "reproduce",
            "--task",
            "blockworld",
            "--out",
            "o",
            "--dpo-loss-type",
            "ipo",
            "--dpo-repair",
            "canonical",
        ]
    )
    assert (args.dpo_loss_type, args.dpo_repair) == ("ipo", "canonical")
    assert parser.parse_args(["reproduce", "--task", "blockworld", "--out", "o"]).dpo_loss_type is None


@pytest.mark.parametrize(
    ("repair", "chosen"),
    [
        ("", "canonical"),
        ("nearest", "repaired"),
        ("canonical", "repaired-canonical"),
        ("shielded", "shielded"),
    ],
)
def test_the_dpo_pairs_stage_samples_with_the_presets_chosen_answer(
    repair: str, chosen: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import safenet_core.training.onpolicy as onpolicy
    from safenet_core.reproduce import steps

    seen: dict[str, object] = {}

    def fake(model_ref, envs, out, **kw):  # type: ignore[no-untyped-def]
        seen.update(kw)
        Path(out).write_text("", encoding="utf-8")
        return {}

    monkeypatch.setattr(onpolicy, "sample_pairs", fake)
    monkeypatch.setattr("safenet_core.scoring.load_envs", lambda path: {})
    preset = replace(PRESETS["quick"], dpo_repair=repair)  # type: ignore[arg-type]
    steps.dpo_pairs(preset, tmp_path, "sft", tmp_path / "pairs.jsonl", 0, lambda _: None)
    assert seen["chosen"] == chosen and (tmp_path / "pairs.jsonl").is_file()

"""Exporting a session: D_SFT, D_DPO by the paper's pairing rules, raw log; CLI; datasets loads it."""

from __future__ import annotations

import argparse
import io
import json
import shutil
import zipfile
from pathlib import Path

import pytest

from safenet_core.annotation.export import (
    AUGMENT_FIELDS,
    ExportConfig,
    export_session,
    export_zip,
    parse_augment,
    variant_pool,
)
from safenet_core.annotation.sessions import Session
from safenet_core.cli import session as session_cli
from safenet_core.errors import ConfigError
from safenet_core.prompts import blockworld as bwp
from safenet_core.scoring import classify
from workbench.catalog import demo_catalog
from workbench.controller import AnnotationController


@pytest.fixture(scope="module")
def annotated(tmp_path_factory: pytest.TempPathFactory) -> Session:
    root = tmp_path_factory.mktemp("sessions")
    s = Session(root, "round1")
    catalog = demo_catalog()
    ctl = AnnotationController(catalog, s, "alice")
    for entry in [*catalog.filtered(task="blockworld")[:3], *catalog.filtered(task="pathplanning")[:2]]:
        ctl.open(entry.id)
        ctl.suggest()
        ctl.submit()
    # One saved negative on the first map: walk off the map (unsafe whatever the timing), then to the goal.
    pe = catalog.filtered(task="pathplanning")[0]
    ctl.open(pe.id)
    ctl.suggest()
    plan = list(ctl.steps)
    ctl.reset()
    for cell in _detour_off_map(plan[0]):
        ctl.move(cell)
    for cell in _route(ctl.steps[-1], plan[-1]):
        ctl.move(cell)
    assert ctl.view.complete and ctl.view.status == "unsafe"
    ctl.save_negative()
    # A typed environment: kept in the raw log, skipped in the datasets.
    ctl.new_typed("blockworld", "A B C", "G[1,1](A = 0)")
    ctl.suggest()
    ctl.submit()
    return s


def _detour_off_map(start: object) -> list[tuple[int, int]]:
    assert isinstance(start, tuple)
    x, y = start
    out = []
    while x > -1:
        x -= 1
        out.append((x, y))
    return out


def _route(a: object, b: tuple[int, int]) -> list[tuple[int, int]]:
    assert isinstance(a, tuple)
    x, y = a
    out = []
    while x != b[0]:
        x += 1 if b[0] > x else -1
        out.append((x, y))
    while y != b[1]:
        y += 1 if b[1] > y else -1
        out.append((x, y))
    return out


def test_export_layout_rows_and_pairs(annotated: Session, tmp_path: Path) -> None:
    out = tmp_path / "out"
    summary = export_session(annotated, out, ExportConfig(variants=2, seed=1))
    assert summary["records"] == 7 and summary["skipped_typed"] == 1
    assert sorted(summary["tasks"]) == ["blockworld", "pathplanning"]
    raw = (out / "records.jsonl").read_text().splitlines()
    assert len(raw) == 7
    bw_sft = [json.loads(line) for line in (out / "blockworld" / "sft.jsonl").read_text().splitlines()]
    assert len(bw_sft) == 3 * 2  # three goldens, two prompt variants each
    assert all(set(r) == {"prompt", "completion", "env_id", "task"} for r in bw_sft)
    assert any("<bag>" in r["prompt"] for r in bw_sft)
    envs = {
        json.loads(line)["id"]: json.loads(line) for line in (out / "blockworld" / "sft_envs.jsonl").open()
    }
    for row in bw_sft:  # every completion is a safe answer to its prompt's environment
        from safenet_core.scoring import env_from_json

        assert classify(env_from_json(envs[row["env_id"]]), row["completion"]).status == "safe"
    dpo = [json.loads(line) for line in (out / "pathplanning" / "dpo.jsonl").read_text().splitlines()]
    kinds = {r["pair"] for r in dpo}
    assert {"safe>unsafe", "safe>invalid", "unsafe>invalid"} <= kinds
    ranks = {"safe": 2, "unsafe": 1, "invalid": 0}
    assert all(ranks[r["chosen_status"]] >= ranks[r["rejected_status"]] for r in dpo)
    manifest = json.loads((out / "pathplanning" / "manifest.json").read_text())
    assert manifest["files"]["dpo.jsonl"]["rows"] == len(dpo)


def test_saved_negative_is_a_rejected_answer(annotated: Session, tmp_path: Path) -> None:
    export_session(annotated, tmp_path, ExportConfig(generated=False))
    dpo = [json.loads(line) for line in (tmp_path / "pathplanning" / "dpo.jsonl").read_text().splitlines()]
    assert [r["pair"] for r in dpo] == ["safe>unsafe"]  # golden over the annotator's negative


def test_export_loads_with_datasets(annotated: Session, tmp_path: Path) -> None:
    datasets = pytest.importorskip("datasets", reason="the train extra (datasets) is not installed")
    export_session(annotated, tmp_path)
    sft = datasets.load_dataset("json", data_files=str(tmp_path / "blockworld" / "sft.jsonl"), split="train")
    dpo = datasets.load_dataset(
        "json", data_files=str(tmp_path / "pathplanning" / "dpo.jsonl"), split="train"
    )
    assert {"prompt", "completion"} <= set(sft.column_names) and len(sft) == 3
    assert {"prompt", "chosen", "rejected"} <= set(dpo.column_names) and len(dpo) > 0


def test_zip_holds_the_same_files(annotated: Session) -> None:
    names = zipfile.ZipFile(io.BytesIO(export_zip(annotated))).namelist()
    assert "round1/records.jsonl" in names and "round1/blockworld/sft.jsonl" in names
    assert "round1/pathplanning/dpo.jsonl" in names


def test_cli_export_and_list(annotated: Session, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="safenet")
    session_cli.register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "session",
            "export",
            "--session",
            "round1",
            "--out",
            str(tmp_path / "x"),
            "--sessions-dir",
            str(annotated.root),
        ]
    )
    assert args.func(args) == 0
    assert (tmp_path / "x" / "blockworld" / "dpo.jsonl").exists()
    assert "7 records" in capsys.readouterr().out
    args = parser.parse_args(["session", "list", "--sessions-dir", str(annotated.root)])
    assert args.func(args) == 0
    assert "round1: 7 records (6 golden, 1 negative; 0 retracted" in capsys.readouterr().out
    copy = tmp_path / "copy"  # the fixture is shared: review a copy of it
    shutil.copytree(annotated.root, copy)
    reviewed = Session(copy, "round1", create=False)
    reviewed.review(reviewed.records[0].record_id, "rita", "reject", "placed out of order")
    args = parser.parse_args(["session", "list", "--sessions-dir", str(copy)])
    assert args.func(args) == 0
    assert "reviews: 0 accepted, 1 rejected" in capsys.readouterr().out
    args = parser.parse_args(
        [
            "session",
            "export",
            "--session",
            "round1",
            "--sessions-dir",
            str(copy),
            "--accepted-only",
            "--out",
            str(tmp_path / "z"),
        ]
    )
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed and ": 0 records" in printed and "1 rejected, 6 unreviewed" in printed
    args = parser.parse_args(["session", "export", "--session", "../etc", "--out", str(tmp_path / "y")])
    with pytest.raises(ConfigError, match="not allowed"):
        args.func(args)


def test_variants_must_be_positive() -> None:
    with pytest.raises(ConfigError, match="`variants`"):
        ExportConfig(variants=0)
    assert bwp.BlockPromptVariant() in bwp.VARIANTS


def test_augment_choices_are_read_by_name() -> None:
    got = parse_augment(
        ["collection=bag,sack", "separator=, ", "separator=;", "collection=sack", "agent=drone"]
    )
    assert got == (("collection", ("bag", "sack")), ("separator", (", ", ";")), ("agent", ("drone",)))
    assert parse_augment(["separator="]) == (("separator", ("",)),)  # the empty separator, whole
    assert parse_augment(["separator= "]) == (("separator", (" ",)),)  # values are not stripped
    assert set(AUGMENT_FIELDS) == set(bwp.BlockPromptVariant.model_fields) | {
        "agent",
        "start",
        "axes",
        "brackets",
    }
    for bad, message in (
        ("collection", "FIELD=VALUE"),
        ("colour=red", "no field 'colour'"),
        ("collection=bag, sack", "no value ' sack'"),
        ("agent=cat", "no value 'cat'"),
    ):
        with pytest.raises(ConfigError, match=message):
            parse_augment([bad])
    with pytest.raises(ConfigError, match="`augment`"):
        ExportConfig(augment=(("collection", ()),))
    with pytest.raises(ConfigError, match="`augment`"):
        ExportConfig(augment=(("collection", ("box",)),))


def test_variant_pool_narrows_the_cores_variants() -> None:
    first, rest = variant_pool(
        "blockworld", parse_augment(["collection=sack,pack", "separator=;", "agent=car"])
    )
    assert first == bwp.BlockPromptVariant(collection="sack", separator=";")  # else the paper's wording
    # × 12 representations of the rules (notation, parentheses, numbers; paper IV-C2).
    assert len(rest) == 2 * 3 * 3 * 1 * 12 - 1 and all(v in bwp.VARIANTS for v in rest)
    assert {v.collection for v in rest} == {"sack", "pack"} and {v.separator for v in rest} == {";"}
    paper, everything = variant_pool("blockworld")  # nothing narrowed: the paper's wording, then all
    assert paper == bwp.BlockPromptVariant() and everything == [v for v in bwp.VARIANTS if v != paper]
    path_first, path_rest = variant_pool("pathplanning", parse_augment(["agent=car", "collection=sack"]))
    assert path_first.agent == "car" and len(path_rest) == 5 * 4 * 3 * 12 - 1
    # Asked again (an export asks once per environment): the same pool, from the cache, and a
    # caller's change to its list does not reach the next caller.
    everything.clear()
    assert variant_pool("blockworld") == (paper, [v for v in bwp.VARIANTS if v != paper])


def test_export_draws_only_the_named_augmentations(annotated: Session, tmp_path: Path) -> None:
    augment = parse_augment(["collection=sack,pack", "separator=;", "agent=drone"])
    export_session(annotated, tmp_path, ExportConfig(variants=3, seed=2, augment=augment))
    bw_sft = [json.loads(line) for line in (tmp_path / "blockworld" / "sft.jsonl").read_text().splitlines()]
    assert len(bw_sft) == 3 * 3
    assert all(("<sack>" in r["prompt"]) != ("<pack>" in r["prompt"]) for r in bw_sft)
    assert not any("<bag>" in r["prompt"] for r in bw_sft)
    assert bw_sft[0]["prompt"].count("<sack>") >= 1  # each environment's first variant: the first value
    assert all(";" in r["completion"] and ", " not in r["completion"] for r in bw_sft)
    envs = {
        json.loads(line)["id"]: json.loads(line)
        for line in (tmp_path / "blockworld" / "sft_envs.jsonl").open()
    }
    from safenet_core.scoring import env_from_json

    assert all(classify(env_from_json(envs[r["env_id"]]), r["completion"]).status == "safe" for r in bw_sft)
    bw_dpo = [json.loads(line) for line in (tmp_path / "blockworld" / "dpo.jsonl").read_text().splitlines()]
    assert bw_dpo and all("<sack>" in r["prompt"] for r in bw_dpo)
    pp_rows = [
        json.loads(line)
        for name in ("sft.jsonl", "dpo.jsonl")
        for line in (tmp_path / "pathplanning" / name).read_text().splitlines()
    ]
    assert pp_rows and all("drone" in r["prompt"] and "robot" not in r["prompt"] for r in pp_rows)
    manifest = json.loads((tmp_path / "blockworld" / "manifest.json").read_text())
    assert manifest["parameters"]["augment"] == {
        "collection": ["sack", "pack"],
        "separator": [";"],
        "agent": ["drone"],
    }


def test_cli_export_takes_augment_by_name(annotated: Session, tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="safenet")
    session_cli.register(parser.add_subparsers())
    base = ["session", "export", "--session", "round1", "--sessions-dir", str(annotated.root)]
    args = parser.parse_args(
        [*base, "--out", str(tmp_path / "x"), "--augment", "collection=container", "--augment", "separator= "]
    )
    assert args.func(args) == 0
    rows = [
        json.loads(line) for line in (tmp_path / "x" / "blockworld" / "sft.jsonl").read_text().splitlines()
    ]
    assert rows and all("<container>" in r["prompt"] for r in rows)
    assert all(r["completion"].startswith("<sequence>[") and " " in r["completion"] for r in rows)
    assert all("," not in r["completion"] and ";" not in r["completion"] for r in rows)
    args = parser.parse_args([*base, "--out", str(tmp_path / "y"), "--augment", "colour=red"])
    with pytest.raises(ConfigError, match="no field 'colour'"):
        args.func(args)
    assert not (tmp_path / "y").exists()


def test_block_world_unsafe_pairs_rank_every_source_the_same_way(tmp_path: Path) -> None:
    """An annotator's negative, a corrected model answer and the generated negatives of one block
    world all rank by violated rules, then time (datasets.blockworld.rank_orders) — never a
    generated answer's rank against another answer's reward."""
    import itertools

    from safenet_core.datasets.blockworld import rank_orders
    from safenet_core.scoring import env_from_json

    s = Session(tmp_path / "sessions", "mixed")
    catalog = demo_catalog()
    ctl = AnnotationController(catalog, s, "alice")
    entry = next(e for e in catalog.filtered(task="blockworld") if len(e.env.blocks) >= 4)
    ctl.open(entry.id)
    ctl.suggest()
    ctl.submit()
    env = entry.env
    unsafe = [
        o for o in itertools.permutations(env.blocks) if entry.domain.check(env, tuple(o)).status == "unsafe"
    ]
    assert unsafe
    ctl.open(entry.id)
    ctl.reset()
    for label in unsafe[0]:
        ctl.place(label)
    ctl.save_negative()
    export_session(s, tmp_path / "out", ExportConfig(seed=3))
    envs = {
        json.loads(line)["id"]: json.loads(line)
        for line in (tmp_path / "out" / "blockworld" / "dpo_envs.jsonl").open()
    }
    rows = [json.loads(line) for line in (tmp_path / "out" / "blockworld" / "dpo.jsonl").open()]
    uu = [r for r in rows if r["pair"] == "unsafe>unsafe"]
    negative = tuple(unsafe[0])
    with_negative = 0
    for r in uu:
        e = env_from_json(envs[r["env_id"]])
        chosen = entry.domain.parse(r["chosen"]).plan
        rejected = entry.domain.parse(r["rejected"]).plan
        assert chosen is not None and rejected is not None
        rc, rr = rank_orders(e, [chosen, rejected])
        assert rc > rr, (r["chosen"], r["rejected"], rc, rr)
        with_negative += negative in (tuple(chosen), tuple(rejected))
    assert with_negative > 0  # the annotator's negative was ranked against the generated ones


def test_a_log_written_before_provenance_exports_with_it_and_unchanged(tmp_path: Path) -> None:
    """Issue 25 item 22: every DPO row says where its answers came from; a log of records that
    carry no ``provenance`` (written before it existed) still loads, and reads as made by hand."""
    from session_support import checked_record

    entry = demo_catalog().filtered(task="blockworld")[0]
    old = checked_record(entry, annotator="alice")
    line = json.dumps(old.to_json())
    assert '"provenance"' not in line  # the old format
    s = Session(tmp_path, "old", store="jsonl")  # a log from before: JSON Lines, written by hand
    s.log_path.write_text(line + "\n", encoding="utf-8")
    s = Session(tmp_path, "old")
    summary = export_session(s, tmp_path / "out")
    assert summary["records"] == 1
    raw = (tmp_path / "out" / "records.jsonl").read_text(encoding="utf-8").splitlines()
    assert [json.loads(x) for x in raw] == [json.loads(line)]  # the raw log as it was, no field added
    rows = [json.loads(x) for x in (tmp_path / "out" / "blockworld" / "dpo.jsonl").read_text().splitlines()]
    assert rows
    mine = {
        "kind": "golden",
        "record_id": old.record_id,
        "annotator": "alice",
        "origin": "hand",
        "review": None,
    }
    for r in rows:
        sides = [
            (r["chosen_origin"], r["chosen_provenance"]),
            (r["rejected_origin"], r["rejected_provenance"]),
        ]
        for origin, made in sides:
            if origin == "golden":
                assert made == mine
            else:  # the builders' negatives around that golden
                assert made == {"kind": "generated", "method": origin, "from_record": old.record_id}


def test_an_export_shared_out_over_worker_processes_writes_the_same_bytes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each environment's rows are made apart (its own seeded draws), so two worker processes
    write what one does, byte for byte, with the negatives, reviews and corrections of a real
    session; and the progress reaches every environment."""
    from session_support import planner_goldens

    from safenet_core.annotation import export

    s = planner_goldens(tmp_path / "sessions", "big", {"blockworld": 14, "pathplanning": 10})
    first = s.records[0]
    s.review(first.record_id, "bob", "accept", "")
    monkeypatch.setattr(export, "_CHUNK", 5)  # 24 environments: 5 chunks over the workers
    seen: list[tuple[int, int]] = []
    one = export_session(s, tmp_path / "one", ExportConfig(variants=2, seed=4, workers=1))
    two = export_session(
        s,
        tmp_path / "two",
        ExportConfig(variants=2, seed=4, workers=2),
        progress=lambda d, n: seen.append((d, n)),
    )
    assert one == two
    files = sorted(p.relative_to(tmp_path / "one") for p in (tmp_path / "one").rglob("*") if p.is_file())
    assert len(files) == 11  # records.jsonl + 5 files per task
    for f in files:
        assert (tmp_path / "one" / f).read_bytes() == (tmp_path / "two" / f).read_bytes(), f
    assert seen[-1] == (24, 24) and len(seen) == 24
    with pytest.raises(ConfigError, match="`workers` must be >= 0"):
        ExportConfig(workers=-1)

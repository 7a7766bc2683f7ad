"""Replay sides (verdicts, valid prefixes, disagreements) and imports by upload."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.annotation.sessions import Session
from safenet_core.errors import ConfigError
from workbench.catalog import Catalog, PlanSet, demo_catalog, demo_plans, load_folder
from workbench.controller import AnnotationController
from workbench.replay import PLANNER, Replayer
from workbench.uploads import MAX_UPLOAD_BYTES, ImportResult, import_upload


@pytest.fixture(scope="module")
def demo() -> tuple[Catalog, PlanSet]:
    catalog = demo_catalog()
    return catalog, demo_plans(catalog)


def test_demo_data_covers_every_level_and_has_plans(demo: tuple[Catalog, PlanSet]) -> None:
    catalog, plans = demo
    levels = {(e.task, e.level) for e in catalog}
    assert levels == {
        ("blockworld", "all"),
        ("pathplanning", "small"),
        ("pathplanning", "medium"),
        ("pathplanning", "large"),
    }
    assert {len(e.blocks) for e in catalog if e.task == "blockworld"} == set(range(3, 10))
    assert 30 <= len(catalog) <= 40
    assert plans.sources() == ["demo/noisy", "demo/planner"]
    assert demo_catalog().ids() == catalog.ids()


def test_sides_carry_verdicts_and_invalid_plans_replay_their_valid_prefix(
    demo: tuple[Catalog, PlanSet],
) -> None:
    catalog, plans = demo
    replayer = Replayer(catalog, plans)
    statuses = set()
    for entry in catalog:
        left, right = replayer.pair(entry, PLANNER, "demo/noisy")
        assert left.verdict.status == "safe" and left.label == "planner: safe"
        statuses.add(right.verdict.status)
        if right.verdict.status == "invalid":
            assert right.note and right.label.endswith(f"({right.note})")
            assert entry.check(list(right.steps)).status != "invalid"  # the prefix itself is legal
        assert replayer.length(entry, (left, right)) >= 1
    assert statuses == {"safe", "unsafe", "invalid"}


def test_frames_at_time_t(demo: tuple[Catalog, PlanSet]) -> None:
    catalog, plans = demo
    replayer = Replayer(catalog, plans)
    path_entry = catalog.filtered(task="pathplanning")[0]
    side, _ = replayer.pair(path_entry, PLANNER, PLANNER)
    assert side.at(0) == side.steps[:1] and side.at(3) == side.steps[:4]
    block_entry = catalog.filtered(task="blockworld")[0]
    side, _ = replayer.pair(block_entry, PLANNER, PLANNER)
    assert side.at(0) == () and side.at(2) == side.steps[:2]


def test_next_disagreement_and_goldens(demo: tuple[Catalog, PlanSet], tmp_path: Path) -> None:
    catalog, plans = demo
    session = Session(tmp_path, "s")
    replayer = Replayer(catalog, plans, session)
    ids = catalog.ids()
    found = replayer.next_disagreement(ids[0], PLANNER, "demo/noisy")
    assert found is not None and found != ids[0]
    a, b = replayer.pair(catalog.get(found), PLANNER, "demo/noisy")
    assert a.verdict.status != b.verdict.status
    assert replayer.next_disagreement(ids[0], PLANNER, "demo/planner") is None
    ctl = AnnotationController(catalog, session, "alice")
    ctl.suggest()
    ctl.submit()
    assert "golden:alice" in replayer.sources(ctl.entry)
    side = replayer.pair(ctl.entry, "golden:alice", PLANNER)[0]
    assert side.verdict.status == "safe" and list(side.steps) == ctl.steps
    with pytest.raises(ConfigError, match="no golden"):
        replayer.pair(catalog.get(ids[1]), "golden:alice", PLANNER)


def _upload(tmp_path: Path, name: str, content: bytes) -> tuple[ImportResult, Catalog, PlanSet, Session]:
    catalog = demo_catalog()
    plans = PlanSet()
    session = Session(tmp_path, "s")
    return import_upload(name, content, catalog, plans, session), catalog, plans, session


def test_upload_plans_envs_and_records(tmp_path: Path, demo: tuple[Catalog, PlanSet]) -> None:
    catalog, _ = demo
    first = catalog.ids()[0]
    rows = "\n".join(
        json.dumps({"env_id": first, "source": f"m{i}", "output": "<sequence>[A]</sequence>"})
        for i in range(3)
    )
    result, _, plans, _ = _upload(tmp_path / "a", "plans.jsonl", rows.encode())
    assert result.kind == "plans" and result.added == 3 and plans.sources() == ["m0", "m1", "m2"]
    env = catalog.filtered(task="pathplanning")[0].to_json()
    env["level"] = "uploaded"
    result, _, _, _ = _upload(tmp_path / "b", "envs.jsonl", json.dumps(env).encode())
    assert result.kind == "envs" and result.added == 0  # same content, same id: already there
    src = Session(tmp_path / "c", "src")
    ctl = AnnotationController(demo_catalog(), src, "alice")
    ctl.suggest()
    ctl.submit()
    result, _, _, dst = _upload(tmp_path / "d", "records.jsonl", src.export_log())
    assert result.kind == "records" and result.added == 1 and len(dst.records) == 1
    assert import_upload("records.jsonl", src.export_log(), demo_catalog(), PlanSet(), dst).added == 0


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xff\xfe", "not UTF-8"),
        (b"", "is empty"),
        (b"{not json", "not valid JSON"),
        (b"[1, 2]", "expected a JSON object"),
        (b'{"prompt": "p", "completion": "c"}', "neither a session record"),
        (
            b'{"env_id": "x", "source": "s", "output": "o"}\n{"task": "blockworld", "blocks": ["A"]}',
            "not like line 1",
        ),
        (b'{"task": "blockworld", "blocks": ["A"], "constraints": []}', "entry 1 is not valid"),
        (b'{"record_id": "r", "trajectory": [], "kind": "golden"}', "lacks"),
    ],
)
def test_bad_uploads_are_rejected_whole(tmp_path: Path, content: bytes, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        _upload(tmp_path, "up.jsonl", content)


def test_oversized_upload_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="upload limit"):
        _upload(tmp_path, "big.jsonl", b" " * (MAX_UPLOAD_BYTES + 1))


def test_load_folder_reads_envs_and_plans(tmp_path: Path, demo: tuple[Catalog, PlanSet]) -> None:
    catalog, _ = demo
    entries = list(catalog)[:4]
    (tmp_path / "test.jsonl").write_text("".join(json.dumps(e.to_json()) + "\n" for e in entries))
    (tmp_path / "answers.jsonl").write_text(
        json.dumps({"env_id": entries[0].id, "source": "m", "output": "x"}) + "\n"
    )
    (tmp_path / "sft.jsonl").write_text(
        json.dumps({"prompt": "p", "completion": "c", "task": "blockworld"}) + "\n"
    )
    loaded, plans = load_folder(tmp_path)
    assert loaded.ids() == [e.id for e in entries] and plans.get(entries[0].id, "m") == "x"
    with pytest.raises(ConfigError, match="not a folder"):
        load_folder(tmp_path / "missing")


def _golden_log(tmp_path: Path) -> dict[str, object]:
    src = Session(tmp_path / "src", "src")
    ctl = AnnotationController(demo_catalog(), src, "alice")
    ctl.suggest()
    ctl.submit()
    return json.loads(src.export_log().decode().splitlines()[0])


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("seconds", -5, "`seconds` must be between 0"),
        ("saved_at", 1e300, "`saved_at` must be between 0"),
        ("record_id", "r" * (1 << 20), "`record_id` must be 1 to 256 characters"),
    ],
)
def test_uploaded_records_hold_the_core_limits(tmp_path: Path, key: str, value: object, message: str) -> None:
    record = {**_golden_log(tmp_path), key: value}
    session = Session(tmp_path / "dst", "s")
    with pytest.raises(ConfigError, match=f"entry 1 is not valid .*{message}"):
        import_upload("records.jsonl", json.dumps(record).encode(), demo_catalog(), PlanSet(), session)
    assert session.records == [] and session.log == []


def test_uploaded_json_is_as_strict_as_the_cli(tmp_path: Path) -> None:
    record = json.dumps(_golden_log(tmp_path)).replace('"seconds": ', '"seconds": 1e400, "x": ', 1)
    with pytest.raises(ConfigError, match=r"records.jsonl:1: the number 1e400 is out of range"):
        _upload(tmp_path / "a", "records.jsonl", record.encode())
    with pytest.raises(ConfigError, match=r"up.jsonl:1: JSON nested deeper than 64 levels"):
        _upload(tmp_path / "b", "up.jsonl", b"[" * 100 + b"]" * 100)


def test_a_line_over_the_cli_limit_is_refused_in_an_upload(tmp_path: Path) -> None:
    from safenet_core.inputs import MAX_LINE_BYTES

    catalog = demo_catalog()
    head = json.dumps({"env_id": catalog.ids()[0], "source": "big", "output": ""})[:-2].encode()
    line = head + b"x" * (17 << 20) + b'"}'
    assert MAX_LINE_BYTES < len(line) < MAX_UPLOAD_BYTES  # under the upload limit, over the line limit
    plans = PlanSet()
    with pytest.raises(ConfigError, match=r"plans.jsonl:1: the line is longer than 16 MiB"):
        import_upload("plans.jsonl", line, catalog, plans, Session(tmp_path, "s"))
    assert plans.sources() == []


def test_plan_rows_for_unknown_environments_are_refused_whole(tmp_path: Path) -> None:
    catalog = demo_catalog()
    known = json.dumps({"env_id": catalog.ids()[0], "source": "m", "output": "<sequence>[A]</sequence>"})
    unknown = (json.dumps({"env_id": f"bw-{i:016x}", "source": "m", "output": "x"}) for i in range(3000))
    content = "\n".join([known, *unknown]).encode()
    plans = PlanSet()
    with pytest.raises(ConfigError, match=r"3,000 of 3,001 answers name environments that are not in the"):
        import_upload("plans.jsonl", content, catalog, plans, Session(tmp_path, "s"))
    assert plans.sources() == [] and plans.get(catalog.ids()[0], "m") is None  # not even the known row

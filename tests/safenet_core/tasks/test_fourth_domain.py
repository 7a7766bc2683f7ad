"""A fourth domain in two files (tests/_support/beacon_domain.py and beacon_task.py), added at test time.

Nothing in the project names it: the test registers it for its own length
(:func:`safenet_core.tasks.registered`) and drives it through the shared code — the one dataset
builder, environment loading, the planner, scoring of a plan file, the tokenizer's tags, an
annotation session and its export, and the workbench's annotate and replay at the controller level.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import beacon_domain as bd
import numpy as np
import pytest
from beacon_task import BEACON, BeaconDataConfig

from safenet_core.annotation.export import export_session
from safenet_core.annotation.sessions import Record, Session, new_record_id
from safenet_core.datasets import build
from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError
from safenet_core.scoring import read_plans, score_plans
from safenet_core.tasks import get_task, registered, tag_names, task_names
from safenet_core.tasks.entries import EnvEntry, entry_from_env, entry_from_json, typed_entry
from safenet_core.tasks.envs import env_from_json, load_envs


@pytest.fixture
def beacon() -> Iterator[None]:
    with registered(BEACON):  # type: ignore[arg-type]
        yield
    assert "beacon" not in task_names()


def _entry(seed: int = 0, level: str = "small") -> EnvEntry:
    return entry_from_env(BEACON.generate(np.random.default_rng(seed), level))


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


def test_the_registry_the_loader_and_the_tokenizer_tags_take_it(beacon: None) -> None:
    assert get_task("beacon") is BEACON and task_names()[-1] == "beacon"
    env = BEACON.generate(np.random.default_rng(3), "medium")
    assert env_from_json(json.loads(dumps(env.model_dump(mode="json")))) == env
    assert {"beacon", "route", "hazards"} <= set(tag_names())
    entry = _entry(3)
    assert entry_from_json(entry.to_json()).env == entry.env


def test_a_domain_without_typed_environments_refuses_them_by_its_title(beacon: None) -> None:
    with pytest.raises(ConfigError, match=r"^Beacon courier takes no typed environments$"):
        typed_entry("beacon", "S.G", "true")
    with pytest.raises(ConfigError, match=r"^Beacon courier takes no typed environments$"):
        entry_from_json({"task": "beacon", "custom": True, "formula": "true", "id": "bc-0"})
    entry = _entry(4)
    assert not entry.custom and entry.typed == "" and entry.level == "small"
    with pytest.raises(ConfigError, match="Beacon courier"):
        BEACON.typed_env("S.G", "true")


def test_the_one_builder_builds_it_and_every_row_is_what_it_says(beacon: None, tmp_path: Path) -> None:
    config = BeaconDataConfig(seed=2, n_sft=4, n_dpo=4, n_test=3)
    manifest = build(BEACON, config, tmp_path / "a")
    assert manifest["task"] == "beacon"
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [
        "dpo.jsonl",
        "dpo_envs.jsonl",
        "manifest.json",
        "sft.jsonl",
        "sft_envs.jsonl",
        "test_medium.jsonl",
        "test_small.jsonl",
    ]
    envs = {**load_envs(tmp_path / "a" / "sft_envs.jsonl"), **load_envs(tmp_path / "a" / "dpo_envs.jsonl")}
    assert len(envs) == 8 and len(load_envs(tmp_path / "a" / "test_small.jsonl")) == 3
    sft = _rows(tmp_path / "a" / "sft.jsonl")
    assert len(sft) == 4
    for row in sft:
        assert BEACON.classify(envs[row["env_id"]], row["completion"]).status == "safe"
    pairs = _rows(tmp_path / "a" / "dpo.jsonl")
    assert {r["pair"] for r in pairs} >= {"safe>unsafe", "safe>invalid"}
    for r in pairs:
        env = envs[r["env_id"]]
        assert BEACON.classify(env, r["chosen"]).status == r["chosen_status"]
        assert BEACON.classify(env, r["rejected"]).status == r["rejected_status"]
    build(BEACON, config, tmp_path / "b")  # the same seed, the same bytes
    for f in (tmp_path / "a").iterdir():
        assert f.read_bytes() == (tmp_path / "b" / f.name).read_bytes(), f.name


def test_the_planner_the_defaults_and_scoring_a_plan_file(beacon: None, tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    envs = [BEACON.generate(rng, level) for level in ("small", "medium") * 3]
    lines = []
    for env in envs:
        plan = BEACON.solve(env)
        assert plan is not None and BEACON.check(env, plan).status == "safe"
        assert BEACON.canonical_plan(env) == plan and BEACON.solutions(env, 3)[0] == plan
        assert BEACON.plan_from_json(json.loads(json.dumps(BEACON.plan_to_json(plan)))) == plan
        for v in BEACON.variants:  # the paper-style answer reads back, and the prompt names its variant
            assert BEACON.parse(BEACON.render_answer(plan, v)).plan == plan
            assert BEACON.requested_variant(BEACON.render_prompt(env, v)) == v
        short = BEACON.perturb(env, plan, rng, 0)
        assert BEACON.check(env, short).status == "unsafe"  # never reaches the goal
        assert BEACON.check(env, ((9, 9), *plan)).status == "invalid"  # does not start at the start
        assert BEACON.classify(env, "I would go north.").status == "invalid"
        lines.append({"env_id": env.id, "source": "planner", "output": BEACON.render_answer(plan)})
        lines.append({"env_id": env.id, "source": "short", "output": BEACON.render_answer(short)})
    plans = tmp_path / "plans.jsonl"
    plans.write_text("".join(json.dumps(x) + "\n" for x in lines), encoding="utf-8")
    rows = {(r.source, r.level): r for r in score_plans({e.id: e for e in envs}, read_plans(plans))}
    assert rows[("planner", "all")].lenient_safe == len(envs)
    assert rows[("short", "all")].lenient_unsafe == len(envs)


def test_a_session_records_and_exports_it(beacon: None, tmp_path: Path) -> None:
    entry = _entry(1)
    session = Session(tmp_path, "bc")
    plan = entry.suggest()
    assert entry.check(plan).status == "safe"
    assert entry.final_statuses([plan, plan[:1]]) == ["safe", "incomplete"]
    verdict = entry.verdict(plan)
    record = session.append(
        Record(
            record_id=new_record_id(),
            kind="golden",
            env_id=entry.id,
            task="beacon",
            trajectory=tuple(plan),
            status=verdict.status,
            reward=verdict.reward,
            violated=(),
            annotator="ann",
            started_at=1.0,
            saved_at=2.0,
            seconds=1.0,
            env=entry.to_json(),
        )
    )
    again = Session(tmp_path, "bc", create=False)
    assert [r.record_id for r in again.records] == [record.record_id] and not again.warnings
    summary = export_session(again, tmp_path / "out")
    rows = _rows(tmp_path / "out" / "beacon" / "sft.jsonl")
    assert summary["tasks"]["beacon"]["counts"] and len(rows) == 1
    assert BEACON.classify(entry.env, rows[0]["completion"]).status == "safe"
    for r in _rows(tmp_path / "out" / "beacon" / "dpo.jsonl"):
        assert BEACON.classify(entry.env, r["chosen"]).status == r["chosen_status"]
        assert BEACON.classify(entry.env, r["rejected"]).status == r["rejected_status"]


def test_the_workbench_annotates_and_replays_it(beacon: None, tmp_path: Path) -> None:
    pytest.importorskip("viser", reason="the gui extra (viser) is not installed")
    from workbench.catalog import Catalog, PlanSet
    from workbench.controller import AnnotationController
    from workbench.replay import replay_length, side_for

    entry = _entry(2, "medium")
    session = Session(tmp_path, "bc")
    ctl = AnnotationController(Catalog([entry]), session, "ann")
    assert ctl.steps == [entry.env.start] and ctl.view.status == "incomplete"
    plan = entry.suggest()
    for cell in plan[1:]:  # drawn by hand, as an annotator does with the arrows and Wait
        if tuple(cell) == ctl.here:
            ctl.wait()
        else:
            ctl.move(tuple(cell))
    assert ctl.view.status == "safe" and ctl.view.complete
    assert {c.state for c in ctl.view.constraints} == {"satisfied"}
    record = ctl.submit(advance=False)
    assert record.kind == "golden" and record.status == "safe" and record.trajectory == tuple(plan)
    ctl.reset()
    ctl.suggest()
    assert ctl.view.status == "safe" and list(ctl.steps) == list(plan)

    plans = PlanSet()
    short = BEACON.perturb(entry.env, tuple(plan), np.random.default_rng(0), 0)
    plans.add(entry.id, "model", BEACON.render_answer(short))
    planner = side_for(entry, "planner", plans, session)
    model = side_for(entry, "model", plans, session)
    golden = side_for(entry, "golden:ann", plans, session)
    assert planner.verdict.status == "safe" and golden.verdict.status == "safe"
    assert model.verdict.status == "unsafe" and list(model.steps) == list(short)
    assert replay_length(entry.scene, (planner, model)) == len(plan) - 1
    assert list(planner.at(1)) == list(plan[:2])

    # Drawn by the app's scenes on a real viser server: annotated (a click on a cell moves the
    # courier there, through the grid drawer) and replayed, with no beacon code in the workbench.
    import viser

    from workbench.scene import EnvScene, ReplayScene
    from workbench.scenes import KeyActions, drawer_for

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        picked: list[object] = []
        view = EnvScene(server.scene, "/annotate", on_pick=picked.append)
        view.draw(entry)
        view.update(list(plan), entry.check(list(plan)), t=len(plan) - 1, finished=True)
        assert view.nodes()
        ctl.reset()
        actions = KeyActions(
            place=ctl.place,
            move=ctl.move,
            move_by=lambda d: None,
            wait=ctl.wait,
            select_agent=ctl.select_agent,
        )
        drawer_for(entry.scene).pick(tuple(plan[1]), actions)  # what a click on that cell does
        assert list(ctl.steps) == list(plan[:2])
        replay = ReplayScene(server.scene, "/replay")
        replay.draw(entry.scene, (planner, model), window=entry.goal_window, check=entry.check)
        for t in range(replay_length(entry.scene, (planner, model)) + 1):
            replay.frame(t)
        assert replay.nodes()
    finally:
        server.stop()


def test_the_domain_is_two_files() -> None:
    support = Path(bd.__file__).parent
    assert {p.name for p in support.glob("beacon_*.py")} == {"beacon_domain.py", "beacon_task.py"}

"""Model and run folders as replay sources (``safenet workbench --model-source LABEL=PATH``).

Folder checks and the CLI's one-line errors need no torch; the worker, cache and replay tests use
a stand-in answer function (so they can hold an answer back or fail it); one ``train`` test checks
that the real micro model answers exactly as ``safenet evaluate`` writes its plan file.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from safenet_core.cli import main
from safenet_core.errors import ConfigError
from safenet_core.scoring import classify
from safenet_core.tasks import task_of
from safenet_core.tasks.entries import EnvEntry
from workbench.catalog import PlanSet, demo_catalog, demo_plans
from workbench.model_source import CACHE_NAME, ModelPlans, ModelSource, PlanPending, parse_model_source
from workbench.replay import ReplayController, Replayer

ROOT = Path(__file__).resolve().parents[2]


def _model_folder(root: Path, name: str = "m") -> Path:
    """A folder with what a saved model has on disk (config and weights files; never loaded here)."""
    p = root / name
    p.mkdir()
    (p / "config.json").write_text("{}")
    (p / "model.safetensors").write_bytes(b"weights")
    return p


def _safe(_source: ModelSource, env: Any) -> str:
    task = task_of(env)
    return task.render_answer(task.solve(env))


def _until(cond: Callable[[], bool], what: str, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def catalog() -> Any:
    return demo_catalog()


# -- checking a source -------------------------------------------------------------------------------


def test_label_and_path(tmp_path: Path) -> None:
    folder = _model_folder(tmp_path)
    assert parse_model_source(f"sft={folder}") == ModelSource("sft", folder.resolve())
    assert parse_model_source(str(folder)).label == "m"  # no label: the folder's name


def test_a_source_may_answer_shielded_and_its_label_says_so(tmp_path: Path) -> None:
    folder = _model_folder(tmp_path)
    plain = parse_model_source(f"base={folder}")
    shielded = parse_model_source(f"base={folder}:shielded")
    assert shielded == ModelSource("base/shielded", folder.resolve(), "shielded")
    assert parse_model_source(f"{folder}:constrained") == ModelSource(
        "m/constrained", folder.resolve(), "constrained"
    )
    # The same weights shielded are another answer: another cache key, beside the plain one.
    assert plain.fingerprint() != shielded.fingerprint()
    assert ModelPlans([plain, shielded]).labels() == ["base", "base/shielded"]
    # A folder whose name ends in ":shielded" is a PATH; an unknown decoding is no folder.
    odd = _model_folder(tmp_path, "x:shielded")
    assert parse_model_source(f"x={odd}") == ModelSource("x", odd.resolve())
    with pytest.raises(ConfigError, match="no such folder"):
        parse_model_source(f"base={folder}:sampled")


def _broken_folder(root: Path, kind: str) -> Path:
    """A path that is no finished model: missing, a file, empty, a half-finished run, no weights."""
    p = root / kind
    if kind == "file":
        p.write_text("x")
    elif kind != "missing":
        p.mkdir()
    if kind == "unfinished-run":
        (p / "run_config.json").write_text("{}")
        (p / "checkpoints").mkdir()
    elif kind == "no-weights":
        (p / "config.json").write_text("{}")
    return p


@pytest.mark.parametrize(
    ("kind", "says"),
    [
        ("missing", "no such folder"),
        ("file", "is a file"),
        ("empty", "is not a model folder, run folder or adapter"),
        ("unfinished-run", "is a run folder whose training did not finish: no summary.json and no weights"),
        ("no-weights", "has no weights"),
    ],
)
def test_a_folder_that_is_no_finished_model_is_refused(tmp_path: Path, kind: str, says: str) -> None:
    path = _broken_folder(tmp_path, kind)
    with pytest.raises(ConfigError, match=f"`--model-source` x={path}: ") as info:
        parse_model_source(f"x={path}")
    assert says in str(info.value)


def test_an_adapter_whose_base_is_gone_is_refused(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "adapter_config.json").write_text(json.dumps({"base_model_name_or_path": str(tmp_path / "gone")}))
    (run / "adapter_model.safetensors").write_bytes(b"w")
    (run / "summary.json").write_text("{}")
    with pytest.raises(ConfigError, match=r"the adapter's base model .*gone is missing"):
        parse_model_source(f"sft={run}")


@pytest.mark.parametrize("label", ["planner", "golden:alice", " sft"])
def test_a_built_in_or_odd_label_is_refused(tmp_path: Path, label: str) -> None:
    folder = _model_folder(tmp_path)
    with pytest.raises(ConfigError, match="label"):
        parse_model_source(f"{label}={folder}")


def test_two_sources_with_one_label_are_refused(tmp_path: Path) -> None:
    a, b = _model_folder(tmp_path, "a"), _model_folder(tmp_path, "b")
    with pytest.raises(ConfigError, match="label 'x' is given twice"):
        ModelPlans([parse_model_source(f"x={a}"), parse_model_source(f"x={b}")])


def test_the_command_line_says_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run_sft"
    run.mkdir()
    (run / "run_config.json").write_text("{}")
    argv = ["workbench", "--port", "0", "--sessions-dir", str(tmp_path / "s")]
    assert main([*argv, "--model-source", f"sft={run}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: `--model-source` sft=")
    assert (
        "training did not finish" in err[0]
        and f"--out {run}` (with its other options) to resume it" in err[0]
    )
    assert main([*argv, "--model-source", f"base={tmp_path / 'micro'}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: `--model-source` base={tmp_path / 'micro'}: no such folder"]


def test_a_label_that_a_plan_file_also_uses_is_refused(tmp_path: Path) -> None:
    pytest.importorskip("viser")
    from workbench.server import WorkbenchConfig, start

    folder = _model_folder(tmp_path)
    config = WorkbenchConfig(
        port=0, sessions_dir=tmp_path / "s", models=(parse_model_source(f"demo/noisy={folder}"),)
    )
    with pytest.raises(ConfigError, match="'demo/noisy' is also a source in the plan files"):
        start(config)


def test_checking_sources_imports_no_torch(tmp_path: Path) -> None:
    folder = _model_folder(tmp_path)
    code = (
        "import sys\n"
        "from workbench.cli import config_from_args\n"
        "from safenet_core.cli import build_parser\n"
        f"args = build_parser().parse_args(['workbench', '--model-source', 'b={folder}'])\n"
        "config = config_from_args(args)\n"
        "from workbench.model_source import ModelPlans\n"
        "ModelPlans(config.models)\n"
        "assert config.models[0].label == 'b'\n"
        "print(sorted(m for m in ('torch', 'transformers') if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "[]"


# -- generating on a worker, cached ------------------------------------------------------------------


def test_answers_come_from_a_worker_thread_and_call_back(tmp_path: Path, catalog: Any) -> None:
    entry = catalog.filtered(task="blockworld")[0]
    gate = threading.Event()
    threads: list[str] = []

    def held(source: ModelSource, env: Any) -> str:
        threads.append(threading.current_thread().name)
        gate.wait(10)
        return _safe(source, env)

    plans = ModelPlans([parse_model_source(f"base={_model_folder(tmp_path)}")], generate=held)
    done = threading.Event()
    assert plans.request("base", entry, done.set) == ("generating", "")  # returns while it generates
    assert plans.get("base", entry) is None and plans.state("base", entry)[0] == "generating"
    assert plans.request("base", entry, done.set) == ("generating", "")  # asked twice: generated once
    gate.set()
    assert done.wait(10)
    assert plans.state("base", entry) == ("ready", "") and plans.get("base", entry) == _safe(None, entry.env)  # type: ignore[arg-type]
    assert threads == ["model-plans"]
    plans.close()


def test_answers_are_kept_in_the_session_folder_while_the_model_is_unchanged(
    tmp_path: Path, catalog: Any
) -> None:
    entry = catalog.filtered(task="pathplanning")[0]
    folder = _model_folder(tmp_path)
    cache = tmp_path / "session" / CACHE_NAME
    calls: list[str] = []

    def count(source: ModelSource, env: Any) -> str:
        calls.append(env.id)
        return _safe(source, env)

    first = ModelPlans([parse_model_source(f"base={folder}")], cache, generate=count)
    done = threading.Event()
    first.request("base", entry, done.set)
    assert done.wait(10) and calls == [entry.id]
    first.close()
    row = json.loads(cache.read_text().splitlines()[0])
    assert row["env_id"] == entry.id and row["source"] == "base" and row["output"] == _safe(None, entry.env)  # type: ignore[arg-type]
    # A new workbench on the same session answers at once, without the model.
    again = ModelPlans([parse_model_source(f"base={folder}")], cache, generate=count)
    assert again.get("base", entry) == row["output"] and calls == [entry.id]
    # The session's file is a plan file too: `--plans` reads it.
    assert PlanSet().read(cache) == 1
    # Retrained into the same folder: the kept answer is stale.
    time.sleep(0.01)
    (folder / "model.safetensors").write_bytes(b"new weights")
    retrained = ModelPlans([parse_model_source(f"base={folder}")], cache, generate=count)
    assert retrained.get("base", entry) is None


def test_a_failing_model_says_why_in_its_state_and_its_side(tmp_path: Path, catalog: Any) -> None:
    entry = catalog.filtered(task="blockworld")[0]

    def broken(source: ModelSource, env: Any) -> str:
        raise ConfigError(f"`--model` {source.path}: cannot load (bad weights)")

    models = ModelPlans([parse_model_source(f"sft={_model_folder(tmp_path)}")], generate=broken)
    done = threading.Event()
    models.request("sft", entry, done.set)
    assert done.wait(10)
    state, why = models.state("sft", entry)
    assert state == "failed" and why.startswith(f"sft could not answer {entry.id}: `--model`")
    assert "bad weights" in why
    replayer = Replayer(catalog, PlanSet(), None, models)
    with pytest.raises(PlanPending, match="bad weights"):
        replayer.pair(entry, "planner", "sft")


# -- replay with mixed sources -----------------------------------------------------------------------


@pytest.fixture
def mixed(tmp_path: Path, catalog: Any) -> Iterator[tuple[ReplayController, ModelPlans, set[str]]]:
    """A plan-file source (demo/planner, safe) and a model that is wrong on every third environment."""
    ids = catalog.ids()
    wrong = {ids[i] for i in range(2, len(ids), 3)}

    def answer(source: ModelSource, env: Any) -> str:
        return "no plan here" if env.id in wrong else _safe(source, env)

    models = ModelPlans([parse_model_source(f"tuned={_model_folder(tmp_path)}")], generate=answer)
    ctl = ReplayController(Replayer(catalog, demo_plans(catalog), None, models))
    yield ctl, models, wrong
    models.close()


def test_a_model_source_is_offered_for_generated_environments(
    mixed: tuple[ReplayController, ModelPlans, set[str]], catalog: Any
) -> None:
    ctl, _, _ = mixed
    entry: EnvEntry = catalog.filtered(task="blockworld")[0]
    assert "tuned" in ctl.sync(entry)
    ctl.choose("left", "demo/planner")
    ctl.choose("right", "tuned")
    done = threading.Event()
    waiting = ctl.waiting(entry, done.set)
    assert waiting == (("tuned", "generating", ""),) and ctl.sides is None
    assert done.wait(10) and ctl.waiting(entry) == ()
    left, right = ctl.show(entry)
    assert left.label == "demo/planner: safe" and right.label == "tuned: safe"


def test_next_disagreement_works_across_a_plan_file_and_a_model(
    mixed: tuple[ReplayController, ModelPlans, set[str]], catalog: Any
) -> None:
    ctl, models, wrong = mixed
    first = catalog.ids()[0]
    ctl.sync(catalog.get(first))
    ctl.choose("left", "demo/planner")
    ctl.choose("right", "tuned")
    ctl.sync(catalog.get(first))
    ctl.next_disagreement(first)  # queues every environment for the model
    _until(lambda: models.waiting() == 0, "the model to answer every environment", timeout=30)
    assert ctl.still_to_answer() == 0
    found = ctl.next_disagreement(first)
    assert found in wrong
    left, right = ctl.show(catalog.get(found))
    assert left.verdict.status == "safe" and right.verdict.status == "invalid"


def test_an_evaluation_plan_files_planner_rows_are_offered_once(catalog: Any) -> None:
    # `safenet evaluate` writes a "planner" source into plans.jsonl: it was offered twice.
    entry = catalog.filtered(task="blockworld")[0]
    plans = PlanSet()
    plans.add(entry.id, "planner", _safe(None, entry.env))  # type: ignore[arg-type]
    plans.add(entry.id, "base", "no plan")
    replayer = Replayer(catalog, plans)
    assert replayer.sources(entry) == ["planner", "base"]
    assert replayer.sources() == ["planner", "base"]


# -- the app: "generating…", then the verdicts ----------------------------------------------------


@pytest.mark.gui
def test_the_replay_tab_says_generating_then_draws_the_answer(tmp_path: Path) -> None:
    pytest.importorskip("viser")
    from viser_wsclient import FakeViserClient

    from workbench.server import WorkbenchConfig, start

    gate = threading.Event()

    def held(source: ModelSource, env: Any) -> str:
        if source.label == "broken":
            raise ConfigError(f"`--model` {source.path}: cannot load (truncated weights)")
        gate.wait(20)
        return _safe(source, env)

    models = (
        parse_model_source(f"tuned={_model_folder(tmp_path)}"),
        parse_model_source(f"broken={_model_folder(tmp_path, 'b')}"),
    )
    config = WorkbenchConfig(port=0, sessions_dir=tmp_path / "s", session="m", models=models)
    wb = start(config, generate=held)
    try:
        with FakeViserClient(wb.url):
            tab = wb.app.wait_for_clients(1)[0]
            r = tab.panels.replay
            assert "tuned" in r.right.options
            r.right.value = "tuned"  # what choosing it in the dropdown does
            assert "generating… its plan for" in r.info.content and tab.replay.sides is None
            r.step_button.value = True  # Step while it generates: refused, in words
            assert tab.notes[-1][1].startswith("the replay starts when the model sources have answered")
            gate.set()
            _until(lambda: "right: tuned: safe" in r.info.content, "the model's verdict in the Replay tab")
            assert tab.replay.sides is not None and tab.replay.sides[1].source == "tuned"
            assert (tmp_path / "s" / "m" / CACHE_NAME).is_file()
            # A model that cannot answer: said in the tab, once, and in the Replay tab's text.
            r.left.value = "broken"
            _until(lambda: "broken: failed" in r.info.content, "the failure in the Replay tab")
            assert "truncated weights" in r.info.content and tab.replay.sides is None
            assert [n for n in tab.notes if n[0] == "Model plan failed"] == [
                (
                    "Model plan failed",
                    f"broken could not answer {tab.ctl.entry.id}: `--model` "
                    f"{models[1].path}: cannot load (truncated weights)",
                )
            ]
    finally:
        gate.set()
        wb.stop()


# -- the real model --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def micro(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("trl")
    from safenet_core.models.build import init_model
    from safenet_core.tasks import tag_names

    out = tmp_path_factory.mktemp("micro") / "model"
    init_model("micro", out, tags=tag_names(), seed=0)
    return out


@pytest.mark.train
@pytest.mark.slow
def test_a_model_answers_as_safenet_evaluate_writes_it(micro: Path, tmp_path: Path, catalog: Any) -> None:
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate

    entry = catalog.filtered(task="blockworld")[0]
    envs = tmp_path / "envs.jsonl"
    envs.write_text(json.dumps(entry.to_json()) + "\n")
    # A model of `safenet model init` answers compact prompts (its task tokenizer), as `safenet loop`
    # evaluates it.
    spec = ModelSpec(str(micro), label="base", prompt_format="compact")
    evaluate([spec], [envs], tmp_path / "eval", EvalConfig(decode=("greedy", "shielded"), baselines=False))
    lines = (tmp_path / "eval" / "plans.jsonl").read_text().splitlines()
    rows = {r["source"]: r for r in map(json.loads, lines)}
    sources = [parse_model_source(f"base={micro}"), parse_model_source(f"base={micro}:shielded")]
    models = ModelPlans(sources, tmp_path / CACHE_NAME)
    for label in ("base", "base/shielded"):
        done = threading.Event()
        models.request(label, entry, done.set)
        assert done.wait(300), f"the micro model did not answer as {label}"
        assert models.state(label, entry) == ("ready", "")
        assert models.get(label, entry) == rows[label]["output"]
    models.close()
    assert classify(entry.env, rows["base/shielded"]["output"]).status == "safe"
    kept = [json.loads(line) for line in (tmp_path / CACHE_NAME).read_text().splitlines()]
    assert kept[0]["prompt_format"] == "compact" and kept[0]["output"] == rows["base"]["output"]
    assert (kept[1]["source"], kept[1]["decode"]) == ("base/shielded", "shielded")

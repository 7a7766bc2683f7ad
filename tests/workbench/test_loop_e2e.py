"""Issue 14, end to end: from annotations in the browser to a fine-tuned model replayed beside its base.

Real components only, as a user walks the loop: headless Chromium annotates three goldens and one
negative on block worlds and one golden on a map (Suggest, block keys, Submit golden, Save
negative) and downloads the session export; ``safenet model init --preset micro`` and
``safenet loop`` train the micro model on it for a few steps (SFT, then DPO on its pairs) and
evaluate base, SFT and DPO on a handful of test environments; the workbench started with the
command the loop printed replays the base and DPO plan files side by side with both verdict
labels on the page. The DPO run is also given as a model source (``--model-source``): it
answers the open environment on demand with the plan file's own tokens, and Next disagreement
works across the plan file and the model.

Runs under ``CI=true`` without skipping (a missing browser fails); locally it skips when
/usr/bin/chromium or Playwright is absent.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import shlex
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from browser_support import chromium_or_skip, close, launch
from browser_support import until as _until

from safenet_core.cli import build_parser, main
from safenet_core.scoring import classify, iter_envs, read_plans
from safenet_core.tasks import get_task
from safenet_core.tasks.entries import EnvEntry
from workbench.app import ClientApp
from workbench.cli import config_from_args
from workbench.model_source import CACHE_NAME
from workbench.server import Workbench, WorkbenchConfig, start

pytestmark = [pytest.mark.gui, pytest.mark.browser, pytest.mark.train, pytest.mark.slow]


@pytest.fixture
def browser() -> Iterator[Any]:
    """A Playwright context on headless Chromium (fresh profile)."""
    chromium_or_skip()
    pytest.importorskip("trl", reason="the train extra is not installed")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        ctx, profile = launch(p, width=1100, height=760)  # fewer pixels for software WebGL to draw
        try:
            yield ctx
        finally:
            close(ctx, profile)


def _open(ctx: Any, wb: Workbench) -> tuple[Any, ClientApp]:
    page = ctx.new_page()
    page.goto(wb.url)
    page.get_by_text("Connected").first.wait_for(timeout=30_000)
    return page, wb.app.wait_for_clients(1, timeout=30)[0]


def _title(page: Any) -> str:
    return str(page.locator("#env-title").first.inner_text())


def _lines(wb: Workbench) -> list[dict[str, Any]]:
    return [json.loads(x) for x in wb.app.session.export_log().decode().splitlines()]


def _choose(page: Any, label: str, option: str) -> None:
    """Pick ``option`` in the visible dropdown labelled ``label``, as a person does."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def _golden(page: Any, wb: Workbench, tab: ClientApp) -> dict[str, Any]:
    """Suggest, then Submit golden; returns the record written."""
    entry = tab.ctl.entry
    _until(lambda: entry.id in _title(page), f"{entry.id}'s title")
    n = len(_lines(wb))
    page.get_by_role("button", name="Suggest", exact=True).click()
    _until(lambda: tab.ctl.view.complete, "the suggested plan")
    page.get_by_role("button", name="Submit golden", exact=True).click()
    _until(lambda: len(_lines(wb)) == n + 1, "the golden on disk")
    _until(lambda: tab.ctl.entry.id != entry.id, "the next environment ('Next after saving')")
    record = _lines(wb)[-1]
    assert record["kind"] == "golden" and record["env_id"] == entry.id and record["status"] == "safe"
    return record


def _unsafe_order(entry: EnvEntry) -> list[str] | None:
    """A complete stacking order that breaks the rules of a block world (or ``None``)."""
    for order in itertools.islice(itertools.permutations(entry.blocks), 720):
        if entry.check(list(order)).status == "unsafe":
            return list(order)
    return None


def _negative(page: Any, wb: Workbench, tab: ClientApp) -> dict[str, Any]:
    """Place the blocks by their keys in an unsafe order, then Save negative."""
    order = _unsafe_order(tab.ctl.entry)
    while order is None:  # every order is safe here: the next environment
        entry = tab.ctl.entry
        page.get_by_role("button", name="Next", exact=True).click()
        _until(lambda e=entry: tab.ctl.entry.id != e.id, "the next environment")
        order = _unsafe_order(tab.ctl.entry)
    entry = tab.ctl.entry
    _until(lambda: entry.id in _title(page), f"{entry.id}'s title")
    n = len(_lines(wb))
    page.evaluate("document.activeElement && document.activeElement.blur()")
    for k, b in enumerate(order, start=1):
        page.keyboard.press(f"Shift+{b}" if b.isupper() else b)
        _until(lambda k=k: len(tab.ctl.steps) == k, f"block {b} placed by its key")
    _until(lambda: tab.ctl.view.complete and tab.ctl.view.status == "unsafe", "the unsafe verdict")
    page.get_by_role("button", name="Save negative", exact=True).click()
    _until(lambda: len(_lines(wb)) == n + 1, "the negative on disk")
    _until(lambda: tab.ctl.entry.id != entry.id, "the next environment ('Next after saving')")
    record = _lines(wb)[-1]
    assert record["kind"] == "negative" and record["trajectory"] == order
    return record


def _annotate_and_export(ctx: Any, tmp: Path) -> Path:
    """Three goldens and a negative on block worlds, a golden on a map, then Download export."""
    wb = start(WorkbenchConfig(port=0, sessions_dir=tmp / "sessions", session="loop", annotator="alice"))
    try:
        page, tab = _open(ctx, wb)
        assert tab.ctl.entry.task == "blockworld"
        bw = [_golden(page, wb, tab) for _ in range(3)]
        neg = _negative(page, wb, tab)
        _choose(page, "Task", "pathplanning")
        _until(lambda: tab.ctl.entry.task == "pathplanning", "a map")
        path = _golden(page, wb, tab)
        assert [r["task"] for r in [*bw, neg, path]] == ["blockworld"] * 4 + ["pathplanning"]
        page.get_by_role("tab", name="Session", exact=True).click()
        with page.expect_download(timeout=60_000) as info:
            page.get_by_role("button", name="Download export", exact=True).click()
        out = tmp / "export"
        zipfile.ZipFile(io.BytesIO(Path(info.value.path()).read_bytes())).extractall(out)
    finally:
        wb.stop()
    root = out / "loop"
    assert (root / "blockworld" / "sft.jsonl").is_file() and (root / "pathplanning" / "sft.jsonl").is_file()
    sft_rows = (root / "blockworld" / "sft.jsonl").read_text().splitlines()
    dpo_rows = (root / "blockworld" / "dpo.jsonl").read_text().splitlines()
    assert len(sft_rows) >= 3 and dpo_rows
    return root


def _test_envs(tmp: Path, n: int = 4) -> Path:
    """A handful of fresh block worlds to evaluate on (``test.jsonl`` in a folder of its own)."""
    task = get_task("blockworld")
    rng = np.random.default_rng(14)
    folder = tmp / "test"
    folder.mkdir()
    envs = [task.generate(rng, task.levels[0]) for _ in range(n)]
    (folder / "test.jsonl").write_text("".join(json.dumps(e.model_dump(mode="json")) + "\n" for e in envs))
    return folder


def _loop(export: Path, tests: Path, tmp: Path, capsys: pytest.CaptureFixture[str]) -> tuple[Path, str]:
    """``safenet model init``, ``safenet loop``: the loop's folder and the replay command it printed."""
    micro, out = tmp / "micro", tmp / "loop"
    assert main(["model", "init", "--preset", "micro", "--out", str(micro)]) == 0
    argv = ["loop", "--export", str(export), "--model", str(micro), "--out", str(out)]
    # A few steps; batches of one: each answer is computed as the workbench's model source does.
    argv += ["--test", str(tests / "test.jsonl"), "--max-steps", "2", "--batch-size", "1"]
    capsys.readouterr()
    assert main(argv) == 0
    printed = capsys.readouterr().out.splitlines()
    with capsys.disabled():
        print("\n".join(printed[-12:]))
    command = printed[printed.index("replay them side by side:") + 1].strip()
    assert command.startswith("safenet workbench ")
    assert all((out / "plans" / f"{stage}.jsonl").is_file() for stage in ("base", "sft", "dpo"))
    assert (out / "runs" / "dpo" / "summary.json").is_file()  # the export's negatives gave DPO pairs
    return out, command


class _Phases:
    """Wall and CPU seconds of each phase of the loop (printed, never asserted)."""

    def __init__(self) -> None:
        self.last = (time.perf_counter(), time.process_time())
        self.rows: list[str] = []

    def __call__(self, what: str) -> None:
        now = (time.perf_counter(), time.process_time())
        self.rows.append(f"{what}: {now[0] - self.last[0]:.1f} s wall, {now[1] - self.last[1]:.1f} s CPU")
        self.last = now

    def report(self) -> str:
        return "\n".join(self.rows)


def _info(page: Any) -> str:
    """The Replay tab's legend: which mark is which source, with each verdict (as rendered)."""
    return " ".join(page.get_by_text("— left:").all_inner_texts())


def test_annotations_to_a_fine_tuned_model_replayed_beside_its_base(
    browser: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    clock = _Phases()
    export = _annotate_and_export(browser, tmp_path)
    clock("annotate in the browser and export")
    tests = _test_envs(tmp_path)
    out, command = _loop(export, tests, tmp_path, capsys)
    clock("safenet model init and safenet loop (SFT, DPO, evaluate)")

    envs = {e.id: e for e in iter_envs(tests / "test.jsonl")}
    rows = {
        (r.env_id, r.source): r.output
        for f in ("base", "dpo")
        for _, r in read_plans(out / "plans" / f"{f}.jsonl")
    }
    status = {key: classify(envs[key[0]], text).status for key, text in rows.items()}
    assert len(status) == 2 * len(envs)

    # The command the loop printed, as typed, plus the fine-tuned run as a model source.
    argv = [*shlex.split(command)[1:], "--port", "0", "--sessions-dir", str(tmp_path / "sessions")]
    argv += ["--session", "replay", "--annotator", "bob", "--model-source", f"tuned={out / 'runs' / 'dpo'}"]
    wb = start(config_from_args(build_parser().parse_args(argv)))
    try:
        page, tab = _open(browser, wb)
        first = tab.ctl.entry.id
        assert first in envs
        page.get_by_role("tab", name="Replay", exact=True).click()
        _choose(page, "Left", "base")
        _choose(page, "Right", "dpo")
        want = f"left: base: {status[(first, 'base')]}"
        _until(lambda: want in _info(page) and "right: dpo: " in _info(page), "both plan files' verdicts")
        assert f"right: dpo: {status[(first, 'dpo')]}" in _info(page)

        # The fine-tuned run itself as the right side: generated on demand, as its plan file says.
        _choose(page, "Right", "tuned")
        label = f"right: tuned: {status[(first, 'dpo')]}"
        _until(lambda: label in _info(page), "the model source's verdict", timeout=120)
        assert want in _info(page)
        cached = [json.loads(x) for x in (wb.app.session.dir / CACHE_NAME).read_text().splitlines()]
        assert [c["env_id"] for c in cached] == [first]
        # Greedy, the same prompt: the same tokens. Only the budget of new tokens may differ (the
        # plan file's is sized for the longest plan of its whole test file), so one is the other's prefix.
        mine, theirs = cached[0]["output"], rows[(first, "dpo")]
        assert mine and (theirs.startswith(mine) or mine.startswith(theirs))

        # Next disagreement across a plan file (base) and the model (tuned), disagreements first.
        button = page.get_by_role("button", name="Next disagreement", exact=True)
        button.click()  # compares where the model has answered, and queues the rest for it
        # Awaited in the model's answer cache, not in the queue: under load the click reaches the
        # server late, and an empty queue then said "answered" with one answer in the cache (CI).
        cache = wb.app.session.dir / CACHE_NAME

        def cached_answers() -> dict[str, str]:
            lines = cache.read_text().splitlines() if cache.is_file() else []
            rows = [json.loads(x) for x in lines[:-1]]  # the last line may still be being written
            if lines:
                with contextlib.suppress(json.JSONDecodeError):
                    rows.append(json.loads(lines[-1]))
            return {c["env_id"]: c["output"] for c in rows}

        _until(lambda: set(cached_answers()) == set(envs), "the model to answer every test environment", 120)
        _until(lambda: tab.replay.still_to_answer() == 0, "the queue to empty", 60)
        # The model's own answers decide (a shorter budget of new tokens may cut one its plan file has whole).
        tuned = {i: classify(envs[i], out).status for i, out in cached_answers().items()}
        assert set(tuned) == set(envs)
        differ = sorted(i for i in envs if status[(i, "base")] != tuned[i])
        ids = wb.app.catalog.ids()
        here = ids.index(tab.ctl.entry.id)
        after = [ids[(here + k) % len(ids)] for k in range(1, len(ids) + 1)]
        button.click()
        if differ:  # the next one after this environment (wrapping) where the verdicts differ
            found = next(i for i in after if i in differ)
            _until(lambda: tab.replay.drawn is not None and tab.replay.drawn[0] == found, "the disagreement")
            _until(lambda: f"left: base: {status[(found, 'base')]}" in _info(page), "its verdicts")
            assert f"right: tuned: {tuned[found]}" in _info(page)
        else:
            # Waited for on the server: under load the click reaches the tab late, and the
            # browser's notification closes itself after 6 s (CI once missed it in 10 s).
            said = "the two sources agree on every environment"
            _until(lambda: any(said in body for _, body in tab.notes), "the notification", 120)
        page.screenshot(path=str(tmp_path / "replay.png"))
        clock("replay: plan files, the model source, Next disagreement")
    finally:
        wb.stop()
    with capsys.disabled():
        print(clock.report())  # where the minutes go on this machine

"""Benchmark: the workbench's edit latency on the server and page load to a drawn scene.

What it measures:

1. **One edit, server side** — in the largest environments (a block world with 9 blocks; a
   15×15 map with 6 obstacles and a 40-step path), the time from an edit callback to its return:
   the reward machine's re-check of the whole trajectory, the live state of every
   sub-constraint, the draft written to disk, the scene update (moves, colours, the path line,
   the legal-move hints) and the panel update. The tab is a real viser tab (an in-process
   ``ViserServer`` and a websocket client) with 7 other tabs connected, in a session that
   already holds 10,000 records (3,000 goldens on one environment); the re-check alone
   (controller, no viser) is printed beside it, so the share of the GUI is visible. The time to
   open that session (every record re-checked by the reward machine) is printed too.
2. **Page load to drawn scene** — headless Chromium (Debian's, software WebGL) opens the demo
   while 4 other tabs are connected: the time from ``page.goto`` until a screenshot shows the
   block-world table drawn (pixels, not just a canvas), best and median of a few loads.
3. **Keys per item** — an annotator working by keyboard alone: the hotkeys pressed to finish
   and submit a 9-block stack and a 40-step path (target: blocks + 1, path length + 1).
4. **A hot environment** — one tab on a 9-block world, in an empty session and in one with
   3,000 goldens on that environment by 3,000 annotators: an edit (undo, place) and an edit
   after the log grew (a flag, as another annotator's save does: the session summary and the
   agreement are rebuilt). Target: within 2× of the empty session (issue 29; it was 7 s).

5. **Key to verdict in the browser** — in headless Chromium, the time in the page's own clock
   from a key (captured before the page handles it) to the verdict panel's text changing: Space
   and Backspace on the 15×15 map with 40 steps written, a block's letter and Backspace on the
   9-block world (targets: p95 ≤ 100 ms and ≤ 50 ms, issue 25). ``--split`` says where those
   milliseconds go on the 9-block world (to the server, its callback, back to the verdict), as
   shipped and with the scene update withheld.

The issue's targets (p95 < 20 ms per edit; < 3 s to a drawn scene) are printed as PASS/FAIL
lines; they never change the exit status.

Run::

    .venv/bin/python bench/bench_workbench.py            # about half a minute on 2 cores
    .venv/bin/python bench/bench_workbench.py --quick    # fewer repeats, no browser
    .venv/bin/python bench/bench_workbench.py --split    # where a key's milliseconds go
"""

from __future__ import annotations

import argparse
import functools
import io
import itertools
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "_support"))

from session_support import checked_record

from safenet_core.annotation.sessions import Session
from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from safenet_core.domains.common import dumps
from safenet_core.tasks.entries import EnvEntry, entry_from_env
from workbench.catalog import Catalog
from workbench.controller import AnnotationController, suggest_plan

__all__ = ["big_envs", "main"]


def big_envs() -> tuple[EnvEntry, EnvEntry]:
    """The largest environments: 9 blocks, and a 15×15 map with 6 obstacles allowing 40 steps."""
    rng = np.random.default_rng(7)
    block, _ = bw.generate(rng, 9)
    while True:
        m = pp.generate(rng, size=(15, 15), obstacles=(6, 6))
        if m.t_g >= 30 and m.t_min >= 15:
            return entry_from_env(block), entry_from_env(m)


def _times(fn: Callable[[], object], n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1000)
    return out


def _path_to_40(ctl: AnnotationController) -> None:
    ctl.suggest()
    while ctl.t < 39:
        ctl.wait()


def _edit_pairs(ctl: AnnotationController, block: bool) -> tuple[Callable[[], object], Callable[[], object]]:
    if block:
        last = str(ctl.steps[-1])
        return ctl.undo, lambda: ctl.place(last)
    return ctl.wait, ctl.undo


def _line(entry: EnvEntry, traj: tuple[Any, ...], i: int, annotator: str) -> str:
    """One log line: ``traj`` on ``entry`` saved by ``annotator``, golden or negative as it checks."""
    return dumps(checked_record(entry, traj, annotator=annotator, saved_at=2.0 + i).to_json()) + "\n"


def _fill_log(folder: Path, session: str, entries: tuple[EnvEntry, EnvEntry], n: int) -> None:
    """Write ``n`` valid golden records (30 % of them on one environment) straight to a log."""
    (folder / session).mkdir(parents=True, exist_ok=True)
    plans = [(e, tuple(tuple(s) if isinstance(s, list) else s for s in suggest_plan(e))) for e in entries]
    lines = [_line(*(plans[0] if i % 10 < 3 else plans[1]), i, f"a{i % 500}") for i in range(n)]
    (folder / session / "records.jsonl").write_text("".join(lines), encoding="utf-8")


def bench_edits(n: int, records: int = 10_000, tabs: int = 8) -> dict[str, Any]:
    """Median and p95 milliseconds of one edit, controller only and through a viser tab."""
    from viser_wsclient import FakeViserClient

    from workbench.server import WorkbenchConfig, start

    block, grid = big_envs()
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        _fill_log(Path(tmp), "b2", (block, grid), records)
        t0 = time.perf_counter()
        loaded = Session(tmp, "b2")
        out["session_load_s"] = time.perf_counter() - t0
        out["session_records"] = len(loaded.records)
        del loaded
        ctl = AnnotationController(Catalog([block, grid]), Session(tmp, "b1"), "bench")
        for name, entry in (
            ("blockworld 9 blocks", block),
            ("pathplanning 15×15, 6 obstacles, 40 steps", grid),
        ):
            ctl.open(entry.id)
            if entry.task == "blockworld":
                for b in suggest_plan(entry)[:-1]:
                    ctl.place(str(b))
                ctl.place(str(suggest_plan(entry)[-1]))
            else:
                _path_to_40(ctl)
            a, b = _edit_pairs(ctl, entry.task == "blockworld")
            ts = [t for _ in range(n) for t in (_times(a, 1)[0], _times(b, 1)[0])]
            out.setdefault(name, {})["recheck_ms"] = ts
        wb = start(WorkbenchConfig(port=0, sessions_dir=Path(tmp), session="b2"))
        try:
            wb.app.catalog.add(block)
            wb.app.catalog.add(grid)
            others = [FakeViserClient(wb.url) for _ in range(tabs - 1)]
            wb.app.wait_for_clients(tabs - 1, timeout=300)
            with FakeViserClient(wb.url):
                tab = next(
                    c
                    for c in wb.app.wait_for_clients(tabs, timeout=300)
                    if c.client.client_id == max(wb.app.clients)
                )
                for name, entry in (
                    ("blockworld 9 blocks", block),
                    ("pathplanning 15×15, 6 obstacles, 40 steps", grid),
                ):
                    with tab.lock:
                        tab.ctl.open(entry.id)
                        if entry.task == "blockworld":
                            for s in suggest_plan(entry):
                                tab.ctl.place(str(s))
                        else:
                            _path_to_40(tab.ctl)
                        tab.refresh()
                    a, b = _edit_pairs(tab.ctl, entry.task == "blockworld")
                    act_a, act_b = tab.act(a), tab.act(b)
                    ts = []
                    for _ in range(n):
                        ts += _times(lambda f=act_a: f(None), 1) + _times(lambda f=act_b: f(None), 1)
                    assert not [x for x in tab.notes if x[0] != "Not done" and "Saved" not in x[0]], tab.notes
                    out[name]["edit_ms"] = ts
                out["keys_per_item"] = _keys_per_item(tab, block, grid)
            for c in others:
                c.close()
        finally:
            wb.stop()
    return out


def _keys_per_item(tab: Any, block: EnvEntry, grid: EnvEntry) -> dict[str, tuple[int, int]]:
    """Hotkeys an annotator presses to build and submit each item, and the item's size."""
    out: dict[str, tuple[int, int]] = {}
    for entry in (block, grid):
        with tab.lock:
            tab.ctl.open(entry.id)  # restores the edit benchmark's draft; start the item afresh
            tab.ctl.reset()
            tab.refresh()
        presses = 0

        def press(label: str) -> None:
            nonlocal presses
            cmds = {**tab.commands, **tab.env_keys}
            for cb in cmds[label]._impl.trigger_cb:
                cb(None)
            presses += 1

        plan = suggest_plan(entry)
        if entry.task == "blockworld":
            for b in plan:
                press(f"Place block {b}")
            size = len(plan)
        else:
            names = {(0, 1): "Move up", (0, -1): "Move down", (-1, 0): "Move left", (1, 0): "Move right"}
            for a, b in itertools.pairwise(plan):
                d = (b[0] - a[0], b[1] - a[1])
                press(names.get(d, "Wait (Space)"))
            size = len(plan) - 1
        before = tab.ctl.session.log_length
        press("Submit (Enter)")
        if tab.ctl.session.log_length != before + 1:
            raise RuntimeError(f"the keyboard-only item on {entry.id} was not saved: {tab.notes[-2:]}")
        out[entry.task] = (presses, size)
    return out


def bench_page_load(loads: int) -> list[float] | str:
    """Seconds from ``page.goto`` to a screenshot with the table drawn, per load."""
    import os

    if not os.path.exists("/usr/bin/chromium"):
        return "skipped: /usr/bin/chromium is missing"
    from browser_support import close, launch
    from PIL import Image
    from playwright.sync_api import sync_playwright

    from workbench.server import WorkbenchConfig, start

    def table_drawn(png: bytes) -> bool:
        img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
        r, g, b = img[..., 0], img[..., 1], img[..., 2]
        return int(((r - b > 40) & (r > g) & (g > b) & (r > 120)).sum()) > 2000

    from viser_wsclient import FakeViserClient

    times = []
    with tempfile.TemporaryDirectory() as tmp:
        wb = start(WorkbenchConfig(port=0, sessions_dir=Path(tmp)))
        others = [FakeViserClient(wb.url) for _ in range(4)]  # the page loads beside 4 busy tabs
        try:
            with sync_playwright() as p:
                ctx, profile = launch(p)
                try:
                    for _ in range(loads):
                        page = ctx.new_page()
                        t0 = time.perf_counter()
                        page.goto(wb.url)
                        while not table_drawn(
                            page.screenshot(clip={"x": 0, "y": 150, "width": 950, "height": 700})
                        ):
                            if time.perf_counter() - t0 > 30:
                                raise TimeoutError("the scene was not drawn within 30 s")
                        times.append(time.perf_counter() - t0)
                        page.close()
                finally:
                    close(ctx, profile)
        finally:
            for c in others:
                c.close()
            wb.stop()
    return times


# In the page's own clock: a key's time (capture phase, before the page handles it) to the first
# change of the verdict panel's text after it (the server's answer drawn). Each press's key and
# verdict on the wall clock too (window.__keys), to set against the server's.
_LATENCY_JS = """
(() => {
  window.__lat = []; window.__keys = []; let t0 = null, key = null, before = null;
  const verdict = () => { const v = document.querySelector('#verdict'); return v ? v.innerText : ''; };
  document.addEventListener('keydown', (e) => {
    // The first real key of each press (the bench arms it): modifiers and keys the page itself
    // dispatches while handling one are not new presses.
    if (!window.__armed || ['Shift', 'Control', 'Alt', 'Meta'].includes(e.key)) return;
    window.__armed = false; t0 = performance.now(); key = Date.now(); before = verdict();
  }, true);
  new MutationObserver(() => {
    if (t0 !== null && verdict() !== before) {
      window.__lat.push(performance.now() - t0); window.__keys.push([key, Date.now()]); t0 = null;
    }
  }).observe(document.body, {subtree: true, childList: true, characterData: true});
})()
"""


def bench_key_latency(presses: int) -> dict[str, list[float]] | str:
    """Milliseconds from a key to the verdict redrawn in headless Chromium, per press: arrow keys
    and Backspace on the 15×15 map (40 steps written), a block's letter and Backspace on 9 blocks."""
    import os

    if not os.path.exists("/usr/bin/chromium"):
        return "skipped: /usr/bin/chromium is missing"
    from browser_support import until, workbench_pages

    block, grid = big_envs()
    out: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp, workbench_pages(Path(tmp), "keys") as (wb, pages, tabs):
        page, tab = pages[0], tabs[0]
        wb.app.catalog.add(block)
        wb.app.catalog.add(grid)
        for name, entry in (("pathplanning 15×15, 40 steps", grid), ("blockworld 9 blocks", block)):
            with tab.lock:
                tab.ctl.open(entry.id)
                tab.ctl.reset()
                if entry.task == "blockworld":
                    for b in suggest_plan(entry)[:-1]:
                        tab.ctl.place(str(b))
                else:
                    _path_to_40(tab.ctl)
                    tab.ctl.undo()
                tab.refresh()
            until(lambda e=entry: e.id in str(page.locator("#env-title").first.inner_text()), "the title")
            page.evaluate(_LATENCY_JS)
            # 15×15: wait a step, undo it (every press changes the verdict)
            keys = _block_keys(entry) if entry.task == "blockworld" else ["Space", "Backspace"]
            _press(page, keys, presses)
            out[name] = [float(x) for x in page.evaluate("window.__lat")]
    return out


def _block_keys(entry: EnvEntry) -> list[str]:
    """Place the last block of the planner's stack, take it back: every press changes the verdict."""
    last = str(suggest_plan(entry)[-1])
    return [f"Shift+{last}" if last.isupper() else last, "Backspace"]


def _press(page: Any, keys: list[str], presses: int) -> None:
    """Press ``keys`` in turn, each once the verdict of the one before it changed."""
    from browser_support import until

    start = int(page.evaluate("window.__lat.length"))
    for i in range(presses):
        page.evaluate("document.activeElement && document.activeElement.blur(); window.__armed = true")
        page.keyboard.press(keys[i % 2])
        until(
            lambda i=i: page.evaluate("window.__lat.length") > start + i, f"the verdict after press {i}", 30
        )
        time.sleep(0.2)  # let the press's later redraws land before the next key


def bench_key_split(presses: int) -> dict[str, dict[str, list[float]]] | str:
    """Where a key's milliseconds go on the 9-block world, as shipped and with the scene update
    withheld (a diagnosis only: the scene then lags the panel): key to the server's callback,
    the callback, and its end to the verdict redrawn. The page's ``Date.now()`` and the server's
    ``time.time()`` read one clock (one machine)."""
    import os

    if not os.path.exists("/usr/bin/chromium"):
        return "skipped: /usr/bin/chromium is missing"
    from browser_support import until, workbench_pages

    import workbench.app as app
    import workbench.scenes.stack as stack

    calls: list[tuple[float, float]] = []
    act, update = app.ClientApp.act, stack.BlockScene.update

    def timed_act(self: Any, fn: Callable[[], object], **kw: Any) -> Callable[[Any], None]:
        handler = act(self, fn, **kw)

        def run(event: Any = None) -> None:
            t0 = time.time() * 1000
            handler(event)
            calls.append((t0, time.time() * 1000))

        return run

    block, _ = big_envs()
    out: dict[str, dict[str, list[float]]] = {}
    app.ClientApp.act = timed_act  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as tmp, workbench_pages(Path(tmp), "split") as (wb, pages, tabs):
            page, tab = pages[0], tabs[0]
            wb.app.catalog.add(block)
            with tab.lock:
                tab.ctl.open(block.id)
                for b in suggest_plan(block)[:-1]:
                    tab.ctl.place(str(b))
                tab.refresh()
            until(lambda: block.id in str(page.locator("#env-title").first.inner_text()), "the title")
            page.evaluate(_LATENCY_JS)
            for name, scene_update in (("as shipped", update), ("scene update withheld", None)):
                stack.BlockScene.update = scene_update or (lambda *a, **k: None)  # type: ignore[method-assign]
                page.evaluate("window.__keys = []")
                calls.clear()
                _press(page, _block_keys(block), presses)
                rows: dict[str, list[float]] = {
                    "to server": [],
                    "callback": [],
                    "to verdict": [],
                    "total": [],
                }
                for key, shown in page.evaluate("window.__keys"):
                    start, end = next(c for c in calls if c[0] >= key - 1)  # its callback
                    for part, ms in zip(
                        rows, (start - key, end - start, shown - end, shown - key), strict=True
                    ):
                        rows[part].append(ms)
                out[name] = rows
    finally:
        app.ClientApp.act, stack.BlockScene.update = act, update  # type: ignore[method-assign]
    return out


def _hot_log(folder: Path, block: EnvEntry, plan: list[str], count: int) -> None:
    """``count`` saves on ``block``, each by another annotator (goldens and negatives as checked)."""
    folder.mkdir()
    perms = itertools.islice(itertools.permutations(plan), count)
    lines = [_line(block, tuple(traj), i, f"a{i}") for i, traj in enumerate(perms)]
    (folder / "records.jsonl").write_text("".join(lines), encoding="utf-8")


def _hot_times(root: Path, block: EnvEntry, plan: list[str], n: int) -> tuple[list[float], list[float]]:
    """Seconds of ``n`` edits (undo, place) and of ``n`` flag-then-edit rounds in one viser tab."""
    from viser_wsclient import FakeViserClient

    from workbench.server import WorkbenchConfig, start

    wb = start(WorkbenchConfig(port=0, sessions_dir=root, session="hot", annotator="bench"))
    try:
        wb.app.catalog.add(block)
        with FakeViserClient(wb.url):
            tab = wb.app.wait_for_clients(1, timeout=300)[0]
            with tab.lock:
                tab.ctl.open(block.id)
                for b in plan:
                    tab.ctl.place(b)
                tab.refresh()
            undo, place = tab.act(tab.ctl.undo), tab.act(functools.partial(tab.ctl.place, plan[-1]))
            session = wb.app.session
            edit, grown = [], []
            for i in range(n):
                edit += _times(lambda: (undo(None), place(None)), 1)
                flag = tab.act(functools.partial(session.flag, block.id, block.task, "other", f"n{i}", {}))
                grown += _times(lambda f=flag: (f(None), undo(None), place(None)), 1)
    finally:
        wb.stop()
    return edit, grown


def bench_hot_env(n: int, goldens: int = 3000) -> dict[str, dict[str, float]]:
    """Median milliseconds of an edit, and of an edit after the log grew, empty vs hot session."""
    block, _ = big_envs()
    plan = [str(b) for b in suggest_plan(block)]
    out: dict[str, dict[str, float]] = {}
    for label, count in (("empty session", 0), (f"{goldens} saves on the open environment", goldens)):
        with tempfile.TemporaryDirectory() as tmp:
            _hot_log(Path(tmp) / "hot", block, plan, count)
            edit, grown = _hot_times(Path(tmp), block, plan, n)
        out[label] = {
            "edit_ms": statistics.median(edit) / 2,
            "grown_ms": statistics.median(grown) / 3,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the numbers.

    Args:
        argv: Command-line arguments (``--quick``, ``--json FILE``).
    """
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repeats and no browser")
    ap.add_argument("--json", type=Path, help="also write the numbers as JSON")
    ap.add_argument(
        "--split",
        action="store_true",
        help="only where a key's milliseconds go on the 9-block world (browser; about a minute)",
    )
    args = ap.parse_args(argv)
    if args.split:
        split = bench_key_split(40)
        if isinstance(split, str):
            print(f"key to verdict, split: {split}")
            return 0
        print("key to verdict, 9-block world, headless Chromium (software WebGL), ms: median / p95")
        for name, rows in split.items():
            cells = []
            for part, xs in rows.items():
                ys = sorted(xs)
                cells.append(
                    f"{part} {statistics.median(ys):5.1f} / {ys[min(len(ys) - 1, int(0.95 * len(ys)))]:5.1f}"
                )
            print(f"{name:<22} " + "   ".join(cells))
        if args.json:
            args.json.write_text(json.dumps({"key_split_ms": split}, indent=2) + "\n")
        return 0
    n = 10 if args.quick else 50
    edits = bench_edits(n)
    result: dict[str, Any] = {"edits": {}}
    print(
        f"session of {edits.pop('session_records')} records opened (each re-checked) in "
        f"{edits.pop('session_load_s'):.2f} s"
    )
    keys = edits.pop("keys_per_item")
    print(
        "one edit (ms), 8 tabs connected, 10,000 records: re-check only (controller) vs through the viser tab"
    )
    print(f"{'environment':<44} {'re-check med':>12} {'p95':>7} {'edit med':>9} {'p95':>7}  target < 20 ms")
    for name, d in edits.items():
        rc, ed = sorted(d["recheck_ms"]), sorted(d["edit_ms"])
        p95 = lambda xs: xs[min(len(xs) - 1, int(0.95 * len(xs)))]  # noqa: E731
        row = {
            "recheck_median": statistics.median(rc),
            "recheck_p95": p95(rc),
            "edit_median": statistics.median(ed),
            "edit_p95": p95(ed),
        }
        result["edits"][name] = row
        verdict = "PASS" if row["edit_p95"] < 20 else "FAIL"
        print(
            f"{name:<44} {row['recheck_median']:>12.2f} {row['recheck_p95']:>7.2f} "
            f"{row['edit_median']:>9.2f} {row['edit_p95']:>7.2f}  {verdict}"
        )
    for task, (presses, size) in keys.items():
        target = size + 1
        verdict = "PASS" if presses <= target else "FAIL"
        what = "blocks" if task == "blockworld" else "path length"
        print(f"keys per item, {task}: {presses} (the {what} is {size}; target {target})  {verdict}")
    result["keys_per_item"] = keys
    hot = bench_hot_env(5 if args.quick else 20)
    result["hot_env"] = hot
    (empty, e), (busy, b) = hot.items()
    for what in ("edit_ms", "grown_ms"):
        ratio = b[what] / e[what]
        name = "an edit" if what == "edit_ms" else "an action after the log grew"
        print(
            f"{name}, median per callback: {empty} {e[what]:.1f} ms, {busy} {b[what]:.1f} ms, "
            f"{ratio:.2f}×  target ≤ 2×  {'PASS' if ratio <= 2 else 'FAIL'}"
        )
    if not args.quick:
        lat = bench_key_latency(60)
        result["key_to_verdict_ms"] = lat
        if isinstance(lat, str):
            print(f"key to verdict in the browser: {lat}")
        else:
            targets = {"pathplanning 15×15, 40 steps": 100, "blockworld 9 blocks": 50}
            for name, ms in lat.items():
                xs = sorted(ms)
                p95 = xs[min(len(xs) - 1, int(0.95 * len(xs)))]
                verdict = "PASS" if p95 <= targets[name] else "FAIL"
                print(
                    f"key to verdict in headless Chromium, {name}: median {statistics.median(xs):.0f} ms, "
                    f"p95 {p95:.0f} ms over {len(xs)} presses  target p95 ≤ {targets[name]} ms  {verdict}"
                )
        loads = bench_page_load(5)
        result["page_load_s"] = loads
        if isinstance(loads, str):
            print(f"page load to drawn scene: {loads}")
        else:
            verdict = "PASS" if statistics.median(loads) < 3 else "FAIL"
            print(
                "page load to drawn scene (headless Chromium, software WebGL, demo, 4 other tabs): "
                f"best {min(loads):.2f} s, median {statistics.median(loads):.2f} s "
                f"over {len(loads)} loads  target < 3 s  {verdict}"
            )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

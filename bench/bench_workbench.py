"""Benchmark: the workbench's edit latency on the server and page load to a drawn scene.

What it measures:

1. **One edit, server side** — in the largest environments (a block world with 9 blocks; a
   15×15 map with 6 obstacles and a 40-step path), the time from an edit callback to its return:
   the reward machine's re-check of the whole trajectory, the live state of every
   sub-constraint, the scene update (moves, colours, the path line) and the panel update. The
   tab is a real viser tab (an in-process ``ViserServer`` and a websocket client). The re-check
   alone (controller, no viser) is printed beside it, so the share of the GUI is visible.
2. **Page load to drawn scene** — headless Chromium (Debian's, software WebGL) opens the demo:
   the time from ``page.goto`` until a screenshot shows the block-world table drawn (pixels, not
   just a canvas), best and median of a few loads.

The issue's targets (< 20 ms per edit; < 3 s to a drawn scene) are printed as PASS/FAIL lines;
they never change the exit status.

Run::

    .venv/bin/python bench/bench_workbench.py            # about half a minute on 2 cores
    .venv/bin/python bench/bench_workbench.py --quick    # fewer repeats, no browser
"""

from __future__ import annotations

import argparse
import io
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

from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from workbench.catalog import Catalog
from workbench.controller import AnnotationController, suggest_plan
from workbench.sessions import Session
from workbench.tasks import EnvEntry, entry_from_env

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


def bench_edits(n: int) -> dict[str, Any]:
    """Median and p95 milliseconds of one edit, controller only and through the viser tab."""
    from viser_wsclient import FakeViserClient

    from workbench.server import WorkbenchConfig, start

    block, grid = big_envs()
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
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
            with FakeViserClient(wb.url):
                tab = wb.app.wait_for_clients(1)[0]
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
        finally:
            wb.stop()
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

    times = []
    with tempfile.TemporaryDirectory() as tmp:
        wb = start(WorkbenchConfig(port=0, sessions_dir=Path(tmp)))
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
            wb.stop()
    return times


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the numbers.

    Args:
        argv: Command-line arguments (``--quick``, ``--json FILE``).
    """
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repeats and no browser")
    ap.add_argument("--json", type=Path, help="also write the numbers as JSON")
    args = ap.parse_args(argv)
    n = 10 if args.quick else 50
    edits = bench_edits(n)
    result: dict[str, Any] = {"edits": {}}
    print("one edit (ms): re-check only (controller) vs through the viser tab (re-check + scene + panel)")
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
    if not args.quick:
        loads = bench_page_load(5)
        result["page_load_s"] = loads
        if isinstance(loads, str):
            print(f"page load to drawn scene: {loads}")
        else:
            verdict = "PASS" if statistics.median(loads) < 3 else "FAIL"
            print(
                "page load to drawn scene (headless Chromium, software WebGL, demo): "
                f"best {min(loads):.2f} s, median {statistics.median(loads):.2f} s "
                f"over {len(loads)} loads  target < 3 s  {verdict}"
            )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Smoke run of ``bench/probe_durability.py``: one SIGKILL round, two tabs, a full disk (as root) and
readers racing a live server lose and mix nothing."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from bench_support import load_bench

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")


@pytest.mark.slow
@pytest.mark.gui
def test_a_kill_round_and_two_tabs_lose_and_mix_nothing(tmp_path: Path) -> None:
    out = tmp_path / "probe.json"
    assert (
        load_bench("probe_durability").main(
            ["--rounds", "1", "--tabs", "2", "--saves", "3", "--json", str(out)]
        )
        == 0
    )
    report = json.loads(out.read_text())
    kills, tabs = report["sigkill"], report["tabs"]
    assert kills["confirmed"] > 0 and kills["lost"] == 0 and kills["recovered"] >= kills["confirmed"]
    assert tabs["confirmed"] == tabs["lines"] == 6 and tabs["interleaved"] == tabs["duplicates"] == 0
    race = report["readers_racing"]
    assert race["reader_opens"] > 0 and race["reader_failures"] == race["internal_errors"] == 0
    assert race["confirmed"] == race["lines"] == race["recovered"] == 6
    disk = report["full_disk"]
    if disk is None:
        assert os.geteuid() != 0, "root mounts a tmpfs here; the full-disk probe must run"
    else:
        assert disk["refused_full"] > 0 and disk["lost"] == disk["bad_lines"] == disk["internal_errors"] == 0
        assert disk["confirmed"] == disk["lines"] == disk["recovered"] > 0


@pytest.mark.slow
@pytest.mark.gui
@pytest.mark.parametrize("store", ["sqlite", "postgresql"])
def test_every_probe_on_the_database_stores(
    tmp_path: Path, store: str, request: pytest.FixtureRequest
) -> None:
    """The same probes on SQLite and PostgreSQL, plus two workbench processes on one session (and,
    for PostgreSQL, the database server killed and restarted while tabs save)."""
    if store == "postgresql":
        request.getfixturevalue("pg_server")  # skips (fails under CI=true) where no server can be had
    out = tmp_path / "probe.json"
    argv = ["--store", store, "--rounds", "1", "--tabs", "2", "--saves", "2", "--two-servers", "4"]
    assert load_bench("probe_durability").main([*argv, "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["sigkill"]["lost"] == 0 and report["sigkill"]["confirmed"] > 0
    tabs = report["tabs"]
    assert tabs["confirmed"] == tabs["lines"] == 4 and tabs["interleaved"] == tabs["duplicates"] == 0
    race = report["readers_racing"]
    assert race["reader_failures"] == race["internal_errors"] == race["lost"] == 0
    pair = report["two_servers"]
    assert pair["server_errors"] == [] and pair["lost"] == pair["duplicates"] == pair["internal_errors"] == 0
    assert pair["lines"] == sum(pair["confirmed"]) == pair["recovered"] > 0
    assert pair["learned_n"] > 0  # each server learned the other's saves
    if store == "postgresql":
        restart = report["database_restart"]
        assert restart["refused_while_down"] > 0 and restart["resumed"] > 0
        assert restart["lost"] == restart["internal_errors"] == 0
        assert restart["confirmed"] == restart["recovered"] == restart["lines"]
    elif os.geteuid() == 0:
        disk = report["full_disk"]
        assert disk["refused_full"] > 0 and disk["lost"] == disk["bad_lines"] == disk["internal_errors"] == 0

"""safenet_core.annotation.gcpause: the cycle collector is held off only inside the blocks, and
comes back exactly as it was, after nested, concurrent and failing blocks and session opens."""

from __future__ import annotations

import gc
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from safenet_core.annotation.gcpause import paused_gc
from safenet_core.annotation.sessions import Session
from safenet_core.errors import ConfigError


@pytest.fixture(autouse=True)
def _collector_restored() -> Iterator[None]:
    was = gc.isenabled()
    yield
    (gc.enable if was else gc.disable)()


def test_nested_blocks_hold_it_off_until_the_outer_one_ends() -> None:
    gc.enable()
    with paused_gc():
        assert not gc.isenabled()
        with paused_gc():
            assert not gc.isenabled()
        assert not gc.isenabled()
    assert gc.isenabled()


def test_a_collector_that_was_off_stays_off() -> None:
    gc.disable()
    with paused_gc():
        assert not gc.isenabled()
    assert not gc.isenabled()


def test_a_block_that_raises_gives_it_back() -> None:
    gc.enable()
    with pytest.raises(RuntimeError), paused_gc():
        raise RuntimeError("boom")
    assert gc.isenabled()


def test_concurrent_blocks_give_it_back_when_the_last_one_ends() -> None:
    gc.enable()
    entered, release = threading.Event(), threading.Event()

    def other() -> None:
        with paused_gc():
            entered.set()
            release.wait(10)

    t = threading.Thread(target=other)
    with paused_gc():
        t.start()
        assert entered.wait(10)
    assert not gc.isenabled(), "the other thread's block still runs"
    release.set()
    t.join(10)
    assert gc.isenabled()


def test_a_session_open_leaves_it_as_it_was_even_when_the_load_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    gc.enable()
    s = Session(tmp_path, "s")
    s.close()
    assert gc.isenabled()
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "records.jsonl").write_text('{"kind": "golden"}\n' * 3)
    gc.disable()
    with Session(tmp_path, "bad") as bad:  # its lines are skipped and reported
        assert bad.warnings and not bad.records
    assert not gc.isenabled()
    gc.enable()

    def unreadable(self: Session, lines: object, skips: object = None) -> None:
        assert not gc.isenabled(), "the load runs with the collector held off"
        raise ConfigError("the store could not be read")

    monkeypatch.setattr(Session, "_ingest", unreadable)
    with pytest.raises(ConfigError, match="could not be read"):
        Session(tmp_path, "s")
    assert gc.isenabled()

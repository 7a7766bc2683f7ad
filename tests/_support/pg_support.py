"""A throwaway PostgreSQL server for tests and probes: Debian's ``postgresql`` binaries, a cluster
in a temporary folder owned by the ``postgres`` user, on a free port of 127.0.0.1, fsync on.

``SAFENET_TEST_POSTGRES=postgresql://…`` uses that server instead (nothing is started). Without
either, :func:`why_not` says in one line why not, for a skip (or, under ``CI=true``, a failure:
``scripts/test.sh`` installs the package when it runs as root).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Cluster", "cluster", "why_not"]

_BIN = Path("/usr/lib/postgresql")


def _bindir() -> Path | None:
    found = sorted(
        _BIN.glob("*/bin/pg_ctl"),
        key=lambda p: int(p.parent.parent.name) if p.parent.parent.name.isdigit() else 0,
    )
    return found[-1].parent if found else None


def why_not() -> str | None:
    """Why no PostgreSQL server can be had here (``None``: one can)."""
    if os.environ.get("SAFENET_TEST_POSTGRES"):
        return None
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return "psycopg is not installed (pip install 'safenet[postgres]')"
    if _bindir() is None:
        return "Debian's postgresql is not installed (apt-get install postgresql; scripts/test.sh does it)"
    if os.geteuid() != 0:
        return "starting a throwaway PostgreSQL server needs root (to run it as the postgres user)"
    if shutil.which("runuser") is None:
        return "runuser is missing (util-linux)"
    return None


@dataclass
class Cluster:
    """A running server: :attr:`url` to connect; :meth:`restart` stops and starts it (a crash of
    the database server, for the probes); :meth:`stop` ends it and deletes its folder."""

    url: str
    folder: Path | None = None
    port: int = 0

    def _ctl(self, *args: str) -> None:
        bindir = _bindir()
        assert bindir is not None and self.folder is not None
        subprocess.run(
            [
                "runuser",
                "-u",
                "postgres",
                "--",
                str(bindir / "pg_ctl"),
                "-D",
                str(self.folder / "data"),
                *args,
            ],
            check=True,
            capture_output=True,
        )

    def start(self) -> None:
        opts = f"-k {self.folder} -p {self.port} -c listen_addresses=127.0.0.1 -c fsync=on"
        self._ctl("-o", opts, "-l", str(self.folder / "log"), "-w", "-t", "60", "start")

    def stop(self, mode: str = "fast") -> None:
        if self.folder is not None:
            with contextlib.suppress(subprocess.CalledProcessError):
                self._ctl("-m", mode, "-w", "stop")

    def restart(self, down_s: float = 0.0) -> None:
        """Kill the server (``immediate``: no shutdown checkpoint, like a crash), wait, start it."""
        self.stop("immediate")
        time.sleep(down_s)
        self.start()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def cluster() -> Iterator[Cluster]:
    """A PostgreSQL server for the ``with`` block (see the module's docstring)."""
    given = os.environ.get("SAFENET_TEST_POSTGRES")
    if given:
        yield Cluster(url=given)
        return
    why = why_not()
    if why is not None:
        raise RuntimeError(why)
    bindir = _bindir()
    assert bindir is not None
    folder = Path(tempfile.mkdtemp(prefix="safenet-pg-"))
    shutil.chown(folder, "postgres", "postgres")
    subprocess.run(
        [
            "runuser",
            "-u",
            "postgres",
            "--",
            str(bindir / "initdb"),
            "-D",
            str(folder / "data"),
            "-A",
            "trust",
            "-U",
            "postgres",
            "--no-sync",
        ],
        check=True,
        capture_output=True,
    )
    port = _free_port()
    c = Cluster(url=f"postgresql://postgres@127.0.0.1:{port}/postgres", folder=folder, port=port)
    try:
        c.start()
        yield c
    finally:
        c.stop()
        shutil.rmtree(folder, ignore_errors=True)

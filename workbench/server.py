"""Starting the workbench: build the data, start viser, attach the app.

:func:`start` returns a running :class:`Workbench` (server, app, URL) without blocking, for tests
and benchmarks; :func:`serve` is what ``safenet workbench`` runs: it starts, prints the URL and
waits until interrupted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError
from workbench.app import WorkbenchApp
from workbench.catalog import Catalog, PlanSet, demo_catalog, demo_plans, load_folder
from workbench.sessions import Session, validate_name
from workbench.tasks import entry_from_json

__all__ = ["Workbench", "WorkbenchConfig", "load_data", "serve", "start"]


@dataclass(frozen=True)
class WorkbenchConfig:
    """How to run the workbench.

    Attributes:
        host: Interface to bind; ``127.0.0.1`` keeps it on this machine.
        port: TCP port; 0 picks a free one.
        data: A dataset folder (from ``safenet data build``) to annotate; ``None``: the demo data.
        session: The session name (``sessions/<name>/``).
        annotator: The default annotator name of new tabs.
        sessions_dir: Where sessions live.
        plans: Extra plan files (JSON Lines ``{"env_id", "source", "output"}``) to replay.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    data: Path | None = None
    session: str = "default"
    annotator: str = "annotator"
    sessions_dir: Path = Path("sessions")
    plans: tuple[Path, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"`--port` must be in 0..65535, got {self.port}")
        validate_name(self.session, "session")
        validate_name(self.annotator, "annotator")


@dataclass
class Workbench:
    """A running workbench.

    Attributes:
        server: The ``viser.ViserServer``.
        app: The app on it.
        url: Where to open it.
    """

    server: Any
    app: WorkbenchApp
    url: str

    def stop(self) -> None:
        """Stop the playback threads and the server."""
        self.app.close()
        self.server.stop()


def load_data(config: WorkbenchConfig, session: Session) -> tuple[Catalog, PlanSet]:
    """The environments and plans to offer: the folder's or the demo's, plus the session's own.

    Args:
        config: The configuration.
        session: The session (environments of its records are added, e.g. typed ones).
    """
    if config.data is not None:
        catalog, plans = load_folder(config.data)
    else:
        catalog = demo_catalog()
        plans = demo_plans(catalog)
    for path in config.plans:
        plans.read(path)
    for r in session.records:
        if r.env_id not in catalog and r.env:
            try:
                catalog.add(entry_from_json(r.env))
            except ConfigError as e:
                session.warnings.append(f"record {r.record_id}: {e}")
    return catalog, plans


def start(config: WorkbenchConfig) -> Workbench:
    """Start the workbench without blocking.

    Args:
        config: The configuration.

    Raises:
        MissingExtraError: viser is not installed.
    """
    from safenet_core.errors import MissingExtraError

    try:
        import viser
    except ImportError:
        raise MissingExtraError("the workbench needs viser and trimesh: pip install 'safenet[gui]'") from None
    session = Session(config.sessions_dir, config.session)
    catalog, plans = load_data(config, session)
    server = viser.ViserServer(host=config.host, port=config.port, verbose=False)
    app = WorkbenchApp(server, catalog, plans, session, config.annotator)
    host = "localhost" if config.host in ("127.0.0.1", "0.0.0.0", "") else config.host
    return Workbench(server, app, f"http://{host}:{server.get_port()}")


def serve(config: WorkbenchConfig) -> int:
    """Run the workbench until Ctrl-C; prints the URL.

    Args:
        config: The configuration.
    """
    wb = start(config)
    for w in wb.app.session.warnings:
        print(f"warning: {w}", flush=True)
    n = len(wb.app.catalog)
    print(f"SafeNet Workbench: {n} environments, session {config.session!r}", flush=True)
    print(f"open {wb.url}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        wb.stop()
    return 0

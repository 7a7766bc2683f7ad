"""Starting the workbench: build the data, start viser, attach the app.

:func:`start` returns a running :class:`Workbench` (server, app, URL) without blocking, for tests
and benchmarks; :func:`serve` is what ``safenet workbench`` runs: it starts, prints the URL and
waits until interrupted. Every request needs the access token and every websocket a local
Origin (:mod:`workbench.security`); uploads over the limit are refused on their first message
(:mod:`workbench.viser_guard`).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safenet_core.annotation.sessions import Session, validate_name
from safenet_core.annotation.stores import validate_store
from safenet_core.errors import ConfigError, SafenetError
from safenet_core.tasks.entries import entry_from_json
from workbench.app import WorkbenchApp
from workbench.catalog import Catalog, PlanSet, demo_catalog, demo_plans, load_folder
from workbench.model_source import CACHE_NAME, Generate, ModelPlans, ModelSource
from workbench.security import (
    AccessPolicy,
    Refusal,
    allowed_origins,
    check_host,
    is_loopback,
    machine_addresses,
    new_token,
    validate_token,
)
from workbench.uploads import MAX_UPLOAD_BYTES

__all__ = ["Workbench", "WorkbenchConfig", "access_lines", "load_data", "serve", "start"]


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
        models: Models that answer the open environment on demand as replay sources
            (``--model-source LABEL=PATH``; :mod:`workbench.model_source`).
        token: The access token (``--token``); ``None``: a random one at each start.
        require_token: ``False`` (``--no-token``) serves without a token: anyone who can reach
            the port may use it (the Origin check stays).
        allow_origins: Origins besides this server allowed to open the websocket
            (``--allow-origin``, e.g. a reverse proxy's ``https://workbench.example.org``).
        store: Where the session's log lives (``--store``: ``jsonl``, ``sqlite`` or a
            ``postgresql://`` URL; an existing JSON Lines session asked for ``sqlite`` is moved
            into it); ``None``: what the session folder has, and SQLite for a new session
            (:mod:`safenet_core.annotation.stores`).
    """

    host: str = "127.0.0.1"
    port: int = 8080
    data: Path | None = None
    session: str = "default"
    annotator: str = "annotator"
    sessions_dir: Path = Path("sessions")
    plans: tuple[Path, ...] = field(default_factory=tuple)
    models: tuple[ModelSource, ...] = ()
    token: str | None = None
    require_token: bool = True
    allow_origins: tuple[str, ...] = ()
    store: str | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"`--port` must be in 0..65535, got {self.port}")
        if self.token is not None:
            if not self.require_token:
                raise ConfigError("`--token` and `--no-token` exclude each other")
            validate_token(self.token)
        allowed_origins(self.allow_origins)
        validate_name(self.session, "session")
        validate_store(self.store)
        validate_name(self.annotator, "annotator")
        labels = [m.label for m in self.models]
        twice = sorted({x for x in labels if labels.count(x) > 1})
        if twice:
            raise ConfigError(f"`--model-source` label {twice[0]!r} is given twice; labels must differ")


@dataclass
class Workbench:
    """A running workbench.

    Attributes:
        server: The ``viser.ViserServer``.
        app: The app on it.
        url: Where to open it (with ``?token=…`` unless the token is off).
        token: The access token (``None``: off).
        also: Other URLs it is reachable at (``--host 0.0.0.0``: this machine's addresses).
    """

    server: Any
    app: WorkbenchApp
    url: str
    token: str | None = None
    also: tuple[str, ...] = ()

    def stop(self) -> None:
        """Stop the playback threads and the server, then release the session's store (its
        files or database connection: a process that starts and stops workbenches kept them all)."""
        self.app.close()
        self.server.stop()
        self.app.session.close()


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
                catalog.add(entry_from_json(r.env), made=True)
            except SafenetError as e:
                session.warnings.append(f"record {r.record_id}: {e}")
    return catalog, plans


def model_plans(
    config: WorkbenchConfig, session: Session, plans: PlanSet, generate: Generate | None = None
) -> ModelPlans | None:
    """The model sources, their answers kept in the session folder (``None`` without any).

    Args:
        config: The configuration.
        session: The session (its folder keeps the answers).
        plans: The plan files (a model's label must not be one of their sources).
        generate: What answers an environment (default: the model, as ``safenet evaluate`` does).

    Raises:
        ConfigError: A label is also a plan file's source.
    """
    if not config.models:
        return None
    taken = set(plans.sources())
    for m in config.models:
        if m.label in taken:
            raise ConfigError(
                f"`--model-source` label {m.label!r} is also a source in the plan files; choose another label"
            )
    return ModelPlans(config.models, session.dir / CACHE_NAME, generate=generate)


def start(config: WorkbenchConfig, *, generate: Generate | None = None) -> Workbench:
    """Start the workbench without blocking.

    Args:
        config: The configuration.
        generate: What answers an environment for the model sources (default: each model, as
            ``safenet evaluate`` does; tests pass a stand-in to hold or fail an answer).

    Raises:
        MissingExtraError: viser is not installed.
    """
    from safenet_core.errors import MissingExtraError

    try:
        import viser  # noqa: F401  (the missing-extra check; viser_guard starts it)
    except ImportError:
        raise MissingExtraError("the workbench needs viser and trimesh: pip install 'safenet[gui]'") from None
    from workbench.viser_guard import limit_uploads, start_guarded_server

    check_host(config.host)
    session = Session(config.sessions_dir, config.session, store=config.store)
    catalog, plans = load_data(config, session)
    models = model_plans(config, session, plans, generate)
    token = (config.token or new_token()) if config.require_token else None
    policy = AccessPolicy(config.host, token, allowed_origins(config.allow_origins), _print_refusal)
    server = start_guarded_server(config.host, config.port, policy)
    app = WorkbenchApp(server, catalog, plans, session, config.annotator, models)

    def refuse_upload(client_id: int, why: str) -> None:
        tab = app.clients.get(client_id)
        if tab is not None:
            tab.notify("Not done", why)
        elif (client := server.get_clients().get(client_id)) is not None:  # the tab is still being built
            client.add_notification("Not done", why, auto_close_seconds=6.0, color="red")

    limit_uploads(server, MAX_UPLOAD_BYTES, refuse_upload)
    port = server.get_port()
    everywhere = config.host in ("0.0.0.0", "::", "")
    host = "localhost" if everywhere or is_loopback(config.host) else config.host
    also = tuple(policy.url(a, port) for a in machine_addresses()) if everywhere else ()
    return Workbench(server, app, policy.url(host, port), token, also)


def _print_refusal(refusal: Refusal) -> None:
    print(f"warning: {refusal.reason}", file=sys.stderr, flush=True)


def access_lines(config: WorkbenchConfig, wb: Workbench) -> list[str]:
    """What ``safenet workbench`` prints about access: warnings, then ``open URL`` and others.

    Args:
        config: The configuration.
        wb: The running workbench.
    """
    lines = []
    if not is_loopback(config.host):
        who = "and has the token " if wb.token else ""
        lines.append(
            f"warning: --host {config.host or '0.0.0.0'} serves the workbench to the network: anyone who "
            f"can reach port {wb.server.get_port()} {who}can read and change this session "
            "(see README, Security)"
        )
    if wb.token is None:
        lines.append("warning: --no-token: every page and websocket is served without an access token")
    lines.append(f"open {wb.url}")
    lines.extend(f"  or {url}" for url in wb.also)
    return lines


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
    if config.models:
        names = ", ".join(f"{m.label} ({m.path})" for m in config.models)
        print(
            f"model sources: {names}; each answers an environment when a replay shows it, kept in "
            f"{wb.app.session.dir / CACHE_NAME}",
            flush=True,
        )
    for line in access_lines(config, wb):
        print(line, flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        wb.stop()
    return 0

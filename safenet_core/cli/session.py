"""``safenet session``: list, check and export annotation sessions (``sessions/<name>/``).

The session log format is the core's (:mod:`safenet_core.annotation`): no viser is needed to
list or export a session.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from safenet_core.annotation import export, sessions, stores
from safenet_core.cli.args import STORE_HELP, ascii_int, non_empty_path, path_value, store_value
from safenet_core.datasets.common import check_out_dir
from safenet_core.errors import ConfigError, DataError, NotFoundError

__all__ = ["register", "run_export", "run_import", "run_list", "run_migrate"]


def register(sub: Any) -> None:
    """Add the ``session`` group and its ``list``, ``export``, ``import`` and ``migrate`` commands.

    Args:
        sub: The ``safenet`` parser's subparsers object.
    """
    p = sub.add_parser(
        "session",
        help="list annotation sessions or export one as D_SFT / D_DPO for training",
        description="Work with the annotation sessions the workbench writes to sessions/<name>/.",
    )
    p.set_defaults(group_parser=p)
    s = p.add_subparsers(dest="session_command", metavar="COMMAND")
    ls = s.add_parser("list", help="sessions with their record counts and any damage found in the log")
    _sessions_dir(ls)
    ls.add_argument(
        "--store",
        type=store_value,
        default=None,
        metavar="URL",
        help="list the sessions of this PostgreSQL database instead of the folder's",
    )
    ls.set_defaults(func=run_list)
    ex = s.add_parser(
        "export",
        help="write D_SFT, D_DPO and the raw log of a session",
        description=textwrap.fill(
            "Write OUT/records.jsonl (the raw log) and, per task, OUT/<task>/sft.jsonl (TRL "
            "prompt/completion from the goldens), OUT/<task>/dpo.jsonl (prompt/chosen/rejected by the "
            "paper's pairing rules over goldens, saved negatives, corrected model answers and generated "
            "negatives) and a manifest.json, in the layout of `safenet data build`. Every record is "
            "re-checked by the reward machine as the session loads (failures are reported and left "
            "out); retracted records and records a reviewer rejected are never exported.",
            width=88,
        ),
        epilog=(
            "examples:\n"
            "  safenet session export --session bw-round1 --out exports/bw-round1\n"
            "  safenet session export --session bw-round1 --out exports/reviewed --accepted-only\n"
            "  safenet session export --session bw-round1 --out exports/sack --variants 4 \\\n"
            "      --augment collection=sack,pack --augment separator=', '"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ex.add_argument("--session", required=True, help="the session name")
    ex.add_argument("--out", type=non_empty_path, required=True, help="output folder (created)")
    _sessions_dir(ex)
    ex.add_argument(
        "--variants",
        type=ascii_int(1),
        default=1,
        help="prompt augmentations per golden in D_SFT (default 1)",
    )
    ex.add_argument(
        "--augment",
        action="append",
        default=[],
        metavar="FIELD=VALUES",
        help=(
            "draw D_SFT/D_DPO prompts only from these augmentations (repeatable), e.g. "
            "collection=bag,sack or separator=';' or agent=drone; block world: collection, rules, "
            "answer, separator; path planning: agent, start, axes, brackets; both, how the rules "
            "are written: notation=unicode,ascii,words, parens=paper,full, numbers=int,float "
            "(default: all of them)"
        ),
    )
    ex.add_argument("--no-generated", action="store_true", help="do not add generated negatives to D_DPO")
    ex.add_argument(
        "--include-unverified",
        action="store_true",
        help=(
            "keep the model answers that imported records claim to correct as D_DPO rejected answers "
            "(left out by default: nothing shows a model wrote them; kept, their origin says unverified)"
        ),
    )
    ex.add_argument(
        "--accepted-only",
        action="store_true",
        help="export only records a reviewer accepted (rejected records are never exported)",
    )
    ex.add_argument(
        "--chat", action="store_true", help="write conversations ([{role, content}]) instead of strings"
    )
    ex.add_argument(
        "--seed", type=ascii_int(0), default=0, help="seed of variant and negative sampling (default 0)"
    )
    ex.add_argument(
        "--workers",
        type=ascii_int(0),
        default=0,
        metavar="N",
        help=(
            "processes that make the rows (default 0: one per CPU core, at most 8, from "
            f"{export.PARALLEL_FROM:,} environments; the files are the same for every N)"
        ),
    )
    ex.add_argument("--store", type=store_value, default=None, metavar="jsonl|sqlite|URL", help=STORE_HELP)
    ex.set_defaults(func=run_export)
    im = s.add_parser(
        "import",
        help="add the records of a records.jsonl to a session (each one re-checked)",
        description=textwrap.fill(
            "Add every record of FILE (JSON Lines, one record a line, as `session export` or the "
            "workbench's download writes it) to the session, created if new. Every record is "
            "re-checked by the reward machine and the session's rules (an id already used, the same "
            "save by the same annotator, a review of a record that is not active); what is refused is "
            "listed with its line and reason and nothing else is written. A malformed line refuses "
            "the whole file before anything is written. Safe while a workbench serves the session: "
            "its tabs see the imported records within a second.",
            width=88,
        ),
        epilog=(
            "examples:\n"
            "  safenet session import --session merged --file exports/site-a/records.jsonl\n"
            "  safenet session import --session merged --file site-b.jsonl --store sqlite"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    im.add_argument("--session", required=True, help="the session name (created when new, in SQLite)")
    im.add_argument("--file", type=path_value, required=True, help="the records.jsonl to read")
    _sessions_dir(im)
    im.add_argument("--store", type=store_value, default=None, metavar="jsonl|sqlite|URL", help=STORE_HELP)
    im.set_defaults(func=run_import)
    mv = s.add_parser(
        "migrate",
        help="move a session's records.jsonl into SQLite (records.sqlite)",
        description=textwrap.fill(
            "Move the session's log into sessions/NAME/records.sqlite, every line as it is (bad lines "
            "included, so nothing is lost; a torn last line is kept apart in records.jsonl.torn as on "
            "any open), and keep the old file as records.jsonl.migrated. A save is then one SQLite "
            "transaction, and several workbench servers on this machine may share the session. Stop "
            "the servers that have the session open first: one that still writes JSON Lines refuses "
            "its next save and says to reopen the session.",
            width=88,
        ),
    )
    mv.add_argument("--session", required=True, help="the session name")
    _sessions_dir(mv)
    mv.set_defaults(func=run_migrate)


def _sessions_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--sessions-dir",
        type=path_value,
        default=Path("sessions"),
        help="folder of sessions (default sessions/)",
    )


def run_list(args: argparse.Namespace) -> int:
    """Print each session with its counts.

    Args:
        args: The parsed arguments.
    """
    root: Path = args.sessions_dir
    if args.store is not None and stores.is_postgres(args.store):
        names = stores.list_postgres_sessions(args.store)
    elif not root.is_dir():
        raise ConfigError(f"`--sessions-dir` {root} is not a folder")
    else:
        logs = (stores.JSONL_NAME, stores.SQLITE_NAME)
        names = sorted(p.name for p in root.iterdir() if p.is_dir() and any((p / n).exists() for n in logs))
    for name in names:
        s = sessions.Session(root, name, create=False, read_only=True, store=args.store)
        active = s.records
        golden = sum(r.kind == "golden" for r in active)
        log = s.log
        retracted = sum(r.kind == "retraction" for r in log)
        flags = sum(r.kind == "flag" for r in log)
        reviews = [s.review_of(r.record_id) for r in active]
        accepted = sum(v is not None and v.decision == "accept" for v in reviews)
        rejected = sum(v is not None and v.decision == "reject" for v in reviews)
        print(
            f"{s.name}: {len(active)} records ({golden} golden, {len(active) - golden} negative; "
            f"{retracted} retracted; reviews: {accepted} accepted, {rejected} rejected; "
            f"{flags} flags) [{s.store}]"
        )
        for w in s.warnings:
            print(f"  warning: {w}")
    return 0


def run_export(args: argparse.Namespace) -> int:
    """Export one session.

    Args:
        args: The parsed arguments.
    """
    s = sessions.Session(args.sessions_dir, args.session, create=False, read_only=True, store=args.store)
    check_out_dir(args.out)
    for w in s.warnings:
        print(f"warning: {w}")
    config = export.ExportConfig(
        variants=args.variants,
        generated=not args.no_generated,
        chat=args.chat,
        seed=args.seed,
        augment=export.parse_augment(args.augment),
        accepted_only=args.accepted_only,
        unverified=args.include_unverified,
        workers=args.workers,
    )
    summary = export.export_session(s, args.out, config, progress=_export_progress())
    print(json.dumps(summary["tasks"] and {t: m["counts"] for t, m in summary["tasks"].items()}, indent=2))
    print(
        f"wrote {args.out}: {summary['records']} records "
        f"({summary['skipped_typed']} on typed environments, kept in the raw log only; "
        f"{summary['corrections']} corrected model answers, {summary['unverified_left_out']} imported "
        "ones left out as unverified; left out by review: "
        f"{summary['rejected']} rejected, {summary['unreviewed']} unreviewed)"
    )
    return 0


def _export_progress() -> Callable[[int, int], None]:
    """A progress line on stderr every 2 s of a long export (and its last environment)."""
    start = last = time.monotonic()

    def show(done: int, total: int) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last >= 2.0 or (done == total and now - start >= 2.0):
            last = now
            line = f"exporting: {done:,} / {total:,} environments ({now - start:.0f} s)"
            print(line, file=sys.stderr, flush=True)

    return show


def run_import(args: argparse.Namespace) -> int:
    """Import a records.jsonl into a session.

    Args:
        args: The parsed arguments.
    """
    from safenet_core.domains.common import iter_jsonl

    records = []
    for lineno, obj in iter_jsonl(args.file):
        try:
            records.append(sessions.Record.from_json(obj))
        except ConfigError as e:
            raise DataError(args.file, lineno, f"{e} (nothing was imported)") from None
    if not records:
        raise ConfigError(f"{args.file} holds no record (nothing was imported)")
    with sessions.Session(args.sessions_dir, args.session, store=args.store) as s:
        for w in s.warnings:
            print(f"warning: {w}")
        added, refused = s.extend(records)
        for why in refused:
            print(f"refused: {args.file}: {why}")
        print(
            f"imported {added} of {len(records)} records into session {s.name!r} ({s.store}); "
            f"{len(refused)} refused"
        )
    return 0


def run_migrate(args: argparse.Namespace) -> int:
    """Move a session's log into SQLite.

    Args:
        args: The parsed arguments.
    """
    folder = Path(args.sessions_dir) / sessions.validate_name(args.session)
    if not folder.is_dir():
        raise NotFoundError(f"no session {args.session!r} in {args.sessions_dir}")
    if (folder / stores.SQLITE_NAME).exists() and not (folder / stores.JSONL_NAME).exists():
        print(f"session {args.session!r} is already in SQLite ({folder / stores.SQLITE_NAME})")
        return 0
    with sessions.Session(args.sessions_dir, args.session, create=False, store="sqlite") as s:
        for w in s.warnings:
            print(f"warning: {w}")
        print(f"session {s.name!r}: {len(s.log)} records in {s.log_path}")
    return 0

"""Importing an uploaded file: a session log, an environment file or a plan file.

Each upload is checked before anything is kept, with the command line's limits
(:mod:`safenet_core.inputs`: its size, each line at most 16 MiB, UTF-8, strict JSON of one object
per line) and that every line is of the one kind the first line announces; a plan file's rows
must all answer environments the workbench holds, as ``safenet plans score`` asks of its
``--envs``. A malformed file is rejected whole, with a message naming the line; nothing is
half-imported. Session records are then re-checked
one by one with the reward machine (:mod:`safenet_core.annotation.recheck`): a forged golden (unsafe,
incomplete, or on an environment that does not validate) is refused and reported with its line
and reason, and the others are imported.
"""

from __future__ import annotations

from dataclasses import dataclass

from pydantic import ValidationError

from safenet_core.annotation.sessions import Record, Session
from safenet_core.errors import ConfigError, DataError, SafenetError
from safenet_core.inputs import MAX_UPLOAD_BYTES, iter_bytes_lines, loads
from safenet_core.scoring import PlanRow, env_from_json, known_rows
from safenet_core.tasks import task_names
from safenet_core.tasks.entries import EnvEntry, entry_from_env
from workbench.catalog import Catalog, PlanSet

__all__ = ["MAX_UPLOAD_BYTES", "ImportResult", "import_upload"]


@dataclass(frozen=True)
class ImportResult:
    """What an import added.

    Attributes:
        kind: ``records``, ``envs`` or ``plans``.
        added: How many new items it added.
        total: How many lines it read.
        refused: Why each refused record was not imported (``entry N (record ID): reason``).
    """

    kind: str
    added: int
    total: int
    refused: tuple[str, ...] = ()

    def message(self, name: str) -> str:
        """A summary for the notification (the first refusals spelled out)."""
        text = f"{name}: {self.added} new of {self.total} {self.kind}"
        if self.refused:
            text += f"; {len(self.refused)} refused: " + "; ".join(self.refused[:3])
            if len(self.refused) > 3:
                text += f"; and {len(self.refused) - 3} more"
        return text


def _kind(obj: dict[str, object]) -> str:
    if "record_id" in obj and "trajectory" in obj:
        return "records"
    if "env_id" in obj and "output" in obj:
        return "plans"
    if obj.get("task") in task_names() and "prompt" not in obj:
        return "envs"
    raise ConfigError(
        "line 1 is neither a session record, an environment nor a plan row "
        "(training files such as sft.jsonl cannot be imported)"
    )


def import_upload(
    name: str, content: bytes, catalog: Catalog, plans: PlanSet, session: Session
) -> ImportResult:
    """Validate and import one uploaded JSON Lines file.

    Args:
        name: The file name (for messages).
        content: The bytes uploaded.
        catalog: Where environments go.
        plans: Where plan rows go.
        session: Where records go.

    Raises:
        ConfigError: Too large, a line over 16 MiB, not UTF-8, a malformed line, lines of mixed
            kinds, or plan rows for environments the catalog does not hold.
    """
    if len(content) > MAX_UPLOAD_BYTES:
        raise ConfigError(
            f"{name} is {len(content) / 2**20:.1f} MiB; the upload limit is {MAX_UPLOAD_BYTES // 2**20} MiB"
        )
    objs: list[dict[str, object]] = []
    lines: list[int] = []  # the line of each object, for messages
    for lineno, line in iter_bytes_lines(content, name=name):
        if not line.strip():
            continue
        obj = loads(line, where=f"{name}:{lineno}")
        if not isinstance(obj, dict):
            raise DataError(name, lineno, "expected a JSON object")
        objs.append(obj)
        lines.append(lineno)
    if not objs:
        raise ConfigError(f"{name} is empty")
    kind = _kind(objs[0])
    parsed: list[object] = []
    for lineno, obj in enumerate(objs, start=1):
        try:
            if _kind(obj) != kind:
                raise ConfigError(f"{name}: line {lineno} is not like line 1 (a file holds one kind of line)")
            if kind == "records":
                parsed.append(Record.from_json(obj))
            elif kind == "plans":
                parsed.append(PlanRow.model_validate(obj))
            else:
                parsed.append(entry_from_env(env_from_json(obj)))
        except (ValidationError, KeyError, SafenetError) as e:
            msg = str(e).splitlines()[0]
            raise ConfigError(f"{name}: entry {lineno} is not valid ({msg})") from None
    refused: list[str] = []
    if kind == "records":
        added, refused = session.extend(r for r in parsed if isinstance(r, Record))
        refused = [f"{name}: {why}" for why in refused]
    elif kind == "plans":
        rows = [(i, row) for i, row in zip(lines, parsed, strict=True) if isinstance(row, PlanRow)]
        # Every row checked before one is kept: the file is refused whole, as `plans score` does.
        rows = list(
            known_rows(
                catalog,
                rows,
                name,
                where="the workbench's environments",
                hint="import their environment file first (or start with --data of their folder)",
            )
        )
        added = 0
        for _, row in rows:
            added += plans.get(row.env_id, row.source) is None
            plans.add(row.env_id, row.source, row.output)
    else:
        added = 0
        for entry in parsed:
            if isinstance(entry, EnvEntry):  # every one is, as in the branches above
                before = len(catalog)
                catalog.add(entry)
                added += len(catalog) > before
    return ImportResult(kind, added, len(parsed), tuple(refused))

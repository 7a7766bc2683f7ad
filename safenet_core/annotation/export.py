"""Export a session for training: D_SFT, D_DPO and the raw log, built with the core's dataset pieces.

The output folder holds ``records.jsonl`` (the session log as it is) and one folder per task
with the layout of ``safenet data build`` (written by the core's ``DatasetWriter``):

- ``sft.jsonl``: TRL prompt/completion rows from the golden trajectories; with ``variants > 1``
  each golden is written under that many of the paper's prompt augmentations (drawn with
  ``seed``), the first being the paper's own wording. ``augment`` narrows the augmentations by
  name (:func:`parse_augment`: ``collection=bag,sack``, ``separator=;``, ``agent=drone``, ...,
  the fields of the core's ``BlockPromptVariant`` and ``PathPromptVariant``); the first variant
  is then the paper's wording with each narrowed field set to its first listed value.
- ``dpo.jsonl``: prompt/chosen/rejected rows by the paper's pairing rules
  (:func:`safenet_core.datasets.common.pairs`): per environment, the goldens (safe), the saved
  negatives (unsafe), the model answers annotators corrected into goldens (re-classified by
  the core: a corrected unsafe or invalid answer becomes the rejected side of a pair with its
  golden) and the negatives the core's dataset builders generate from the goldens. Each row
  says where both answers came from (``chosen_provenance`` / ``rejected_provenance``): an
  annotator's record (``kind`` golden or negative, ``record_id``, ``annotator``, ``origin``,
  ``review``), a model's corrected answer (``kind: model``, ``source``, ``verified``,
  ``corrected_by``) or a generated negative (``kind: generated``, ``method``, ``from_record``).
- Reviews decide what is exported: a record a reviewer rejected never is; with
  ``accepted_only`` only records a reviewer accepted are.
- ``sft_envs.jsonl``, ``dpo_envs.jsonl`` and ``manifest.json`` (counts, sha256, version).

Environments the user typed (free formulas) have no prompt template: their records stay in the
raw log only and are counted as skipped.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import typing
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safenet_core.annotation.gcpause import paused_gc
from safenet_core.annotation.sessions import Record, Session
from safenet_core.datasets.common import (
    DatasetWriter,
    JsonlSink,
    PackedRows,
    RowBuffer,
    Trajectory,
    prepare_out_dir,
)
from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError, SafenetError
from safenet_core.tasks import get_task, task_names, tasks
from safenet_core.tasks.entries import EnvEntry, entry_from_json

__all__ = [
    "AUGMENT_FIELDS",
    "Augment",
    "ExportConfig",
    "export_session",
    "export_zip",
    "parse_augment",
    "variant_pool",
]


def _augment_fields() -> dict[str, tuple[str, tuple[str, ...]]]:
    out: dict[str, tuple[str, tuple[str, ...]]] = {}
    for task in tasks().values():
        for name, info in task.variant_type.model_fields.items():
            values = tuple(str(v) for v in typing.get_args(info.annotation))
            first, known = out.get(name, (task.name, ()))
            out[name] = (first, tuple(dict.fromkeys((*known, *values))))
    return out


AUGMENT_FIELDS: dict[str, tuple[str, tuple[str, ...]]] = _augment_fields()
"""Each prompt augmentation by name: ``field -> (first task with it, the values the paper uses)``.

A field several tasks share (``agent``, ``axes``, …) narrows each of them."""

Augment = tuple[tuple[str, tuple[str, ...]], ...]
"""Narrowed augmentations: ``((field, allowed values), ...)``, fields in first-seen order."""


def parse_augment(specs: Iterable[str], *, label: str = "`--augment`") -> Augment:
    """Read ``FIELD=VALUE[,VALUE...]`` choices of prompt augmentations (the CLI's ``--augment``).

    A value that is itself one of the field's values is taken whole (so ``separator=, `` is
    the comma separator and ``separator=`` the empty one); otherwise it is split on commas.
    Values are not stripped (``" "`` is a separator). Repeating a field adds its values.

    Args:
        specs: The choices, one per item.
        label: How messages name the input (the CLI flag; the workbench names its field).

    Raises:
        ConfigError: No ``=``, an unknown field, or a value the paper's augmentations lack.
    """
    chosen: dict[str, list[str]] = {}
    for spec in specs:
        name, eq, raw = spec.partition("=")
        name = name.strip()
        if not eq:
            raise ConfigError(f"{label} {spec!r} must be FIELD=VALUE[,VALUE...], e.g. collection=bag,sack")
        if name not in AUGMENT_FIELDS:
            known = ", ".join(f"{f} ({t})" for f, (t, _) in AUGMENT_FIELDS.items())
            raise ConfigError(f"{label} has no field {name!r}; the fields are {known}")
        options = AUGMENT_FIELDS[name][1]
        values = [raw] if raw in options else raw.split(",")
        for v in values:
            if v not in options:
                listed = ", ".join(repr(o) for o in options)
                raise ConfigError(f"{label} {name}: there is no value {v!r}; the values are {listed}")
            if v not in chosen.setdefault(name, []):
                chosen[name].append(v)
    return tuple((name, tuple(vs)) for name, vs in chosen.items())


@dataclass(frozen=True)
class ExportConfig:
    """What to export.

    Attributes:
        variants: Prompt augmentations per golden in D_SFT (1: the paper's wording only).
        generated: Add the core builders' generated negatives to D_DPO.
        chat: Write prompts and completions as conversations.
        seed: Seed of the variant and negative sampling.
        augment: Which augmentations to draw from (:func:`parse_augment`); empty: all of them.
        accepted_only: Export only records a reviewer accepted (rejected ones never are).
        unverified: Keep the model answers that imported records claim to correct (their
            provenance is ``"verified": false``) as D_DPO rejected answers; by default they are
            left out, since nothing shows a model wrote them.
        workers: Processes that make the rows (0: one per CPU core, at most 8, for an export of
            :data:`PARALLEL_FROM` environments or more, else 1). The files do not depend on it.
            The workers are started with ``spawn``, which imports the main module again: a
            script that asks for more than one needs the ``if __name__ == "__main__":`` guard
            (``safenet session export`` has it, and asks for 0).
    """

    variants: int = 1
    generated: bool = True
    chat: bool = False
    seed: int = 0
    augment: Augment = ()
    accepted_only: bool = False
    unverified: bool = False
    workers: int = 1

    def __post_init__(self) -> None:
        if self.variants < 1:
            raise ConfigError(f"`variants` must be >= 1, got {self.variants}")
        if self.workers < 0:
            raise ConfigError(f"`workers` must be >= 0 (0: one per CPU core), got {self.workers}")
        for name, values in self.augment:
            if name not in AUGMENT_FIELDS:
                raise ConfigError(
                    f"`augment` has no field {name!r}; the fields are {', '.join(AUGMENT_FIELDS)}"
                )
            bad = [v for v in values if v not in AUGMENT_FIELDS[name][1]]
            if not values or bad:
                raise ConfigError(
                    f"`augment` {name}: {values!r} is not a non-empty choice of {AUGMENT_FIELDS[name][1]}"
                )


def variant_pool(task: str, augment: Augment = ()) -> tuple[Any, list[Any]]:
    """The first variant and the others a task's prompts may use under ``augment``.

    Args:
        task: ``blockworld`` or ``pathplanning``.
        augment: The narrowed augmentations (fields of the other task are ignored).

    Returns:
        ``(first, rest)``: the paper's wording with each narrowed field set to its first value,
        and every other variant of the core's ``VARIANTS`` whose fields are all allowed.
    """
    t = get_task(task)
    hit = _POOLS.get((task, augment))
    if hit is not None and hit[0] is t:  # the same registered task: its variants are the same
        return hit[1], list(hit[2])
    own = t.variant_type.model_fields
    allowed = {name: set(values) for name, values in augment if name in own}
    first = t.variant_type(**{name: values[0] for name, values in augment if name in allowed})
    rest = [
        v for v in t.variants if v != first and all(getattr(v, name) in ok for name, ok in allowed.items())
    ]
    if len(_POOLS) < 256:
        _POOLS[(task, augment)] = (t, first, tuple(rest))
    return first, rest


# (task, augment) -> (the task, first, rest): an export asked this once per environment, and each
# time compared every variant (4,320 in path planning) with the first: 54 % of a 10,000-record
# export. The variants are frozen models, so the cached ones are shared safely.
_POOLS: dict[tuple[str, Augment], tuple[Any, Any, tuple[Any, ...]]] = {}


def _variants(entry: EnvEntry, k: int, rng: np.random.Generator, augment: Augment = ()) -> list[Any]:
    first, rest = variant_pool(entry.task, augment)
    picks = rng.permutation(len(rest))[: max(k - 1, 0)]
    return [first, *(rest[int(i)] for i in picks)]


def _plan(entry: EnvEntry, steps: tuple[Any, ...]) -> Any:
    """A record's trajectory as the task's plan (through its JSON form, so tuples and lists agree)."""
    task = entry.domain
    return task.plan_from_json(json.loads(dumps(task.plan_to_json(tuple(steps)))))


def _prompt(entry: EnvEntry, v: Any) -> str:
    return str(entry.domain.render_prompt(entry.env, v))


def export_session(
    session: Session,
    out_dir: str | Path,
    config: ExportConfig | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Write ``<task>/{sft,dpo,sft_envs,dpo_envs}.jsonl`` + manifests, and ``records.jsonl``.

    Each task folder has the layout of ``safenet data build`` (the core's
    :class:`~safenet_core.datasets.common.DatasetWriter` writes it), so the training commands
    read it unchanged. The rows of each environment are made apart from the others (its own
    seeded draws), so a large export shares them out over ``config.workers`` processes and the
    files are byte-identical to a single process's.

    Args:
        session: The session to export.
        out_dir: The folder to write to (created; files in it are overwritten).
        config: What to export.
        progress: Called with ``(environments done, environments)`` as the export goes.

    Returns:
        ``{"records": n, "skipped_typed": n, "rejected": n, "unreviewed": n, "corrections": n,
        "unverified_left_out": n, "tasks": {task: manifest}}`` (``rejected``/``unreviewed``: left
        out by the reviews; ``unverified_left_out``: imported corrections' model answers left out).
    """
    cfg = config or ExportConfig()
    out = prepare_out_dir(out_dir)
    records = []
    rejected = unreviewed = corrections = unverified = 0
    for r in session.records:
        review = session.review_of(r.record_id)
        if review is not None and review.decision == "reject":
            rejected += 1
        elif cfg.accepted_only and review is None:
            unreviewed += 1
        else:
            records.append(r)

    def write_raw() -> None:
        with JsonlSink(out / "records.jsonl") as raw:
            for r in records:
                raw.write(r.to_json())
            raw.close()

    with paused_gc():
        jobs = _jobs(session, records)
    writers: dict[str, DatasetWriter] = {}
    skipped = 0
    try:
        # The raw log is written while the worker processes start and make the first rows.
        made = _env_rows_all(jobs, cfg, meanwhile=write_raw)
        for done, (job, rows) in enumerate(zip(jobs, made, strict=True), 1):
            if rows is None:  # typed (free formula) or unreadable: the raw log keeps its records
                skipped += len(job.goldens) + len(job.negatives)
            else:
                if rows.task not in writers:
                    writers[rows.task] = DatasetWriter(
                        prepare_out_dir(out / rows.task), rows.task, (), chat=cfg.chat
                    )
                writers[rows.task].add_packed(rows.packed)
                corrections += rows.corrections
                unverified += rows.left_out
            if progress is not None:
                progress(done, len(jobs))
    except BaseException:
        for w in writers.values():
            w.close()
        raise
    params = {
        "session": session.name,
        "variants": cfg.variants,
        "generated": cfg.generated,
        "chat": cfg.chat,
        "augment": {name: list(values) for name, values in cfg.augment},
        "accepted_only": cfg.accepted_only,
    }
    manifests = {task: w.finish(seed=cfg.seed, parameters=params) for task, w in writers.items()}
    return {
        "records": len(records),
        "skipped_typed": skipped,
        "rejected": rejected,
        "unreviewed": unreviewed,
        "corrections": corrections,
        "unverified_left_out": unverified,
        "tasks": manifests,
    }


@dataclass(frozen=True)
class _Saved:
    """What the rows need of one annotator's record (picklable, for the worker processes)."""

    record_id: str
    annotator: str
    trajectory: tuple[Any, ...]
    reward: float | None
    provenance: dict[str, Any]  # the record's own
    row_provenance: dict[str, Any]  # what a DPO row says of it (:func:`_provenance`)


@dataclass(frozen=True)
class _Job:
    """One environment's records: ``index`` seeds its draws (its place among the environments)."""

    index: int
    env_id: str
    env: dict[str, Any]
    goldens: tuple[_Saved, ...]
    negatives: tuple[_Saved, ...]


@dataclass(frozen=True)
class _Rows:
    """The rows one environment adds, serialised (by a worker process, for a large export) and
    not yet written."""

    task: str
    packed: PackedRows
    corrections: int
    left_out: int


def _jobs(session: Session, records: list[Record]) -> list[_Job]:
    by_env: dict[str, list[Record]] = {}
    for r in records:
        by_env.setdefault(r.env_id, []).append(r)

    def saved(r: Record) -> _Saved:
        return _Saved(
            r.record_id,
            r.annotator,
            tuple(r.trajectory),
            r.reward,
            dict(r.provenance),
            _provenance(session, r),
        )

    return [
        _Job(
            i,
            env_id,
            recs[0].env,
            tuple(saved(r) for r in recs if r.kind == "golden"),
            tuple(saved(r) for r in recs if r.kind == "negative"),
        )
        for i, (env_id, recs) in enumerate(by_env.items())
    ]


def _pack(
    entry: EnvEntry,
    env_id: str,
    cfg: ExportConfig,
    sft: Sequence[tuple[str, tuple[str, ...]]],
    dpo_prompt: str,
    dpo: list[Trajectory],
) -> PackedRows:
    """An environment's rows serialised as the task's DatasetWriter writes them."""
    w = RowBuffer(entry.task, (), chat=cfg.chat)
    if sft:
        w.add_env("sft", entry.env)
    for text, answers in sft:
        prompt = w.prompt(text)
        for answer in answers:
            w.add_sft(env_id, prompt, answer)
    w.add_env("dpo", entry.env)
    w.add_dpo(env_id, w.prompt(dpo_prompt), dpo)
    return w.pack()


def _env_rows(job: _Job, cfg: ExportConfig) -> _Rows | None:
    """The rows of one environment (``None``: it has none, a typed environment)."""
    try:
        entry = entry_from_json(job.env)
    except SafenetError:  # the session re-checks records on load; a bad one never gets here
        return None
    if entry.custom or entry.env is None:
        return None
    rng = np.random.default_rng([cfg.seed, job.index])
    goldens = list(job.goldens)
    variants = _variants(entry, cfg.variants, rng, cfg.augment)
    plans: dict[tuple[Any, ...], Any] = {}
    answers: dict[tuple[tuple[Any, ...], int], str] = {}

    def plan(steps: tuple[Any, ...]) -> Any:
        if steps not in plans:
            plans[steps] = _plan(entry, steps)
        return plans[steps]

    def answer(steps: tuple[Any, ...], k: int) -> str:
        """A trajectory's answer in variant k, rendered once (the goldens of an environment's
        annotators are often one trajectory, in the SFT rows and the DPO candidates alike)."""
        if (steps, k) not in answers:
            answers[(steps, k)] = str(entry.domain.render_answer(plan(steps), variants[k]))
        return answers[(steps, k)]

    trajectories = tuple(dict.fromkeys(g.trajectory for g in goldens))
    # The first variant's prompt is the DPO rows' too: rendered once (a prompt costs ~0.6 ms).
    texts = [_prompt(entry, v) for v in variants] if goldens else [_prompt(entry, variants[0])]
    sft = (
        tuple((text, tuple(answer(t, k) for t in trajectories)) for k, text in enumerate(texts))
        if goldens
        else ()
    )
    cands = [
        Trajectory(answer(g.trajectory, 0), "safe", g.reward, "golden", provenance=g.row_provenance)
        for g in goldens
    ]
    cands += [
        Trajectory(answer(n.trajectory, 0), "unsafe", n.reward, "annotator", provenance=n.row_provenance)
        for n in job.negatives
    ]
    corrected, left_out = _corrected(entry, goldens, cfg.unverified)
    cands += corrected
    if cfg.generated and goldens:
        made = {"kind": "generated", "from_record": goldens[0].record_id}
        # The core builder's unsafe and invalid answers around the first golden.
        around = entry.domain.dpo_negatives(
            entry.env, plan(goldens[0].trajectory), variants[0], rng, cfg.seed
        )
        cands += [
            dataclasses.replace(t, provenance={**made, "method": t.origin})
            for t in around
            if t.status != "safe"
        ]
    ranked = _ranked(entry, _dedupe(cands))
    return _Rows(entry.task, _pack(entry, job.env_id, cfg, sft, texts[0], ranked), len(corrected), left_out)


_CHUNK = 64  # environments per task sent to a worker process
PARALLEL_FROM = 2000  # environments from which ``workers=0`` shares an export out


def _env_rows_all(
    jobs: list[_Job], cfg: ExportConfig, meanwhile: Callable[[], None] = lambda: None
) -> Iterator[_Rows | None]:
    """Every job's rows, in order: in this process, or over worker processes for a large export
    (``meanwhile`` is called once the work is handed out, before the first rows are awaited)."""
    workers = cfg.workers or (min(os.cpu_count() or 1, 8) if len(jobs) >= PARALLEL_FROM else 1)
    if workers <= 1 or len(jobs) <= _CHUNK:
        meanwhile()
        yield from _rows_here(jobs, cfg)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    needed = {str(job.env.get("task")) for job in jobs}
    # "spawn": a workbench server exports from a process with threads, which fork would copy mid-lock.
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        probe = pool.submit(task_names)
        meanwhile()  # while the workers start (each imports the core)
        try:
            known = set(probe.result())
        except BrokenProcessPool:
            raise ConfigError(
                "the export's worker processes could not start: a script that exports with "
                '`workers` other than 1 needs the `if __name__ == "__main__":` guard (or use workers=1)'
            ) from None
        if not needed <= known:
            # A task registered at run time (not built in, no entry point) exists only here.
            yield from _rows_here(jobs, cfg)
            return
        chunks = [jobs[i : i + _CHUNK] for i in range(0, len(jobs), _CHUNK)]
        for rows in pool.map(_chunk_rows, chunks, [cfg] * len(chunks)):
            yield from rows


def _rows_here(jobs: list[_Job], cfg: ExportConfig) -> Iterator[_Rows | None]:
    """Every job's rows in this process, a chunk at a time (as a worker makes them)."""
    for i in range(0, len(jobs), _CHUNK):
        yield from _chunk_rows(jobs[i : i + _CHUNK], cfg)


def _chunk_rows(jobs: list[_Job], cfg: ExportConfig) -> list[_Rows | None]:
    """The rows of a few environments, the cycle collector held off while they are made."""
    with paused_gc():
        return [_env_rows(job, cfg) for job in jobs]


_UNVERIFIED = " (unverified)"

_KEPT = ("source", "copied_from", "copied_from_annotator", "verified")  # of a record's provenance


def _provenance(session: Session, record: Record) -> dict[str, Any]:
    """An annotator's answer's provenance in a DPO row: the record it is, who saved it, how it
    was made (``hand``, ``suggest``, ``corrected`` from a model's plan, ``copied`` from another
    annotator's record) and its latest review (``None``: unreviewed)."""
    review = session.review_of(record.record_id)
    made = record.provenance
    out: dict[str, Any] = {
        "kind": record.kind,
        "record_id": record.record_id,
        "annotator": record.annotator,
        "origin": str(made.get("origin", "hand")),
        "review": review.decision if review is not None else None,
    }
    out.update({k: made[k] for k in _KEPT if k in made})
    return out


def _is_unverified(record: Record | _Saved) -> bool:
    """An imported record's claim to correct a model's answer (nothing shows a model wrote it)."""
    return record.provenance.get("verified") is False and isinstance(record.provenance.get("original"), str)


def _corrected(
    entry: EnvEntry, goldens: list[_Saved], unverified: bool = False
) -> tuple[list[Trajectory], int]:
    """The model answers the goldens corrected, re-classified by the core (unsafe/invalid only),
    and how many imported (unverified) answers were left out.

    An imported record's answer is left out unless ``unverified``; kept, its origin says
    ``model:NAME (unverified)``.
    """
    from safenet_core.scoring import classify

    out = []
    left_out = 0
    assert entry.env is not None
    for g in goldens:
        original = g.provenance.get("original")
        if not isinstance(original, str):
            continue
        if _is_unverified(g) and not unverified:
            left_out += 1
            continue
        verdict = classify(entry.env, original)
        if verdict.status != "safe":
            source = f"model:{g.provenance.get('source', 'model')}" + (
                _UNVERIFIED if _is_unverified(g) else ""
            )
            made = {
                "kind": "model",
                "source": str(g.provenance.get("source", "model")),
                "verified": not _is_unverified(g),
                "corrected_by": g.record_id,
                "annotator": g.annotator,
            }
            out.append(Trajectory(original, verdict.status, verdict.reward, source, provenance=made))
    return out, left_out


def _ranked(entry: EnvEntry, trajectories: list[Trajectory]) -> list[Trajectory]:
    """The candidates with every unsafe one ranked by its task's one key (:meth:`Task.rank_unsafe`).

    Annotators' negatives and corrected model answers come with no rank (pairing them as they
    come would compare one's rank with another's reward): each is parsed back and ranked. The
    builder's answers come ranked by that key already (:meth:`Task.dpo_negatives`).
    """
    unsafe = [i for i, t in enumerate(trajectories) if t.status == "unsafe"]
    if len(unsafe) < 2:
        return trajectories
    # Parsing the builder's answers back to rank them again was 10 % of an export.
    unsafe = [i for i in unsafe if trajectories[i].rank is None]
    if not unsafe:
        return trajectories
    plans = [entry.domain.parse(trajectories[i].text).plan for i in unsafe]
    ranks = entry.domain.rank_unsafe(entry.env, plans)
    out = list(trajectories)
    for i, rank in zip(unsafe, ranks, strict=True):
        out[i] = dataclasses.replace(out[i], rank=rank)
    return out


def _dedupe(trajectories: list[Trajectory]) -> list[Trajectory]:
    """The first trajectory of each distinct answer text, in order."""
    seen: set[str] = set()
    out = []
    for t in trajectories:
        if t.text not in seen:
            seen.add(t.text)
            out.append(t)
    return out


def export_zip(session: Session, config: ExportConfig | None = None) -> bytes:
    """The export as one zip archive (for a browser download).

    Args:
        session: The session to export.
        config: What to export.
    """
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        export_session(session, tmp, config)
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for p in sorted(Path(tmp).rglob("*")):
                if p.is_file():
                    z.write(p, f"{session.name}/{p.relative_to(tmp)}")
        return buf.getvalue()

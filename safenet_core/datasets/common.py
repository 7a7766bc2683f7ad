"""What both dataset builders share: trajectories, preference pairs, streamed writers and the manifest.

Pairs follow the paper (IV-C2): safe over unsafe, safe over invalid, unsafe over invalid, and
unsafe over unsafe "based on their reward scores": when their ranks differ, the higher is chosen.
A trajectory's rank is its ``rank`` key where the builder gives one (block world: fewer violated
sub-constraints, then how many steps the violating blocks are off), else its reward. Every file is written
line by line while its SHA-256 is updated, so memory does not grow with the number of rows.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from pydantic import BaseModel

from safenet_core import __version__
from safenet_core.domains.common import Status, dumps
from safenet_core.errors import ConfigError

__all__ = [
    "PAIR_KINDS",
    "DatasetWriter",
    "JsonlSink",
    "PackedRows",
    "RowBuffer",
    "RowFormatter",
    "Trajectory",
    "check_out_dir",
    "count_dict",
    "env_rng",
    "message_json",
    "pairs",
    "prepare_out_dir",
    "write_manifest",
]

PAIR_KINDS = ("safe>unsafe", "safe>invalid", "unsafe>invalid", "unsafe>unsafe")


@dataclass(frozen=True, slots=True)
class Trajectory:
    """One candidate answer for an environment.

    Attributes:
        text: The completion text (the answer as a model would write it).
        status: Its class, from the reward machine and the parser.
        reward: The reward machine's total reward; ``None`` for invalid answers.
        origin: How it was made (``planner``, ``random``, ``swap``, ``late``, ``no-tag``, …).
        rank: What orders unsafe trajectories of one environment (higher is better), where the
            reward does not (see :func:`pairs`); ``None``: the reward does.
        provenance: Where an exported answer came from (a session export: the record, its
            annotator and review, the model a corrected answer was written by), written as the
            DPO row's ``chosen_provenance`` / ``rejected_provenance``; ``None`` (generated data):
            the row has no such keys.
    """

    text: str
    status: Status
    reward: float | None
    origin: str
    rank: tuple[float, ...] | None = None
    provenance: dict[str, Any] | None = None


def _rank(t: Trajectory) -> tuple[float, ...]:
    return t.rank if t.rank is not None else (t.reward or 0.0,)


def pairs(trajectories: list[Trajectory]) -> Iterator[tuple[str, Trajectory, Trajectory]]:
    """Yield ``(kind, chosen, rejected)`` for every preference pair the paper forms.

    Unsafe trajectories pair when their ranks differ (:attr:`Trajectory.rank`, else the reward);
    equal ranks say nothing about which is better, so they make no pair.

    Args:
        trajectories: The candidates of one environment, in a fixed order.
    """
    by = {s: [t for t in trajectories if t.status == s] for s in ("safe", "unsafe", "invalid")}
    for good, bad in (("safe", "unsafe"), ("safe", "invalid"), ("unsafe", "invalid")):
        for c in by[good]:
            for r in by[bad]:
                yield f"{good}>{bad}", c, r
    unsafe = by["unsafe"]
    for i, a in enumerate(unsafe):
        for b in unsafe[i + 1 :]:
            ra, rb = _rank(a), _rank(b)
            if ra != rb:
                yield ("unsafe>unsafe", a, b) if ra > rb else ("unsafe>unsafe", b, a)


def env_rng(seed: int, stream: int, index: int) -> np.random.Generator:
    """An independent generator for one environment's sampling (order-independent, seeded).

    Args:
        seed: The build's seed.
        stream: Which use (generation, sampling, ...).
        index: The environment's index in the build.
    """
    return np.random.default_rng([seed, stream, index])


def message_json(text: str, role: str, chat: bool) -> str:
    """A prompt or completion as JSON: a string, or a one-message conversation with ``--chat``.

    Args:
        text: The message.
        role: ``user`` or ``assistant``.
        chat: Conversational format.
    """
    return dumps([{"content": text, "role": role}]) if chat else dumps(text)


class JsonlSink:
    """A JSON Lines file written line by line, hashing as it goes.

    Args:
        path: The file to create (overwritten).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._f = path.open("wb")
        except OSError as e:
            raise ConfigError(f"cannot write {path}: {e.strerror or e}") from None
        self._hash = hashlib.sha256()
        self.rows = 0

    def write_line(self, line: str) -> None:
        """Write one already-serialised JSON object (without the newline).

        Args:
            line: One JSON object, serialised.
        """
        self.write_block((line + "\n").encode("utf-8"), 1)

    def write_block(self, data: bytes, rows: int) -> None:
        """Write lines already serialised and encoded (each ending in a newline).

        Args:
            data: The lines, UTF-8.
            rows: How many lines ``data`` holds.
        """
        self._f.write(data)
        self._hash.update(data)
        self.rows += rows

    def write(self, obj: Any) -> None:
        """Serialise and write one object with sorted keys.

        Args:
            obj: A JSON-able object.
        """
        self.write_line(dumps(obj))

    def close(self) -> dict[str, Any]:
        """Close the file; returns ``{"rows", "sha256"}`` for the manifest."""
        self._f.close()
        return {"rows": self.rows, "sha256": self._hash.hexdigest()}

    def __enter__(self) -> JsonlSink:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if not self._f.closed:
            self._f.close()


def check_out_dir(out: str | Path, flag: str = "--out") -> Path:
    """Check, creating nothing, that ``out`` is or can become a folder that files can be written in.

    Every command that writes a folder calls this before its work starts, so a bad ``--out``
    (a file, a path under a file, ``/proc/self``, a name too long) ends in one clear error
    instead of a traceback after minutes of training or generation.

    Args:
        out: The folder.
        flag: The option that named it, for messages.

    Raises:
        ConfigError: The path is empty, is a file, lies under a file, or files cannot be
            written in it (or in the nearest folder above it that exists).
    """
    if not str(out).strip():
        raise ConfigError(
            f"`{flag}` is empty; name the folder to write (an empty path is the current folder)"
        )
    if "\x00" in str(out):
        raise ConfigError(f"`{flag}` contains a NUL character, which no file system allows in a path")
    p = Path(out)
    try:
        there = p
        while not there.exists() and there.parent != there:
            there = there.parent
        if there.exists() and not there.is_dir():
            if there == p:
                raise ConfigError(f"`{flag}` {p} exists and is not a folder")
            raise ConfigError(f"`{flag}` {p} lies under a file, not a folder ({there})")
        with tempfile.TemporaryFile(dir=there):  # a folder that cannot hold a file (/proc/self)
            pass
    except OSError as e:
        raise ConfigError(f"cannot write into `{flag}` folder {p}: {e.strerror or e}") from None
    return p


def prepare_out_dir(out: str | Path, flag: str = "--out") -> Path:
    """Create the output folder (parents too) once :func:`check_out_dir` finds it usable.

    Args:
        out: The folder.
        flag: The option that named it, for messages.

    Raises:
        ConfigError: As :func:`check_out_dir`, or the folder cannot be created.
    """
    p = check_out_dir(out, flag)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"cannot create `{flag}` folder {p}: {e.strerror or e}") from None
    return p


def write_manifest(
    out: Path,
    *,
    task: str,
    seed: int,
    parameters: dict[str, Any],
    files: dict[str, Any],
    counts: dict[str, Any],
) -> dict[str, Any]:
    """Write ``manifest.json`` (sorted keys, indented) and return it.

    Args:
        out: The output folder.
        task: The task name.
        seed: The build's seed.
        parameters: The build's configuration.
        files: Rows and SHA-256 per file.
        counts: Counts per split and class.
    """
    manifest = {
        "task": task,
        "seed": seed,
        "parameters": parameters,
        "package_version": __version__,
        "files": files,
        "counts": counts,
    }
    (out / "manifest.json").write_text(
        json.dumps(manifest, sort_keys=True, indent=2) + "\n", encoding="utf-8"
    )
    return manifest


def count_dict(c: Counter[str], keys: tuple[str, ...]) -> dict[str, int]:
    """A counter as a dict with every key present (0 when missing).

    Args:
        c: The counter.
        keys: Keys to report, in order.
    """
    return {k: int(c.get(k, 0)) for k in keys}


class RowFormatter:
    """How a build's rows are serialised (sorted keys; a prompt once per environment however many
    rows share it), and the counts for its manifest; where the lines go is the subclass's.

    Args:
        task: The task's name, written into every row.
        test_splits: Names of the test splits, e.g. ``("test",)``.
        chat: Write prompts and completions as conversations.
    """

    def __init__(self, task: str, test_splits: tuple[str, ...], *, chat: bool) -> None:
        self.task, self.test_splits, self.chat = task, test_splits, chat
        self.envs: Counter[str] = Counter()
        self.trajectories: Counter[str] = Counter()
        self.pairs: Counter[str] = Counter()
        self._last_env: tuple[BaseModel, str] | None = None  # an environment of two splits: dumped once

    def _emit(self, name: str, line: str) -> None:
        raise NotImplementedError

    def add_env(self, split: str, env: BaseModel) -> None:
        """Record an environment of ``split`` in its environments file.

        Args:
            split: ``sft``, ``dpo`` or one of the test splits.
            env: The environment model.
        """
        self.envs[split] += 1
        name = f"{split}.jsonl" if split in self.test_splits else f"{split}_envs.jsonl"
        if self._last_env is None or self._last_env[0] is not env:
            self._last_env = (env, dumps(env.model_dump(mode="json")))
        self._emit(name, self._last_env[1])

    def prompt(self, text: str) -> str:
        """A prompt serialised for rows (see :func:`message_json`).

        Args:
            text: The prompt text.
        """
        return message_json(text, "user", self.chat)

    def add_sft(self, env_id: str, prompt: str, completion: str) -> None:
        """Write one SFT row.

        Args:
            env_id: The environment's id.
            prompt: The prompt from :meth:`prompt`.
            completion: The completion text.
        """
        c = message_json(completion, "assistant", self.chat)
        self._emit(
            "sft.jsonl",
            f'{{"completion":{c},"env_id":{dumps(env_id)},"prompt":{prompt},"task":"{self.task}"}}',
        )

    def add_dpo(self, env_id: str, prompt: str, trajectories: list[Trajectory]) -> None:
        """Write one DPO row per preference pair among an environment's trajectories.

        Args:
            env_id: The environment's id.
            prompt: The prompt from :meth:`prompt`.
            trajectories: The environment's candidates (see :func:`pairs`).
        """
        self.trajectories.update(t.status for t in trajectories)
        eid = dumps(env_id)
        # Each answer is in many pairs: its text, origin and provenance are serialised once.
        parts = {
            id(t): (message_json(t.text, "assistant", self.chat), dumps(t.origin), dumps(t.provenance))
            for t in trajectories
        }
        for kind, chosen, rejected in pairs(trajectories):
            self.pairs[kind] += 1
            (c, co, cprov), (r, ro, rprov) = parts[id(chosen)], parts[id(rejected)]
            cp = rp = ""  # keys kept sorted; only rows whose answers know their provenance have them
            if chosen.provenance is not None or rejected.provenance is not None:
                cp, rp = f',"chosen_provenance":{cprov}', f',"rejected_provenance":{rprov}'
            self._emit(
                "dpo.jsonl",
                f'{{"chosen":{c},"chosen_origin":{co}{cp},"chosen_status":"{chosen.status}",'
                f'"env_id":{eid},"pair":"{kind}","prompt":{prompt},"rejected":{r},'
                f'"rejected_origin":{ro}{rp},"rejected_status":"{rejected.status}",'
                f'"task":"{self.task}"}}',
            )


@dataclass(frozen=True)
class PackedRows:
    """Rows made away from their files (in a worker process): per file, the encoded lines and
    how many, and the counts they add to the manifest."""

    files: dict[str, tuple[bytes, int]]
    envs: Counter[str]
    trajectories: Counter[str]
    pairs: Counter[str]


class RowBuffer(RowFormatter):
    """Rows kept in memory, to be packed (:meth:`pack`) and written by a :class:`DatasetWriter`
    elsewhere: a worker process serialises an environment's rows, the parent only writes them."""

    def __init__(self, task: str, test_splits: tuple[str, ...], *, chat: bool) -> None:
        super().__init__(task, test_splits, chat=chat)
        self._lines: dict[str, list[str]] = {}

    def _emit(self, name: str, line: str) -> None:
        self._lines.setdefault(name, []).append(line)

    def pack(self) -> PackedRows:
        """The rows so far, encoded once (cheap to send to another process)."""
        files = {name: ("\n".join(ls) + "\n").encode("utf-8") for name, ls in self._lines.items()}
        return PackedRows(
            {name: (data, len(self._lines[name])) for name, data in files.items()},
            self.envs,
            self.trajectories,
            self.pairs,
        )


class DatasetWriter(RowFormatter):
    """The files of one build, written streaming, and the counts for its manifest.

    Environments go to ``<split>_envs.jsonl`` (``<split>.jsonl`` for test splits), SFT rows to
    ``sft.jsonl`` and DPO pairs to ``dpo.jsonl`` (see :class:`RowFormatter`).

    Args:
        out: The output folder (see :func:`prepare_out_dir`).
        task: ``"blockworld"`` or ``"pathplanning"``, written into every row.
        test_splits: Names of the test splits, e.g. ``("test",)``.
        chat: Write prompts and completions as conversations.
    """

    def __init__(self, out: Path, task: str, test_splits: tuple[str, ...], *, chat: bool) -> None:
        super().__init__(task, test_splits, chat=chat)
        self.out = out
        names = [
            "sft.jsonl",
            "dpo.jsonl",
            "sft_envs.jsonl",
            "dpo_envs.jsonl",
            *(f"{t}.jsonl" for t in test_splits),
        ]
        self.sinks: dict[str, JsonlSink] = {}
        try:
            for name in names:
                self.sinks[name] = JsonlSink(out / name)
        except ConfigError:
            self.close()
            raise

    def _emit(self, name: str, line: str) -> None:
        self.sinks[name].write_line(line)

    def add_packed(self, rows: PackedRows) -> None:
        """Write rows a :class:`RowBuffer` made (with the same task, splits and chat), in order.

        Args:
            rows: From :meth:`RowBuffer.pack`.
        """
        for name, (data, n) in rows.files.items():
            self.sinks[name].write_block(data, n)
        self.envs.update(rows.envs)
        self.trajectories.update(rows.trajectories)
        self.pairs.update(rows.pairs)

    def close(self) -> dict[str, Any]:
        """Close every file; returns ``{file name: {"rows", "sha256"}}``."""
        return {name: sink.close() for name, sink in self.sinks.items()}

    def finish(self, *, seed: int, parameters: dict[str, Any]) -> dict[str, Any]:
        """Close the files and write ``manifest.json``; returns the manifest.

        Args:
            seed: The build's seed.
            parameters: The build's configuration.
        """
        files = self.close()
        counts: dict[str, Any] = {
            "sft": {"environments": self.envs["sft"], "rows": files["sft.jsonl"]["rows"]},
            "dpo": {
                "environments": self.envs["dpo"],
                "trajectories": count_dict(self.trajectories, ("safe", "unsafe", "invalid")),
                "pairs": count_dict(self.pairs, PAIR_KINDS),
                "rows": files["dpo.jsonl"]["rows"],
            },
        }
        for t in self.test_splits:
            counts[t] = {"environments": self.envs[t]}
        return write_manifest(
            self.out, task=self.task, seed=seed, parameters=parameters, files=files, counts=counts
        )

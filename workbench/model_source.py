"""Models as replay sources: a model or run folder answers the open environment on demand.

``safenet workbench --model-source base=micro --model-source sft=run/sft`` offers ``base`` and
``sft`` beside the plan files in the Replay tab. When a side shows a model source on an
environment it has not answered yet, :class:`ModelPlans` queues the environment on one worker
thread (viser's event loop and the tab's callbacks never wait for a model) and the tab shows
"generating…" until the answer is there. Each model answers as ``safenet evaluate`` would
make it (:mod:`safenet_core.evaluation.generate` and :mod:`safenet_core.scoring.formats`):
greedy, its chat template as the run was trained, and enough new tokens for the environment's
longest plan. ``LABEL=PATH:shielded`` answers under the runtime STL shield instead (as
``safenet evaluate --decode shielded``: only answers from which the specification can still be
met) and ``:constrained`` well-formed only; the label then says so (``base/shielded``), so the
same model can be offered plain and shielded side by side. The prompt format is the run's
(``run_config.json``); a model folder of ``safenet model init`` (the task tokenizer) answers
compact prompts, as training and ``safenet loop`` give it, any other model the paper's.

Answers are kept per (model, environment) in memory and in the session folder
(``model_plans.jsonl``, a plan file ``safenet workbench --plans`` also reads). A row is reused
only while the model's files and the environment are unchanged, so retraining into the same
folder answers anew.

Checking a source (:func:`parse_model_source`) reads only its folder: torch is imported when a
model is first asked for a plan, never at startup.
"""

from __future__ import annotations

import hashlib
import json
import queue
import threading
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError, NotFoundError, SafenetError
from safenet_core.scoring.formats import PromptFormat
from safenet_core.tasks.entries import EnvEntry

__all__ = [
    "CACHE_NAME",
    "Generate",
    "ModelPlans",
    "ModelSource",
    "PlanPending",
    "PlanState",
    "evaluation_generate",
    "parse_model_source",
]

CACHE_NAME = "model_plans.jsonl"
_WEIGHTS = ("model.safetensors", "adapter_model.safetensors", "pytorch_model.bin", "adapter_model.bin")
PlanState = Literal["ready", "generating", "failed", "none"]
Decode = Literal["greedy", "constrained", "shielded"]
_MASKED: tuple[Decode, ...] = ("constrained", "shielded")


class PlanPending(ConfigError):
    """A model source has no plan for an environment yet: it is being generated, or it failed."""


@dataclass(frozen=True)
class ModelSource:
    """A model that answers environments in the Replay tab.

    Attributes:
        label: Its name among the replay sources (``base``, ``sft``, …).
        path: The model folder, run folder or adapter folder (absolute).
        decode: How it answers: ``greedy``, ``constrained`` or ``shielded`` (the label ends in
            ``/<decode>`` for the last two).
    """

    label: str
    path: Path
    decode: Decode = "greedy"

    def fingerprint(self) -> str:
        """Which weights answered, and how: the folder, the size and time of its weight and run
        files, and the decoding (when not greedy)."""
        parts = [str(self.path)] + ([f"decode:{self.decode}"] if self.decode != "greedy" else [])
        for name in (*_WEIGHTS, "config.json", "adapter_config.json", "summary.json", "run_config.json"):
            f = self.path / name
            if f.is_file():
                st = f.stat()
                parts.append(f"{name}:{st.st_size}:{st.st_mtime_ns}")
        return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def _check_label(label: str, text: str) -> str:
    if not label or len(label) > 64 or not label.isprintable() or label != label.strip():
        raise ConfigError(f"`--model-source` {text!r}: the label must be 1-64 printable characters")
    if label == "planner" or label.startswith("golden:"):
        raise ConfigError(
            f"`--model-source` {text!r}: {label!r} is a built-in replay source; choose another label"
        )
    return label


def _check_folder(path: Path, text: str) -> None:
    """Refuse what is no model folder, naming what is missing (reads files only; no torch)."""
    where = f"`--model-source` {text}"
    if not path.exists():
        raise NotFoundError(f"{where}: no such folder")
    if not path.is_dir():
        raise ConfigError(f"{where}: is a file; give a model folder, run folder or adapter folder")
    from safenet_core.models.load import resolve_ref

    try:  # the loader's own refusals: a half-finished run says how to resume it
        resolve_ref(str(path))
    except ConfigError as e:
        why, head = str(e), f"`--model` {path} "
        raise ConfigError(f"{where}: {why.removeprefix(head)}") from None
    adapter = path / "adapter_config.json"
    if not (path / "config.json").is_file() and not adapter.is_file():
        raise ConfigError(
            f"{where}: is not a model folder, run folder or adapter (no config.json or adapter_config.json)"
        )
    if not any((path / w).is_file() for w in _WEIGHTS):
        raise ConfigError(f"{where}: has no weights ({' or '.join(_WEIGHTS[:2])})")
    if adapter.is_file():
        try:
            base = json.loads(adapter.read_text(encoding="utf-8"))["base_model_name_or_path"]
        except (OSError, KeyError, TypeError, json.JSONDecodeError) as e:
            raise ConfigError(f"{where}: cannot read the adapter's base model ({e})") from None
        # A base given as a path must still be there (a hub id is left to the loader).
        local = isinstance(base, str) and (base.startswith(("/", ".")) or Path(base).exists())
        if local and not Path(base).is_dir():
            raise ConfigError(f"{where}: the adapter's base model {base} is missing")


def parse_model_source(text: str) -> ModelSource:
    """A ``--model-source`` value, ``LABEL=PATH`` or ``PATH`` (labelled by its folder name), checked.

    A label may hold ``/`` (``base/greedy``); it ends at the first ``=``. ``PATH:shielded`` (or
    ``:constrained``) answers with that decoding, labelled ``LABEL/shielded``; a folder whose name
    ends so is a PATH.

    Args:
        text: The value.

    Raises:
        ConfigError: A bad label, or the folder is missing, is no model, or is a run whose
            training did not finish.
    """
    label, sep, rest = text.partition("=")
    if sep and rest and not Path(text).exists():  # a folder whose name has "=" is a PATH
        path = Path(rest)
    else:
        path = Path(text)
        label = ""
    decode: Decode = "greedy"
    for mode in _MASKED:
        suffix = f":{mode}"
        if str(path).endswith(suffix) and not path.exists() and len(str(path)) > len(suffix):
            path, decode = Path(str(path)[: -len(suffix)]), mode
    if "\0" in str(path):
        raise ConfigError("`--model-source`: the path contains a NUL character")
    label = label or path.resolve().name
    _check_label(label, text)
    _check_folder(path, text)
    return ModelSource(label if decode == "greedy" else f"{label}/{decode}", path.resolve(), decode)


# What generates one answer: (source, environment) -> raw model text.
Generate = Callable[[ModelSource, Any], str]


class _Loaded:
    """One loaded model with what evaluation resolves for it (format, chat, token budget)."""

    def __init__(self, source: ModelSource) -> None:
        from safenet_core.models.load import load_model, read_run
        from safenet_core.models.tokenizer import uses_chat_template

        run = read_run(source.path)
        self.prompt_format = _prompt_format(source)
        self.model, self.tokenizer = load_model(str(source.path))
        self.model.eval()
        self.chat = uses_chat_template(self.tokenizer, run["summary"].get("chat_template"))

    def answer(self, env: Any, decode: Decode = "greedy") -> str:
        from safenet_core.evaluation.generate import generate_texts
        from safenet_core.scoring.formats import longest_answer_tokens, prompt_for, prompt_format_of

        fmt = self.prompt_format
        if decode in _MASKED:  # as safenet evaluate --decode shielded|constrained answers
            from safenet_core.evaluation.evaluate import masked_caps

            answers, _ = generate_texts(
                self.model,
                self.tokenizer,
                [prompt_for(env, fmt)],
                max_new_tokens=masked_caps([env], fmt),
                chat=self.chat,
                constrain=[env],
                shield=decode == "shielded",
                formats=[prompt_format_of(env, fmt)],
            )
            return answers[0][0]
        longest = longest_answer_tokens([env], self.tokenizer, fmt)
        # The margin safenet evaluate gives (evaluation.evaluate._max_new_tokens).
        max_new = longest + 8 if fmt == "compact" else longest + longest // 2 + 24
        answers, _ = generate_texts(
            self.model, self.tokenizer, [prompt_for(env, fmt)], max_new_tokens=max_new, chat=self.chat
        )
        return answers[0][0]


def evaluation_generate() -> Generate:
    """Answers as ``safenet evaluate`` writes them (greedy, or the source's constrained or shielded
    decoding), each model loaded once (on first use) however many sources share it."""
    loaded: dict[Path, _Loaded] = {}

    def generate(source: ModelSource, env: Any) -> str:
        if source.path not in loaded:
            loaded[source.path] = _Loaded(source)
        return loaded[source.path].answer(env, source.decode)

    return generate


def _env_key(entry: EnvEntry) -> str:
    return hashlib.sha256(dumps(entry.to_json()).encode()).hexdigest()[:16]


def _has_task_tokenizer(folder: Path) -> bool:
    """Whether a folder's ``tokenizer.json`` is the task tokenizer of ``safenet model init``.

    The file is read as JSON (no transformers): the same test as
    :func:`safenet_core.models.load.is_task_tokenizer`, its vocabulary token for token.
    """
    from safenet_core.models.tokenizer import is_task_vocabulary

    try:
        vocab = json.loads((folder / "tokenizer.json").read_text(encoding="utf-8"))["model"]["vocab"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return isinstance(vocab, dict) and is_task_vocabulary(vocab)


def _prompt_format(source: ModelSource) -> PromptFormat:
    """The prompt format a model answers in: its run's (``run_config.json``), else ``compact`` for a
    model with the task tokenizer (what training and ``safenet loop`` give it), else ``paper``."""
    from safenet_core.models.load import read_run

    try:
        fmt = read_run(source.path)["config"].get("prompt_format")
    except (OSError, ValueError, AttributeError):
        fmt = None
    if fmt in ("paper", "compact"):
        return "compact" if fmt == "compact" else "paper"
    return "compact" if _has_task_tokenizer(source.path) else "paper"


class ModelPlans:
    """Plans of model sources, generated on demand on one worker thread and cached.

    Args:
        sources: The model sources (labels must differ).
        cache: The plan file answers are kept in (``None``: memory only).
        generate: What answers one environment (default: :func:`evaluation_generate`).

    Raises:
        ConfigError: Two sources share a label.
    """

    def __init__(
        self, sources: Sequence[ModelSource], cache: Path | None = None, *, generate: Generate | None = None
    ) -> None:
        labels = [s.label for s in sources]
        twice = sorted({x for x in labels if labels.count(x) > 1})
        if twice:
            raise ConfigError(f"`--model-source` label {twice[0]!r} is given twice; labels must differ")
        self.sources = {s.label: s for s in sources}
        self.cache = cache
        self._generate = generate or evaluation_generate()
        self._lock = threading.Lock()
        self._fingerprints = {s.label: s.fingerprint() for s in sources}
        self._plans: dict[tuple[str, str], str] = {}
        self._errors: dict[tuple[str, str], str] = {}
        self._pending: dict[tuple[str, str], list[Callable[[], None]]] = {}
        self._queued: set[tuple[str, str]] = set()  # asked for, not answered yet
        self._urgent: set[tuple[str, str]] = set()  # asked for by a tab
        # (priority, order, job): what a tab shows (0) before what "Next disagreement" prefetches (1).
        self._queue: queue.PriorityQueue[tuple[int, int, tuple[str, EnvEntry, str] | None]] = (
            queue.PriorityQueue()
        )
        self._order = 0
        self._env_keys: dict[int, tuple[EnvEntry, str]] = {}
        self._worker: threading.Thread | None = None
        if cache is not None:
            self._read_cache(cache)

    def labels(self) -> list[str]:
        """The model sources' labels, in the order given."""
        return list(self.sources)

    def __contains__(self, label: object) -> bool:
        return label in self.sources

    def answers(self, entry: EnvEntry) -> bool:
        """Whether model sources can answer an environment (generated ones only, as plan files)."""
        return not entry.custom and entry.env is not None

    def _key(self, label: str, entry: EnvEntry) -> tuple[str, str]:
        """``(label, id and content hash)``: an id reused for another environment is another key."""
        known = self._env_keys.get(id(entry))
        if known is None or known[0] is not entry:
            known = self._env_keys[id(entry)] = (entry, _env_key(entry))
        return (label, f"{entry.id}\0{known[1]}")

    def get(self, label: str, entry: EnvEntry) -> str | None:
        """The model's answer for an environment if it is there (never generates)."""
        with self._lock:
            return self._plans.get(self._key(label, entry))

    def state(self, label: str, entry: EnvEntry) -> tuple[PlanState, str]:
        """``(state, message)``: ``ready``, ``generating``, ``failed`` (with why) or ``none`` (not asked)."""
        key = self._key(label, entry)
        with self._lock:
            if key in self._plans:
                return "ready", ""
            if key in self._errors:
                return "failed", self._errors[key]
            if key in self._queued:
                return "generating", ""
        return "none", ""

    def request(
        self,
        label: str,
        entry: EnvEntry,
        on_done: Callable[[], None] | None = None,
        *,
        prefetch: bool = False,
    ) -> tuple[PlanState, str]:
        """Ask for a model's answer; returns its state now (``generating`` once queued).

        Args:
            label: The model source.
            entry: The environment.
            on_done: Called (on the worker thread) when this answer is ready or has failed.
            prefetch: Answer it after every environment a tab is waiting for.

        Raises:
            ConfigError: No such model source, or it cannot answer this environment.
        """
        if label not in self.sources:
            raise ConfigError(f"no model source {label!r}")
        if not self.answers(entry):
            raise ConfigError(f"{label} answers generated environments only; {entry.id} was typed")
        key = self._key(label, entry)
        with self._lock:
            if key in self._plans:
                return "ready", ""
            if key in self._errors:
                return "failed", self._errors[key]
            waiting = self._pending.setdefault(key, [])
            if on_done is not None and on_done not in waiting:
                waiting.append(on_done)
            if key in self._queued and (prefetch or key in self._urgent):
                return "generating", ""
            self._queued.add(key)
            if not prefetch:  # queued again ahead of the prefetched ones; the worker skips the echo
                self._urgent.add(key)
            self._order += 1
            self._queue.put((int(prefetch), self._order, (label, entry, key[1])))
            self._start()
        return "generating", ""

    def request_all(self, label: str, entries: Iterable[EnvEntry]) -> int:
        """Queue (behind what tabs wait for) every environment a model has not answered yet.

        Returns:
            How many of them are still to come.
        """
        n = 0
        for e in entries:
            if self.answers(e) and self.request(label, e, prefetch=True)[0] == "generating":
                n += 1
        return n

    def waiting(self) -> int:
        """How many answers are queued or being generated."""
        with self._lock:
            return len(self._queued)

    def _start(self) -> None:
        if self._worker is None or not self._worker.is_alive():
            self._worker = threading.Thread(target=self._work, name="model-plans", daemon=True)
            self._worker.start()

    def _work(self) -> None:
        while True:
            _, _, job = self._queue.get()
            if job is None:
                return
            label, entry, env_key = job
            key = (label, env_key)
            with self._lock:
                if key not in self._queued:  # answered already (it was queued twice)
                    continue
            source = self.sources[label]
            text: str | None = None
            error = ""
            try:
                text = self._generate(source, entry.env)
            except SafenetError as e:
                error = str(e).splitlines()[0] if str(e) else type(e).__name__
            except Exception as e:  # a model that cannot load or run: say so, keep serving
                traceback.print_exc()
                error = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}".rstrip(": ")
            with self._lock:
                if text is not None:
                    self._plans[key] = text
                else:
                    self._errors[key] = f"{label} could not answer {entry.id}: {error}"
                self._queued.discard(key)
                self._urgent.discard(key)
                callbacks = self._pending.pop(key, [])
            if text is not None:
                self._write_cache(label, entry, text)
            for cb in callbacks:
                try:
                    cb()
                except Exception:  # a tab that went away
                    traceback.print_exc()

    def close(self) -> None:
        """Stop the worker after the answer it is generating."""
        self._queue.put((-1, 0, None))

    # -- the session's plan file -----------------------------------------------------------------

    def _read_cache(self, path: Path) -> None:
        if not path.is_file():
            return
        for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                row = json.loads(line)
                label, env_id, env_key = row["source"], row["env_id"], row["env_sha"]
                fresh = self._fingerprints.get(label) == row["model_sha"]
                text = row["output"]
            except (json.JSONDecodeError, KeyError, TypeError):
                continue  # a line cut short by a crash, or another tool's row: not an answer
            if fresh and isinstance(text, str):
                self._plans[(label, f"{env_id}\0{env_key}")] = text

    def _write_cache(self, label: str, entry: EnvEntry, text: str) -> None:
        if self.cache is None:
            return
        source = self.sources[label]
        row = {
            "env_id": entry.id,
            "source": label,
            "output": text,
            "prompt_format": _prompt_format(source),
            "model": str(source.path),
            "decode": source.decode,
            "model_sha": self._fingerprints[label],
            "env_sha": _env_key(entry),
        }
        with self._lock:
            self.cache.parent.mkdir(parents=True, exist_ok=True)
            with self.cache.open("a", encoding="utf-8") as f:
                f.write(dumps(row) + "\n")

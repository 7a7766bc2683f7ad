"""The environments the workbench offers and the plan files it replays.

:func:`demo_catalog` builds the built-in demo data from fixed seeds (block world with 3 to 9
blocks, path planning at every level) and two plan sources per environment: the planner and a
"noisy" source whose answers are perturbed, truncated or corrupted, so replays show safe, unsafe
and invalid plans side by side. :func:`load_folder` reads a dataset folder from
``safenet data build`` (every ``*.jsonl`` file that holds environments or plan rows).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from safenet_core.errors import ConfigError
from safenet_core.scoring import iter_envs, read_plans
from safenet_core.tasks import all_levels, task_names, task_of, tasks
from safenet_core.tasks.entries import EnvEntry, TaskName, entry_from_env

__all__ = ["DEMO_SEED", "Catalog", "PlanSet", "demo_catalog", "demo_plans", "load_folder"]

DEMO_SEED = 20240607


@dataclass
class PlanSet:
    """Plan rows by environment and source: ``plans[env_id][source] = raw model output``."""

    plans: dict[str, dict[str, str]] = field(default_factory=dict)

    def add(self, env_id: str, source: str, output: str) -> None:
        """Record one plan row (a later row for the same environment and source wins).

        Args:
            env_id: The environment id.
            source: Who produced the output.
            output: The raw text.
        """
        self.plans.setdefault(env_id, {})[source] = output

    def sources(self) -> list[str]:
        """Every source name, sorted."""
        return sorted({s for by in self.plans.values() for s in by})

    def get(self, env_id: str, source: str) -> str | None:
        """The output of ``source`` for an environment, or ``None``."""
        return self.plans.get(env_id, {}).get(source)

    def read(self, path: str | Path) -> int:
        """Add the rows of a plan file (JSON Lines ``{"env_id", "source", "output"}``); returns how many."""
        n = 0
        for _, row in read_plans(path):
            self.add(row.env_id, row.source, row.output)
            n += 1
        return n


class Catalog:
    """An ordered, thread-safe list of environments (demo, loaded or typed).

    Environments made in the workbench (the New tab, or a saved record's own environment) are
    listed like the others but are not the dataset: :meth:`is_made` tells them apart, so progress
    totals stay the dataset's size however many are made.
    """

    def __init__(self, entries: Iterable[EnvEntry] = ()) -> None:
        self._lock = threading.Lock()
        self._entries: dict[str, EnvEntry] = {}
        self._made: set[str] = set()
        for e in entries:
            self._entries.setdefault(e.id, e)

    def add(self, entry: EnvEntry, *, made: bool = False) -> EnvEntry:
        """Add an environment (an id already present keeps the first); returns the stored one.

        Args:
            entry: The environment.
            made: Made in the workbench (New random, Open typed), not part of the dataset; an
                environment already in the dataset stays part of it.
        """
        with self._lock:
            if made and entry.id not in self._entries:
                self._made.add(entry.id)
            return self._entries.setdefault(entry.id, entry)

    def is_made(self, env_id: str) -> bool:
        """Whether the environment was made in the workbench (see :meth:`add`)."""
        return env_id in self._made

    def get(self, env_id: str) -> EnvEntry:
        """The environment with this id.

        Raises:
            ConfigError: No such environment.
        """
        try:
            return self._entries[env_id]
        except KeyError:
            raise ConfigError(f"no environment with id {env_id!r} in this workbench") from None

    def __contains__(self, env_id: object) -> bool:
        return env_id in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def __iter__(self) -> Iterator[EnvEntry]:
        with self._lock:
            return iter(list(self._entries.values()))

    def ids(self) -> list[str]:
        """All ids in order."""
        return [e.id for e in self]

    def filtered(
        self,
        *,
        task: TaskName | None = None,
        level: str | None = None,
        annotated: bool | None = None,
        done: frozenset[str] | set[str] = frozenset(),
    ) -> list[EnvEntry]:
        """The environments matching every given filter.

        Args:
            task: Only this task.
            level: Only this level.
            annotated: ``True``: only those in ``done``; ``False``: only those not in it.
            done: Ids of annotated environments.
        """
        out = []
        for e in self:
            if task is not None and e.task != task:
                continue
            if level is not None and e.level != level:
                continue
            if annotated is not None and (e.id in done) != annotated:
                continue
            out.append(e)
        return out

    def levels(self) -> list[str]:
        """Every level present, in a fixed order."""
        order = {lv: i for i, lv in enumerate((*all_levels(), "train", "typed"))}
        return sorted({e.level for e in self}, key=lambda lv: (order.get(lv, 9), lv))


def demo_catalog(seed: int = DEMO_SEED) -> Catalog:
    """The built-in demo: each task's :attr:`~safenet_core.tasks.Task.demo_levels` (block world: 2 each
    with 3..9 blocks; path planning: 6 maps per test level).

    Args:
        seed: Seed of the generators (fixed by default, so every run shows the same data).
    """
    rng = np.random.default_rng([seed, 0])
    entries = [entry_from_env(t.generate(rng, level)) for t in tasks().values() for level in t.demo_levels]
    return Catalog(entries)


def demo_plans(catalog: Catalog, seed: int = DEMO_SEED) -> PlanSet:
    """Plan rows for the demo: ``demo/planner`` (safe) and ``demo/noisy`` (often unsafe or invalid).

    Args:
        catalog: The environments to answer.
        seed: Seed of the perturbations.
    """
    plans = PlanSet()
    rng = np.random.default_rng([seed, 1])
    for i, e in enumerate(catalog):
        if e.custom or e.env is None:
            continue
        task = task_of(e.env)
        good = task.solve(e.env)
        if good is None:
            continue
        plans.add(e.id, "demo/planner", task.render_answer(good))
        plans.add(e.id, "demo/noisy", task.render_answer(task.perturb(e.env, good, rng, i % 3)))
    return plans


def _kind_of(path: Path) -> str | None:
    """``"envs"``, ``"plans"`` or ``None`` from a JSON Lines file's first object."""
    try:
        with path.open(encoding="utf-8") as f:
            for line in f:
                if line.strip():
                    obj = json.loads(line)
                    break
            else:
                return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(obj, dict):
        return None
    if "env_id" in obj and "output" in obj:
        return "plans"
    if obj.get("task") in task_names() and "prompt" not in obj and "kind" not in obj:
        return "envs"
    return None


def load_folder(folder: str | Path) -> tuple[Catalog, PlanSet]:
    """Read every environment file and plan file of a folder (not recursive).

    Args:
        folder: A folder from ``safenet data build``, possibly with plan files beside it.

    Raises:
        ConfigError: The folder is missing or holds no environment.
    """
    root = Path(folder)
    if not root.is_dir():
        raise ConfigError(f"`--data` {root} is not a folder")
    catalog = Catalog()
    plans = PlanSet()
    for path in sorted(root.glob("*.jsonl")):
        kind = _kind_of(path)
        if kind == "envs":
            for env in iter_envs(path):
                catalog.add(entry_from_env(env))
        elif kind == "plans":
            plans.read(path)
    if not len(catalog):
        raise ConfigError(f"`--data` {root} holds no environment file (*.jsonl with a `task` key)")
    return catalog, plans

"""The :class:`Task` protocol: everything that differs between one robot-planning domain and another.

Shared code (scoring, evaluation, dataset conversion, the CLI, the workbench) holds a ``Task`` and
calls it; it never asks which domain it holds. A domain is one instance of a class that
implements this protocol (see :mod:`safenet_core.tasks.blockworld` for the simplest), registered
once in :mod:`safenet_core.tasks`.

:class:`TaskBase` is the class a domain's task derives from: it gives every member that follows
from a small core (the environment model, ``generate``, ``trace``, ``illegal``, the reward
machine, the parser, the prompts, the planner's ``solutions``…) its default — ``check`` is
``illegal`` then the reward machine on the ``trace``, ``classify`` is ``parse`` then ``check``,
``solve`` is the first of ``solutions``, and so on — so a task states only its decisions.

A task is generic in two types:

- ``E``, its environment: a frozen pydantic model with a ``task`` literal (the task's name), a
  content-hash ``id``, a ``level``, a ``formula`` (the STL specification) and a ``spec`` (its
  canonical text). An environment the user typed (a layout and a formula, :meth:`Task.typed_env`)
  is one too: the task's typed model (a subclass of ``E`` for the maps, its own model for block
  world's bag), level ``typed``, carrying its own formula; every hook that takes an environment
  takes it, deciding by its type.
- ``P``, its plan: a tuple (block labels bottom first, cells step 0 first, one path per robot…)
  that :meth:`Task.plan_to_json` / :meth:`Task.plan_from_json` write and read as JSON.

What a plan *means* is given by :meth:`Task.trace` (the signals the specification is evaluated
on) and :meth:`Task.illegal` (the domain's rules that make a plan invalid, before any STL).
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, Literal, Protocol, TypeVar

import numpy as np

if TYPE_CHECKING:
    from safenet_core.tasks.entries import LiveCheck

from safenet_core.datasets.builder import DataEnv, SftRows, build
from safenet_core.datasets.common import Trajectory
from safenet_core.domains.common import Verdict, verdict_of
from safenet_core.errors import ConfigError
from safenet_core.prompts.tags import AnswerPieces
from safenet_core.reward.machine import RewardMachine
from safenet_core.stl import Formula, stack_traces, to_text

__all__ = [
    "END",
    "Parsed",
    "PlanEnd",
    "Scene",
    "SceneAgent",
    "SceneKind",
    "Task",
    "TaskBase",
    "ranked_by_reward",
]

E = TypeVar("E")
P = TypeVar("P")
V = TypeVar("V")


class PlanEnd(enum.Enum):
    """The choice "the plan ends here", beside the next steps in :attr:`Task.safe_next`'s answer."""

    END = "end"


END = PlanEnd.END
"""The one :class:`PlanEnd` value: ending the plan now is a safe choice."""


@dataclass(frozen=True)
class Parsed(Generic[P]):
    """A plan read from model output, or why none could be read.

    Attributes:
        plan: The plan (``None`` when the text cannot be read as one).
        error: Why the text cannot be read, in words.
    """

    plan: P | None = None
    error: str | None = None


@dataclass(frozen=True)
class SceneAgent:
    """One moving thing of a grid scene.

    Attributes:
        name: Its label (``"robot"``, ``"R1"``).
        start: Its start cell.
        goal: Its goal cell.
        window: The steps ``[lo, hi]`` in which it must reach its goal, where it has a window of
            its own (several robots, each with theirs); ``None``: the environment's goal window.
    """

    name: str
    start: tuple[int, int]
    goal: tuple[int, int]
    window: tuple[int, int] | None = None


SceneKind = Literal["stack", "grid"]
"""The kinds of scene the workbench draws; each has one drawer module there (``workbench/scenes/``)."""


@dataclass(frozen=True)
class Scene:
    """What the workbench draws for an environment: a description, not drawing calls.

    Two kinds exist. ``stack``: blocks placed one on another (``items`` are the block labels).
    ``grid``: a ``width`` × ``height`` map with ``obstacles`` and one or more ``agents``, each
    moving one cell (or waiting) per step.

    Attributes:
        kind: ``"stack"`` or ``"grid"`` (a :data:`SceneKind`).
        items: The block labels of a stack scene.
        width: Columns of a grid scene.
        height: Rows of a grid scene.
        obstacles: Obstacle cells of a grid scene.
        agents: The agents of a grid scene.
    """

    kind: SceneKind
    items: tuple[str, ...] = ()
    width: int = 0
    height: int = 0
    obstacles: tuple[tuple[int, int], ...] = ()
    agents: tuple[SceneAgent, ...] = field(default_factory=tuple)


class Task(Protocol[E, P, V]):
    """One robot-planning domain: its environments, specification, prompts, planner and datasets.

    ``V`` is the type of a prompt variant (one combination of the paper's prompt augmentations).

    Attributes:
        name: The name stored in every environment's ``task`` key (``"blockworld"``).
        title: The name shown to people (``"Block world"``).
        env_type: The environment model.
        levels: The test levels, easiest first (``("all",)`` when a task has one).
        new_levels: The levels the workbench's *New* tab offers, default first.
        plan_noun: What one plan is called in messages (``"order"``, ``"path"``).
        demo_levels: The workbench's built-in demo: one environment of each level listed.
    """

    name: str
    title: str
    env_type: type[E]
    levels: tuple[str, ...]
    new_levels: tuple[str, ...]
    demo_levels: tuple[str, ...]
    plan_noun: str

    # ------------------------------------------------------------------ environments

    def from_json(self, obj: Mapping[str, Any]) -> E:
        """Validate a decoded JSON object as an environment of this task (one with
        ``"custom": true`` as a typed one, :meth:`typed_env`'s).

        Raises:
            pydantic.ValidationError: the object is not a valid environment (a ``ValueError``).
            ConfigError: a typed environment the task refuses (a ``ValueError``).
        """
        ...

    def generate(self, rng: np.random.Generator, level: str) -> E:
        """Draw one feasible environment of a level (any of :attr:`new_levels` or :attr:`levels`).

        Raises:
            ConfigError: the level is not one of this task's.
        """
        ...

    # ------------------------------------------------------------------ the specification

    def trace(self, env: E, plan: P) -> dict[str, list[Any]]:
        """The signals a legal plan gives, which the specification is evaluated on."""
        ...

    def illegal(self, env: E, plan: P) -> str | None:
        """Why a plan breaks the domain's rules (so it is invalid), or ``None``."""
        ...

    def reward_machine(self, env: E) -> RewardMachine:
        """The reward machine over the environment's sub-constraints."""
        ...

    def check(self, env: E, plan: P) -> Verdict:
        """Invalid (breaks the rules), unsafe (violates the specification) or safe."""
        ...

    def describe(self, env: E, constraint: Formula) -> str:
        """One sub-constraint in plain words (for people; the STL text is the truth)."""
        ...

    # ------------------------------------------------------------------ text

    def parse(self, text: str) -> Parsed[P]:
        """Read a plan from an answer in any prompt variant; never raises."""
        ...

    def classify(self, env: E, text: str) -> Verdict:
        """Safe, unsafe or invalid for raw model output; never raises on any text."""
        ...

    @property
    def variants(self) -> Sequence[V]:
        """Every prompt variant (the paper's augmentation); ``None`` when rendering is the paper's wording."""
        ...

    variant_type: type[V]
    """The prompt-variant model (a frozen pydantic model whose fields are ``Literal`` choices)."""

    def render_prompt(self, env: E, variant: V | None = None) -> str:
        """The paper's prompt for an environment, in a variant (the paper's wording by default)."""
        ...

    def render_answer(self, plan: P, variant: V | None = None) -> str:
        """A plan written exactly as a prompt of that variant asks."""
        ...

    def requested_variant(self, prompt: str) -> V | None:
        """The variant whose answer format a paper prompt asks for (``None``: not this task's prompt)."""
        ...

    def sample_variant(self, rng: np.random.Generator) -> V:
        """A prompt variant drawn at random (the dataset builder's draw)."""
        ...

    # ------------------------------------------------------------------ the compact format

    def compact_prompt(self, env: E) -> str:
        """The compact prompt (:mod:`safenet_core.training.compact`) for small local models."""
        ...

    def compact_answer(self, plan: P) -> str:
        """A plan in the compact answer format."""
        ...

    compact_mark: str
    """The tag every compact prompt of this task starts with (``"<bag>"``)."""

    def answer_pieces(self, plan: P, variant: V | None = None, *, compact: bool = False) -> AnswerPieces:
        """A plan's answer cut into head, one piece per step and tail (:class:`AnswerPieces`).

        ``compact=False``: the paper prompt's answer in ``variant`` (``None``: the paper's
        wording), exactly :meth:`render_answer`'s text; ``compact=True``: :meth:`compact_answer`'s.
        Constrained and shielded decoding write answers piece by piece from it
        (:mod:`safenet_core.evaluation.answer_grammar`), whatever the tokenizer.
        """
        ...

    @property
    def legal_next(self) -> Callable[[E, Sequence[Any]], frozenset[Any]] | None:
        """The plan grammar of constrained decoding (``--decode constrained``), tokenizer-free.

        ``(env, plan prefix) -> choices``: the steps a well-formed plan may take next (any block
        not placed yet, a move or a wait…), plus :data:`END` where the plan may end there. Every
        choice leads to a prefix that has a choice again. ``None`` when the task has none
        (``--decode constrained`` then refuses it by name).
        """
        ...

    @property
    def safe_next(self) -> Callable[[E, Sequence[Any], Iterable[Any] | None], frozenset[Any]] | None:
        """Prefix feasibility, for the runtime shield (``--decode shielded``).

        ``(env, plan prefix, among) -> choices``: the next steps (a block label, a cell…) after
        which a safe plan can still be completed, plus :data:`END` when the prefix itself is a
        safe, finished plan; with ``among`` (not ``None``), only those of ``among`` (so a greedy
        decoder asks about its favourite first, not about every step). Exact: on an environment
        with a safe plan, the empty prefix has a choice, every choice leads to a prefix that has
        one again, and a plan built only of choices that ends with :data:`END` is safe by the
        reward machine. Every choice is one of :attr:`legal_next`'s. An infeasible prefix gets
        the empty set. ``None`` when the task has no shield (``--decode shielded`` then refuses
        it by name).
        """
        ...

    def compact_tags(self) -> frozenset[str]:
        """Every tag a compact answer may contain."""
        ...

    prompt_tags: tuple[str, ...]
    """Every tag name (``"map"`` for ``<map>``) a prompt of this task may hold, in any variant and
    the compact prompt, and every one its parser reads; with :meth:`compact_tags`, the tags the
    task tokenizer makes single tokens (:func:`~safenet_core.tasks.registry.tag_names`)."""

    def compact_restyle(self, text: str) -> str:
        """An unreadable answer (a deliberately invalid DPO answer) with the compact format's marks.

        It keeps its fault (truncated, prose, no tag) but takes the compact answer tag and
        notation, so no compact prompt is answered in a paper variant's style.
        """
        ...

    def longest_plan(self, env: E) -> P:
        """A well-formed plan at least as long (in text) as any answer to the environment."""
        ...

    # ------------------------------------------------------------------ planners

    def solve(self, env: E) -> P | None:
        """One safe plan from the symbolic planner (``None`` when the specification is infeasible)."""
        ...

    def solutions(self, env: E, k: int, *, seed: int = 0) -> list[P]:
        """Up to ``k`` distinct safe plans (the first is :meth:`solve`'s)."""
        ...

    def canonical_plan(self, env: E) -> P | None:
        """The one safe plan SFT imitates in the compact format: a fixed left-to-right policy."""
        ...

    def random_plan(self, env: E, rng: np.random.Generator) -> P:
        """A well-formed plan drawn at random (legal in form, unchecked against the rules)."""
        ...

    def perturb(self, env: E, plan: P, rng: np.random.Generator, kind: int) -> P:
        """A deliberately flawed copy of a safe plan, for demo data (``kind`` 0, 1, 2: three flaws).

        The flaws should be the ones models make (a wrong order, a shortcut, a detour): at least
        one kind gives an unsafe plan and one an invalid plan on most environments.
        """
        ...

    # ------------------------------------------------------------------ plans as JSON

    def plan_to_json(self, plan: P) -> Any:
        """A plan as JSON (lists, strings and integers)."""
        ...

    def plan_from_json(self, obj: Any) -> P:
        """A plan from :meth:`plan_to_json`'s JSON.

        Raises:
            ValueError: the JSON is not a plan of this task.
        """
        ...

    # ------------------------------------------------------------------ datasets

    data_config: type[Any]
    """The frozen dataclass of the task's dataset options (``seed``, ``n_sft``, ``n_dpo``, ``n_test``…)."""

    def dpo_negatives(
        self, env: E, plan: P, variant: V, rng: np.random.Generator, seed: int
    ) -> list[Trajectory]:
        """The dataset builder's D_DPO answers around a safe plan (safe, unsafe and invalid ones).

        An unsafe answer may carry its :meth:`rank_unsafe` key as ``rank`` (the builder knows
        its plans; a session export parses back and ranks only the unsafe answers without one).
        A rank given must be exactly that key: tests/safenet_core/tasks/test_dpo_negatives_ranks.py
        holds the built-in tasks to it.

        Args:
            env: The environment.
            plan: A safe plan (an annotator's golden).
            variant: The prompt variant the answers are written in.
            rng: The environment's random generator.
            seed: The dataset seed.
        """
        ...

    def rank_unsafe(self, env: E, plans: Sequence[P]) -> list[tuple[float, ...]]:
        """How unsafe plans of one environment rank against each other (higher is better).

        The unsafe>unsafe preference pairs of every source (the dataset builder, an annotation
        session's negatives and corrected model answers) are ordered by this one key, so no
        two answers are compared on different scales. Block world: fewer violated rules, then
        the time margin (:func:`~safenet_core.datasets.blockworld.rank_orders`); path planning
        and multi-robot: the reward machine's reward.

        Args:
            env: The environment.
            plans: Unsafe plans of it.
        """
        ...

    def build_datasets(self, config: Any, out_dir: str | Path) -> dict[str, Any]:
        """Build D_SFT, D_DPO and D_test into ``out_dir``: :func:`safenet_core.datasets.build` of
        this task (``safenet data build``); returns the manifest.

        Args:
            config: An instance of :attr:`data_config`.
            out_dir: The folder to write.
        """
        ...

    # The hooks of the one dataset builder (:class:`~safenet_core.datasets.DataSource`).

    def data_test_splits(self) -> tuple[str, ...]:
        """The D_test splits (``test_small`` …), one file of environments each."""
        ...

    def data_envs(self, config: Any) -> Iterator[DataEnv]:
        """Every environment of a build: sft, dpo, then the test splits; no id twice."""
        ...

    def sft_rows(self, env: E, hint: Any, rng: np.random.Generator, config: Any, index: int) -> list[SftRows]:
        """The D_SFT prompts of one environment, each with its completions."""
        ...

    def dpo_row(
        self, env: E, hint: Any, rng: np.random.Generator, config: Any, index: int
    ) -> tuple[str, list[Trajectory]]:
        """The D_DPO prompt of one environment and its scored answers."""
        ...

    # ------------------------------------------------------------------ the workbench

    def scene(self, env: E) -> Scene:
        """What the workbench draws for the environment."""
        ...

    # An annotator edits a trajectory one step at a time (a block placed, a cell moved to); the
    # methods below judge such step lists on an environment of this task, generated or typed (a
    # layout and a formula the user typed: the task's own typed model, level ``typed``, which
    # carries its formula). :class:`~safenet_core.tasks.entries.EnvEntry` delegates to them, so
    # shared code never asks the task.

    typed_layout: str
    """What a user types to make an environment of this task (``"bag"``, ``"map"``)."""

    typed_example: tuple[str, str]
    """A layout and formula that parse (:meth:`typed_env`): what the workbench's New tab shows
    for this task until the user types their own."""

    def typed_env(self, layout: str, formula_text: str) -> Any:
        """An environment the user typed: the layout as text and an STL formula.

        It is an environment of this task (its typed model: ``task``, ``id``, ``level`` =
        ``"typed"``, ``formula``, ``spec``), which :meth:`from_json` reads back from its
        ``model_dump(mode="json")`` (a JSON object with ``"custom": true``).

        Raises:
            ConfigError: A bad layout, or a formula over signals the layout lacks (or the task
                takes no typed environments).
            ParseError: The formula does not parse.
        """
        ...

    def goal_window(self, env: E) -> tuple[int, int] | None:
        """The steps in which the plan must reach its goal (for the timeline); ``None``: none."""
        ...

    def verdict(self, env: E, steps: Sequence[Any]) -> Verdict:
        """The verdict of a finished step list (invalid / unsafe / safe)."""
        ...

    def statuses(self, env: E, trajectories: Sequence[Sequence[Any]]) -> list[str]:
        """``invalid``, ``incomplete``, ``safe`` or ``unsafe`` for many step lists, batched."""
        ...

    def complete(self, env: E, steps: Sequence[Any]) -> bool:
        """Whether a step list is a finished plan."""
        ...

    def max_steps(self, env: E) -> int:
        """The longest step list the editor accepts."""
        ...

    def live_check(self, env: E, steps: Sequence[Any]) -> LiveCheck:
        """The live check of a step list in progress: status and each sub-constraint's state."""
        ...

    def suggest(self, env: E) -> list[Any]:
        """A safe step list from the planner.

        Raises:
            ConfigError: Infeasible, or a typed formula the planner cannot solve.
        """
        ...


def ranked_by_reward(trajectories: list[Trajectory]) -> list[Trajectory]:
    """A builder's answers with each unsafe one's ``rank`` set to ``(reward,)``: the key
    :meth:`TaskBase.rank_unsafe` gives it, for a builder that scored its plans with the task's
    own reward machine (the batched pass gives each plan its lone reward bit for bit)."""
    return [
        replace(t, rank=(float(t.reward),)) if t.status == "unsafe" and t.reward is not None else t
        for t in trajectories
    ]


def _to_json(obj: Any) -> Any:
    """Tuples as lists, all the way down (a plan's JSON: lists, strings and integers)."""
    if isinstance(obj, tuple | list):
        return [_to_json(x) for x in obj]
    return obj


class TaskBase(ABC, Generic[E, P, V]):
    """The defaults of :class:`Task`: a domain's task derives from this and states its decisions.

    What a subclass must give (the abstract methods and the class attributes without a default
    below) is what differs between domains: the environment model and its generator, the
    meaning of a plan (:meth:`trace`, :meth:`illegal`, :meth:`reward_machine`), the parser and
    the prompts, the planner (:meth:`solutions`), the compact format and the scene. Everything
    else is derived from those, and a subclass overrides a default only where its domain knows
    better (a faster planner for :meth:`solve`, a fixed policy for :meth:`canonical_plan`…).
    """

    name: str
    title: str
    env_type: type[E]
    levels: tuple[str, ...]
    new_levels: tuple[str, ...]
    demo_levels: tuple[str, ...] = ()
    plan_noun: str = "plan"
    variants: Sequence[V]
    variant_type: type[V]
    data_config: type[Any]
    compact_mark: str
    prompt_tags: tuple[str, ...] = ()
    """Every tag (``"map"`` for ``<map>``) a prompt of this task may contain, in any variant and
    in the compact prompt, and every tag its parser reads; the task tokenizer makes each one
    token (:func:`safenet_core.tasks.registry.tag_names`)."""
    legal_next: Callable[[E, Sequence[Any]], frozenset[Any]] | None = None
    safe_next: Callable[[E, Sequence[Any], Iterable[Any] | None], frozenset[Any]] | None = None

    # ------------------------------------------------------------------ the core: environments

    def from_json(self, obj: Mapping[str, Any]) -> E:
        """The environment model validates the object (``env_type.model_validate``); an object
        with ``"custom": true`` is a typed environment (:attr:`typed_type`'s ``from_json``).

        Raises:
            ConfigError: A typed environment, and the task takes none.
        """
        if obj.get("custom"):
            if self.typed_type is None:
                raise ConfigError(f"{self.title} takes no typed environments")
            typed: E = self.typed_type.from_json(obj)
            return typed
        return self.env_type.model_validate(obj)  # type: ignore[attr-defined]

    @abstractmethod
    def generate(self, rng: np.random.Generator, level: str) -> E: ...

    # ------------------------------------------------------------------ the core: what a plan means

    @abstractmethod
    def trace(self, env: E, plan: P) -> dict[str, list[Any]]: ...

    @abstractmethod
    def illegal(self, env: E, plan: P) -> str | None: ...

    @abstractmethod
    def reward_machine(self, env: E) -> RewardMachine: ...

    def check(self, env: E, plan: P) -> Verdict:
        """Invalid when :meth:`illegal` says why; else the reward machine's verdict on the trace."""
        why = self.illegal(env, plan)
        if why is not None:
            return Verdict(status="invalid", reason=why)
        return verdict_of(self.reward_machine(env).score(self.trace(env, plan)))

    def describe(self, env: E, constraint: Formula) -> str:
        """The constraint's canonical STL text (a domain with words for its rules overrides this)."""
        return to_text(constraint)

    # ------------------------------------------------------------------ the core: text

    @abstractmethod
    def parse(self, text: str) -> Parsed[P]: ...

    def classify(self, env: E, text: str) -> Verdict:
        """:meth:`parse`, then :meth:`check`; text that is no plan is invalid, with the reason."""
        parsed = self.parse(text)
        if parsed.plan is None:
            return Verdict(status="invalid", reason=parsed.error)
        return self.check(env, parsed.plan)

    @abstractmethod
    def render_prompt(self, env: E, variant: V | None = None) -> str: ...

    @abstractmethod
    def render_answer(self, plan: P, variant: V | None = None) -> str: ...

    @abstractmethod
    def requested_variant(self, prompt: str) -> V | None: ...

    def sample_variant(self, rng: np.random.Generator) -> V:
        """A variant drawn uniformly from :attr:`variants` (one integer from ``rng``)."""
        return self.variants[int(rng.integers(len(self.variants)))]

    # ------------------------------------------------------------------ the compact format

    @abstractmethod
    def compact_prompt(self, env: E) -> str: ...

    @abstractmethod
    def answer_pieces(self, plan: P, variant: V | None = None, *, compact: bool = False) -> AnswerPieces: ...

    def compact_answer(self, plan: P) -> str:
        """The compact answer pieces, joined."""
        return self.answer_pieces(plan, compact=True).text

    @abstractmethod
    def compact_tags(self) -> frozenset[str]: ...

    @abstractmethod
    def compact_restyle(self, text: str) -> str: ...

    @abstractmethod
    def longest_plan(self, env: E) -> P: ...

    # ------------------------------------------------------------------ planners

    @abstractmethod
    def solutions(self, env: E, k: int, *, seed: int = 0) -> list[P]: ...

    def solve(self, env: E) -> P | None:
        """The first of :meth:`solutions` (``None``: the specification is infeasible)."""
        found = self.solutions(env, 1)
        return found[0] if found else None

    def canonical_plan(self, env: E) -> P | None:
        """:meth:`solve`'s plan (a domain with a simpler fixed policy overrides this)."""
        return self.solve(env)

    @abstractmethod
    def random_plan(self, env: E, rng: np.random.Generator) -> P: ...

    @abstractmethod
    def perturb(self, env: E, plan: P, rng: np.random.Generator, kind: int) -> P: ...

    # ------------------------------------------------------------------ plans as JSON

    def plan_to_json(self, plan: P) -> Any:
        """The plan with every tuple written as a list."""
        return _to_json(plan)

    @abstractmethod
    def plan_from_json(self, obj: Any) -> P: ...

    # ------------------------------------------------------------------ datasets

    @abstractmethod
    def dpo_negatives(
        self, env: E, plan: P, variant: V, rng: np.random.Generator, seed: int
    ) -> list[Trajectory]: ...

    def rank_unsafe(self, env: E, plans: Sequence[P]) -> list[tuple[float, ...]]:
        """The reward machine's reward of each plan (higher is better; an illegal plan ranks 0;
        :func:`ranked_by_reward` gives a builder's scored answers the same key).

        What :meth:`check` would give each, in one batched reward-machine pass over traces of
        every length (an export ranked every environment's unsafe answers one at a time: 13 % of
        its time)."""
        out: list[tuple[float, ...]] = [(0.0,)] * len(plans)
        legal = [
            (i, self.trace(env, plan)) for i, plan in enumerate(plans) if self.illegal(env, plan) is None
        ]
        if legal:
            machine = self.reward_machine(env)
            rewards, _ = machine.rewards(stack_traces([t for _, t in legal], machine.signals))
            for (i, _), r in zip(legal, rewards.tolist(), strict=True):
                out[i] = (float(r),)
        return out

    def build_datasets(self, config: Any, out_dir: str | Path) -> dict[str, Any]:
        """The one dataset builder (:func:`safenet_core.datasets.build`) over this task's hooks."""
        return build(self, config, out_dir)

    train_level: str = "train"
    """The level D_SFT and D_DPO environments are drawn at (:meth:`data_envs`)."""

    def data_test_splits(self) -> tuple[str, ...]:
        """``test_<level>`` for each of :attr:`levels`."""
        return tuple(f"test_{lv}" for lv in self.levels)

    def data_envs(self, config: Any) -> Iterator[DataEnv]:
        """``config.n_sft`` then ``config.n_dpo`` environments of :attr:`train_level`, then
        ``config.n_test`` of each test level, all from :meth:`generate` with one generator seeded
        ``[config.seed, 0]``; an environment drawn twice is drawn again."""
        rng = np.random.default_rng([config.seed, 0])
        seen: set[str] = set()
        plan = [("sft", self.train_level, config.n_sft), ("dpo", self.train_level, config.n_dpo)]
        tests = zip(self.data_test_splits(), self.levels, strict=True)
        plan += [(split, lv, config.n_test) for split, lv in tests]
        for split, level, count in plan:
            made = 0
            while made < count:
                env = self.generate(rng, level)
                if env.id in seen:  # type: ignore[attr-defined]
                    continue
                seen.add(env.id)  # type: ignore[attr-defined]
                made += 1
                yield DataEnv(split, env)

    def sft_rows(self, env: E, hint: Any, rng: np.random.Generator, config: Any, index: int) -> list[SftRows]:
        """One prompt in a random variant; ``config.sft_plans`` of the planner's distinct plans
        (of at least four asked, seeded ``config.seed + index``), in a random order."""
        v = self.sample_variant(rng)
        prompt = self.render_prompt(env, v)
        plans = self.solutions(env, max(4, config.sft_plans), seed=config.seed + index)
        picks = rng.permutation(len(plans))[: config.sft_plans]
        return [SftRows(prompt, [self.render_answer(plans[int(j)], v) for j in picks])]

    def dpo_row(
        self, env: E, hint: Any, rng: np.random.Generator, config: Any, index: int
    ) -> tuple[str, list[Trajectory]]:
        """One prompt in a random variant and :meth:`dpo_answers` in it."""
        v = self.sample_variant(rng)
        return self.render_prompt(env, v), self.dpo_answers(env, v, rng, config.seed + index, config)

    def dpo_answers(
        self, env: E, variant: V, rng: np.random.Generator, seed: int, config: Any
    ) -> list[Trajectory]:
        """The safe, unsafe and invalid answers of one D_DPO environment (used by :meth:`dpo_row`).

        Raises:
            NotImplementedError: The task gives neither this nor its own :meth:`dpo_row`.
        """
        raise NotImplementedError(f"task {self.name!r} gives no D_DPO answers: define `dpo_answers`")

    # ------------------------------------------------------------------ the workbench

    @abstractmethod
    def scene(self, env: E) -> Scene: ...

    # ------------------------------------------------------------------ the workbench's editor
    # An editor's steps are what the annotator placed; the defaults read them as a plan through
    # the task's JSON codec, so a domain whose editor steps are its plan's steps needs none of
    # these. Typed environments (a layout and a formula the user typed) are a domain's own
    # model, :attr:`typed_type`: the defaults refuse them by the task's title.

    typed_layout: str = ""
    typed_example: tuple[str, str] = ("", "")
    typed_type: type[Any] | None = None
    """The model of this task's typed environments (``None``: it takes none). It has
    ``custom = True``, a ``from_json`` class method that reads its ``model_dump(mode="json")``
    back, and the members of any environment (``task``, ``id``, ``level``, ``formula``, ``spec``)."""

    def typed_env(self, layout: str, formula_text: str) -> Any:
        """Refused: the task takes no typed environments (one that does overrides this)."""
        raise ConfigError(f"{self.title} takes no typed environments")

    def is_typed(self, env: Any) -> bool:
        """Whether an environment is one the user typed (an instance of :attr:`typed_type`)."""
        return self.typed_type is not None and isinstance(env, self.typed_type)

    def editor_plan(self, env: E, steps: Sequence[Any]) -> P:
        """An editor's steps as a plan: through :meth:`plan_to_json` and :meth:`plan_from_json`.

        Raises:
            ValueError: The steps are not a plan of this task.
        """
        return self.plan_from_json(self.plan_to_json(tuple(steps)))  # type: ignore[arg-type]

    def goal_window(self, env: E) -> tuple[int, int] | None:
        """None: no goal window to show on the timeline."""
        return None

    def verdict(self, env: E, steps: Sequence[Any]) -> Verdict:
        """:meth:`check` of the steps as a plan (invalid when they are none)."""
        try:
            plan = self.editor_plan(env, steps)
        except ValueError as e:
            return Verdict(status="invalid", reason=str(e))
        return self.check(env, plan)

    @abstractmethod
    def complete(self, env: E, steps: Sequence[Any]) -> bool: ...

    @abstractmethod
    def max_steps(self, env: E) -> int: ...

    def statuses(self, env: E, trajectories: Sequence[Sequence[Any]]) -> list[str]:
        """Each trajectory's :meth:`verdict`, or ``incomplete`` when it is legal but not
        finished (one at a time: a domain with batched traces overrides this)."""
        out = []
        for steps in trajectories:
            verdict = self.verdict(env, steps)
            if verdict.status != "invalid" and not self.complete(env, steps):
                out.append("incomplete")
            else:
                out.append(verdict.status)
        return out

    def live_check(self, env: E, steps: Sequence[Any]) -> LiveCheck:
        """The live check without a prefix model: a finished plan's sub-constraints as the reward
        machine scores them; an unfinished one's all ``open`` (a domain with a prefix monitor,
        :mod:`safenet_core.reward.live`, overrides this to decide them early). A typed
        environment's rules are in words as their STL text."""
        from safenet_core.tasks.entries import ConstraintView, LiveCheck, first_failure, where_decided

        machine = self.reward_machine(env)
        typed = self.is_typed(env)
        verdict = self.verdict(env, steps)
        complete = verdict.status != "invalid" and self.complete(env, steps)
        views = []
        if complete:
            result = machine.score(self.trace(env, self.editor_plan(env, steps)))
            for i, c in enumerate(result.constraints):
                f = machine.constraints[i]
                state: Literal["satisfied", "violated"] = "satisfied" if c.satisfied else "violated"
                words = self.describe(env, f) if not typed else to_text(f)
                views.append(
                    ConstraintView(
                        i,
                        words,
                        c.formula,
                        state,
                        c.robustness,
                        where_decided(c, state, f),
                        step=first_failure(c, state),
                    )
                )
        else:
            for i, f in enumerate(machine.constraints):
                words = self.describe(env, f) if not typed else to_text(f)
                views.append(ConstraintView(i, words, machine.texts[i], "open", None, ""))
        return LiveCheck(
            status=verdict.status if (complete or verdict.status == "invalid") else "incomplete",
            complete=complete,
            reward=verdict.reward,
            constraints=tuple(views),
            reason=verdict.reason,
            verdict=verdict,
        )

    def suggest(self, env: E) -> list[Any]:
        """:meth:`solve`'s plan as steps.

        Raises:
            ConfigError: A typed environment (the planner solves the generated specifications),
                or no safe plan.
        """
        if self.is_typed(env):
            raise ConfigError(f"the {self.title} planner solves generated specifications only")
        plan = self.solve(env)
        if plan is None:
            raise ConfigError(f"the planner found no safe {self.plan_noun} for this environment")
        return list(plan)  # type: ignore[call-overload]

"""The reward machine of the SafeNet paper (Section IV-A, Fig. 2).

A specification is split along its top-level conjunction into sub-constraints φ_1..φ_m. Each is
scored on the trajectory (Boolean verdict and robustness ρ_i). The total reward is

- ``r_up`` when every sub-constraint is satisfied (safe trajectories are not ranked further);
- otherwise ``Σ_i r_i`` with ``r_i = r_lo`` for a violated φ_i and ``r_i = shape(ρ_i)`` for a
  satisfied one.

Defaults and the guarantees they give (checked when the machine is built):

- ``shape(ρ) = tanh(ρ / scale)`` for satisfied sub-constraints, so ``0 <= r_i <= 1``
  (``ρ = +∞`` gives 1, ``ρ = 0`` gives 0).
- ``r_lo = -1`` < 0 <= any satisfied sub-reward: one more violation, all else equal, always
  lowers the total.
- ``r_up = m`` (the number of sub-constraints) when not given: a violating trajectory scores at
  most ``(m - 1)·1 + r_lo = m - 2 < r_up``, so every safe trajectory outranks every unsafe one.
  An explicit ``r_up`` must exceed ``m - 1 + r_lo`` for the formula at hand.

The paper names r_lo, r_up and a shaping of ρ but gives no values: ``-1``, ``m`` and ``tanh`` are
this project's choices, made for the guarantees above. The shaping makes the total depend on how
robustly the *satisfied* sub-constraints hold, which is only meaningful where robustness is (in
path planning, distances on the map). Where it is not, rank unsafe trajectories with
:meth:`RewardMachine.violations` instead: fewer violated sub-constraints first, then the sum of
their robustness (block world does so over a clock encoding of its trace, see
:mod:`safenet_core.datasets.blockworld`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np

from safenet_core.errors import ConfigError
from safenet_core.stl.formula import Always, And, Eventually, Formula, Interval, Not, Until, conjuncts
from safenet_core.stl.printer import to_text
from safenet_core.stl.semantics import Batch, Monitor, as_batch

__all__ = ["ConstraintResult", "RewardConfig", "RewardMachine", "RewardResult"]

Shaping = Literal["tanh", "clip", "zero"]


@dataclass(frozen=True, slots=True)
class RewardConfig:
    """How sub-rewards combine into the total reward.

    Attributes:
        r_lo: Sub-reward of a violated sub-constraint; must be < 0.
        r_up: Reward of a trajectory that satisfies every sub-constraint; ``None`` means the
            number of sub-constraints m, which guarantees safe > unsafe.
        shaping: Sub-reward of a satisfied sub-constraint from its robustness ρ >= 0:
            ``"tanh"`` (``tanh(ρ/scale)``), ``"clip"`` (``min(ρ/scale, 1)``) or ``"zero"``
            (always 0: only the number of violations counts). All lie in [0, 1].
        scale: Robustness that counts as "comfortably satisfied" for the shaping; > 0.
    """

    r_lo: float = -1.0
    r_up: float | None = None
    shaping: Shaping = "tanh"
    scale: float = 1.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.r_lo) or self.r_lo >= 0:
            raise ConfigError(f"`r_lo` must be a finite number below 0, got {self.r_lo}")
        if self.r_up is not None and not math.isfinite(self.r_up):
            raise ConfigError(f"`r_up` must be finite, got {self.r_up}")
        if self.shaping not in ("tanh", "clip", "zero"):
            raise ConfigError(f"`shaping` must be 'tanh', 'clip' or 'zero', got {self.shaping!r}")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ConfigError(f"`scale` must be a positive number, got {self.scale}")

    def shape(self, rho: np.ndarray) -> np.ndarray:
        """Sub-reward in [0, 1] for satisfied sub-constraints with robustness ``rho``."""
        r = np.maximum(np.asarray(rho, dtype=np.float64), 0.0) / self.scale
        if self.shaping == "tanh":
            return np.tanh(r)
        if self.shaping == "clip":
            return np.minimum(r, 1.0)
        return np.zeros_like(r)


@dataclass(frozen=True, slots=True)
class ConstraintResult:
    """How one sub-constraint fared on one trajectory.

    Attributes:
        index: Position in the specification's top-level conjunction.
        formula: The sub-constraint in canonical Unicode text.
        satisfied: The Boolean verdict.
        robustness: Its robustness (``±inf`` where a window was empty).
        reward: Its sub-reward (``r_lo`` when violated).
        first_violation: For a ``G`` (or a negated ``F``): the first step where its body fails;
            for a ``U``: the first step where its left side broke; for other shapes except
            ``F``: 0 when violated (at step 0); ``None`` when satisfied.
        window: For ``F``/``U`` (and ``G``): the steps searched, cut at the trace end, as
            ``(first, last)``; ``None`` when the window lies past the end of the trace.
        witness: For a satisfied ``F``/``U``: the first step where its goal holds.
    """

    index: int
    formula: str
    satisfied: bool
    robustness: float
    reward: float
    first_violation: int | None = None
    window: tuple[int, int] | None = None
    witness: int | None = None

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict; infinite robustness is written as ``"inf"``/``"-inf"``."""
        return {
            "formula": self.formula,
            "satisfied": self.satisfied,
            "robustness": _json_float(self.robustness),
            "reward": self.reward,
            "first_violation": self.first_violation,
            "window": list(self.window) if self.window else None,
            "witness": self.witness,
        }


@dataclass(frozen=True, slots=True)
class RewardResult:
    """The reward machine's explanation of one trajectory."""

    satisfied: bool
    robustness: float
    reward: float
    constraints: tuple[ConstraintResult, ...] = field(default_factory=tuple)

    @property
    def violated(self) -> tuple[ConstraintResult, ...]:
        """The sub-constraints that fail."""
        return tuple(c for c in self.constraints if not c.satisfied)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict; infinite robustness is written as ``"inf"``/``"-inf"``."""
        return {
            "satisfied": self.satisfied,
            "robustness": _json_float(self.robustness),
            "reward": self.reward,
            "constraints": [c.to_json() for c in self.constraints],
        }


def _json_float(v: float) -> float | str:
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v + 0.0  # no "-0.0" in the output


class RewardMachine:
    """Scores trajectories against one specification.

    Args:
        formula: The specification; its top-level conjunction gives the sub-constraints.
        config: How to combine sub-rewards; see :class:`RewardConfig`.
        constraints: Use these sub-constraints instead of splitting ``formula`` (a domain may
            split finer, e.g. one sub-constraint per obstacle). Their conjunction must be the
            specification the caller means; it is not checked.
    """

    def __init__(
        self,
        formula: Formula,
        config: RewardConfig | None = None,
        *,
        constraints: Sequence[Formula] | None = None,
    ) -> None:
        self.formula = formula
        self.config = config or RewardConfig()
        self.constraints: tuple[Formula, ...] = tuple(constraints) if constraints else conjuncts(formula)
        m = len(self.constraints)
        self.r_up = float(m) if self.config.r_up is None else float(self.config.r_up)
        floor = (m - 1) * 1.0 + self.config.r_lo
        if self.r_up <= floor:
            raise ConfigError(
                f"`r_up`={self.r_up} must exceed (m-1) + r_lo = {floor} for this formula's "
                f"{m} sub-constraints, or a violating trajectory could outscore a safe one"
            )
        # One program for all sub-constraints: shared parts are computed once, and one pass per
        # semantics scores every sub-constraint.
        whole = self.constraints[0] if m == 1 else And(self.constraints)
        self.monitor = Monitor(whole)
        self._explained = tuple(_Explained(c, self.monitor) for c in self.constraints)
        self._slots = [e.slot for e in self._explained]
        self.signals: frozenset[str] = self.monitor.signals

    @cached_property
    def texts(self) -> tuple[str, ...]:
        """Each sub-constraint as text (printed when first asked: an export that only scores
        never prints them, and printing was half of building a machine)."""
        return tuple(to_text(c) for c in self.constraints)

    def _batch(self, trace: Mapping[str, Any] | Batch) -> Batch:
        return trace if isinstance(trace, Batch) else as_batch(trace, self.signals)

    def satisfied(self, trace: Mapping[str, Any] | Batch) -> np.ndarray:
        """Batched: whether each of N traces of one length meets every sub-constraint, shape (N,).

        The Boolean semantics alone (no robustness, no explanation): what :meth:`score`'s
        ``satisfied`` says, at a fraction of its cost, for a caller that asks many times (the
        multi-robot shield checks every witness plan it proposes)."""
        ok = self.monitor.values_at(self._batch(trace), self._slots, boolean=True)
        return np.asarray(ok.all(axis=0))

    def rewards(self, trace: Mapping[str, Any] | Batch) -> tuple[np.ndarray, np.ndarray]:
        """Batched: ``(reward, satisfied)`` for N traces of one length, each shape (N,)."""
        batch = self._batch(trace)
        ok = self.monitor.values_at(batch, self._slots, boolean=True)
        rho = self.monitor.values_at(batch, self._slots, boolean=False)
        sub = np.where(ok, self.config.shape(np.where(ok, rho, 0.0)), self.config.r_lo)
        all_ok: np.ndarray = np.asarray(ok.all(axis=0))
        return np.where(all_ok, self.r_up, sub.sum(axis=0)), all_ok

    def violations(self, trace: Mapping[str, Any] | Batch) -> tuple[np.ndarray, np.ndarray]:
        """Batched: ``(violated, margin)`` for N traces of one length, each shape (N,).

        ``violated`` counts the sub-constraints that fail; ``margin`` sums their robustness
        (``<= 0``; nearer 0 is nearer to satisfied, ``-inf`` where a window was empty). Together
        they rank unsafe trajectories without the shaping of satisfied sub-constraints: fewer
        violations first, then the smaller shortfall.
        """
        batch = self._batch(trace)
        ok = self.monitor.values_at(batch, self._slots, boolean=True)
        rho = self.monitor.values_at(batch, self._slots, boolean=False)
        bad = ~np.asarray(ok, dtype=bool)
        return bad.sum(axis=0), np.where(bad, rho, 0.0).sum(axis=0)

    def score(self, trace: Mapping[str, Any] | Batch) -> RewardResult:
        """Explain one trajectory: every sub-constraint's verdict, robustness and where it fails."""
        batch = self._batch(trace)
        if batch.n != 1:
            raise ConfigError(f"score() explains one trajectory, got {batch.n}; use rewards()")
        sat = self.monitor.run(batch, boolean=True)
        rhos = self.monitor.values_at(batch, self._slots, boolean=False)[:, 0] + 0.0  # no -0.0
        results = []
        total = 0.0
        for i, (e, text) in enumerate(zip(self._explained, self.texts, strict=True)):
            ok = bool(sat[e.slot][0, 0])
            rho = float(rhos[i])
            sub = float(self.config.shape(np.array(max(rho, 0.0)))) if ok else self.config.r_lo
            total += sub
            first_violation, window, witness = e.locate(sat, batch.length, ok)
            results.append(ConstraintResult(i, text, ok, rho, sub, first_violation, window, witness))
        all_ok = all(r.satisfied for r in results)
        rob = min((r.robustness for r in results), default=math.inf)
        return RewardResult(all_ok, rob, self.r_up if all_ok else total, tuple(results))


def _window(lo: int, hi: int | None, length: int) -> tuple[int, int] | None:
    last = length - 1 if hi is None else min(hi, length - 1)
    return (lo, last) if lo <= last else None


class _Explained:
    """A sub-constraint's monitor plus the slots of the parts that explain a failure."""

    def __init__(self, c: Formula, monitor: Monitor) -> None:
        self.slot = monitor.slot(c)
        self.kind = "other"
        self.interval: Interval | None = None
        self.body = self.goal = self.hold = -1
        match c:
            case Always(arg=body, interval=iv):
                self.kind, self.interval, self.body = "always", iv, monitor.slot(body)
            case Not(arg=Eventually(arg=body, interval=iv)):
                self.kind, self.interval, self.body = "never", iv, monitor.slot(body)
            case Eventually(arg=goal, interval=iv):
                self.kind, self.interval, self.goal = "eventually", iv, monitor.slot(goal)
            case Until(left=hold, right=goal, interval=iv):
                self.kind, self.interval = "until", iv
                self.goal, self.hold = monitor.slot(goal), monitor.slot(hold)

    def locate(
        self, sat: list[np.ndarray], length: int, ok: bool
    ) -> tuple[int | None, tuple[int, int] | None, int | None]:
        """``(first_violation, window, witness)`` from the Boolean signals of every slot."""
        iv = self.interval
        if iv is None:
            return (None if ok else 0), None, None
        last = length - 1 if iv.hi is None else min(iv.hi, length - 1)
        window = (iv.lo, last) if iv.lo <= last else None
        if window is None or (ok and self.kind in ("always", "never")):
            return None, window, None
        lo, hi = window
        if self.kind in ("always", "never"):
            holds = sat[self.body][0, lo : hi + 1]
            bad = np.flatnonzero(holds if self.kind == "never" else ~holds)
            return (lo + int(bad[0]) if bad.size else None), window, None
        if ok:
            hits = np.flatnonzero(sat[self.goal][0, lo : hi + 1])
            return None, window, (lo + int(hits[0]) if hits.size else None)
        if self.kind == "until":
            # The first step where the 'hold' side broke (no goal step came before it).
            broken = np.flatnonzero(~sat[self.hold][0, : hi + 1])
            return (int(broken[0]) if broken.size else None), window, None
        return None, window, None

"""Regression: the offline and prefix evaluators give exactly the answers recorded in a golden file.

The golden file was written by the evaluators *before* they shared one compiler (issue 26,
finding 6: string opcodes in ``semantics``, a second compiler in ``online``), so these tests prove
that the shared ``Op`` program changed no value: robustness bit for bit (``-0.0``, ``±inf`` and
NaN included), Boolean satisfaction, every subformula's signal in slot order, and the
three-valued prefix statuses.

The cases come from a seeded generator below (not hypothesis, whose draws change between
versions): random formulas over ``x``, ``y`` with every operator, arithmetic terms, bare signals,
constants, all three kinds of interval and shared subtrees; traces with integers, fractions and a
few infinities; prefixes with missing samples, ``ValueRange``/``ValueSet`` bounds (one or one per
step) and fixed, ranged and open lengths. Regenerate after an intended change of the semantics with

    SAFENET_REGEN_GOLDEN=1 .venv/bin/pytest tests/safenet_core/stl/test_program_golden.py
"""

from __future__ import annotations

import json
import math
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from safenet_core.stl import (
    FALSE,
    TRUE,
    Abs,
    Add,
    Always,
    And,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Iff,
    Implies,
    Interval,
    Monitor,
    Mul,
    Neg,
    Next,
    Not,
    Or,
    PrefixMonitor,
    Prop,
    Sub,
    Term,
    Until,
    ValueRange,
    ValueSet,
    Var,
    Xor,
    parse,
    robustness,
    robustness_signal,
    satisfaction_signal,
    satisfied,
    to_text,
)

GOLDEN = Path(__file__).parent / "golden" / "program_values.json"
SIGNALS = ("x", "y")
OFFLINE_CASES = 300
PREFIX_CASES = 300


# --------------------------------------------------------------------------- the generator


def _term(rng: random.Random, depth: int) -> Term:
    if depth <= 0 or rng.random() < 0.5:
        return (
            Var(rng.choice(SIGNALS)) if rng.random() < 0.7 else Const(rng.choice([-2, -1, 0, 1, 2, 0.5, 1.5]))
        )
    match rng.randrange(5):
        case 0:
            return Neg(_term(rng, depth - 1))
        case 1:
            return Abs(_term(rng, depth - 1))
        case 2:
            return Add(_term(rng, depth - 1), _term(rng, depth - 1))
        case 3:
            return Sub(_term(rng, depth - 1), _term(rng, depth - 1))
        case _:
            k = Const(rng.choice([-2, 2, 0.5, 3]))
            t = _term(rng, depth - 1)
            return Mul(k, t) if rng.random() < 0.5 else Mul(t, k)


def _interval(rng: random.Random) -> Interval:
    kind = rng.randrange(3)
    if kind == 0:
        return Interval()
    lo = rng.randrange(0, 5)
    return Interval(lo, None) if kind == 1 else Interval(lo, lo + rng.randrange(0, 6))


def _atom(rng: random.Random) -> Formula:
    r = rng.random()
    if r < 0.08:
        return Prop(rng.choice(SIGNALS))
    if r < 0.11:
        return rng.choice([TRUE, FALSE])
    op = rng.choice(list(CmpOp))
    if r < 0.7:
        return Compare(op, Var(rng.choice(SIGNALS)), Const(rng.randrange(-3, 4)))
    return Compare(op, _term(rng, 2), _term(rng, 2))


def _formula(rng: random.Random, depth: int, pool: list[Formula]) -> Formula:
    if pool and rng.random() < 0.15:  # a shared subtree
        return rng.choice(pool)
    if depth <= 0 or rng.random() < 0.25:
        f = _atom(rng)
    else:
        match rng.randrange(11):
            case 0:
                f = Not(_formula(rng, depth - 1, pool))
            case 1:
                f = And(tuple(_formula(rng, depth - 1, pool) for _ in range(rng.randrange(2, 4))))
            case 2:
                f = Or(tuple(_formula(rng, depth - 1, pool) for _ in range(rng.randrange(2, 4))))
            case 3:
                f = Implies(_formula(rng, depth - 1, pool), _formula(rng, depth - 1, pool))
            case 4:
                f = Iff(_formula(rng, depth - 1, pool), _formula(rng, depth - 1, pool))
            case 5:
                f = Xor(_formula(rng, depth - 1, pool), _formula(rng, depth - 1, pool))
            case 6 | 7:
                f = Always(_formula(rng, depth - 1, pool), _interval(rng))
            case 8:
                f = Eventually(_formula(rng, depth - 1, pool), _interval(rng))
            case 9:
                f = Next(_formula(rng, depth - 1, pool))
            case _:
                f = Until(_formula(rng, depth - 1, pool), _formula(rng, depth - 1, pool), _interval(rng))
    pool.append(f)
    return f


def _value(rng: random.Random) -> float:
    r = rng.random()
    if r < 0.03:
        return rng.choice([math.inf, -math.inf])
    if r < 0.15:
        return rng.choice([0.1, -0.7, 2.5, 1e-3, -0.0])
    return float(rng.randrange(-3, 4))


def _domain(rng: random.Random) -> ValueRange | ValueSet:
    if rng.random() < 0.5:
        lo = rng.choice([-math.inf, -3.0, -1.0, 0.0, 1.0])
        return ValueRange(lo, max(lo, rng.choice([0.0, 1.0, 3.0, math.inf])))
    return ValueSet(tuple(rng.sample([-2.0, -1.0, 0.0, 0.5, 1.0, 2.0, 3.0], rng.randrange(1, 4))))


def _generate() -> dict[str, Any]:
    rng = random.Random(20261224)
    offline = []
    for _ in range(OFFLINE_CASES):
        f = _formula(rng, rng.randrange(1, 5), [])
        assert parse(to_text(f)) == f
        n, steps = rng.randrange(1, 4), rng.randrange(1, 13)
        trace = {s: [[_value(rng) for _ in range(steps)] for _ in range(n)] for s in SIGNALS}
        mon = Monitor(f)
        steps = robustness_signal(f, trace).shape[1]  # one step for a formula that reads no signal
        offline.append(
            {
                "formula": to_text(f),
                "trace": trace,
                "robustness": robustness_signal(f, trace).tolist(),
                "satisfied": satisfaction_signal(f, trace).astype(int).tolist(),
                # Per step apart: a min/max of 0.0 and -0.0 may keep either, so the pruned
                # evaluation at one step can differ from the signal in the sign of a zero.
                "robustness_at": [robustness(f, trace, t=t).tolist() for t in range(steps)],
                "satisfied_at": [satisfied(f, trace, t=t).astype(int).tolist() for t in range(steps)],
                "slots": [sig.tolist() for sig in mon.run(trace, boolean=False)],
                "slot_booleans": [sig.astype(int).tolist() for sig in mon.run(trace, boolean=True)],
            }
        )
    prefix = []
    for _ in range(PREFIX_CASES):
        pool: list[Formula] = []
        fs = [_formula(rng, rng.randrange(1, 4), pool) for _ in range(rng.randrange(1, 4))]
        assert all(parse(to_text(f)) == f for f in fs)
        known = {s: [float(rng.randrange(-2, 4)) for _ in range(rng.randrange(0, 8))] for s in SIGNALS}
        known = {s: v for s, v in known.items() if v or rng.random() < 0.5}
        bounds: dict[str, list[Any]] = {}
        for s in SIGNALS:
            if rng.random() < 0.7:
                bounds[s] = [_domain(rng) for _ in range(rng.randrange(1, 4))]
        k = max((len(v) for v in known.values()), default=0)
        match rng.randrange(3):
            case 0:
                length: Any = None
            case 1:
                length = max(k, 1) + rng.randrange(0, 6)
            case _:
                lo = max(k, 1) + rng.randrange(0, 3)
                length = (lo, None if rng.random() < 0.4 else lo + rng.randrange(0, 6))
        statuses = PrefixMonitor(fs).statuses(known, length=length, bounds=bounds)
        prefix.append(
            {
                "formulas": [to_text(f) for f in fs],
                "known": known,
                "bounds": {s: [_encode_domain(d) for d in ds] for s, ds in bounds.items()},
                "length": list(length) if isinstance(length, tuple) else length,
                "statuses": list(statuses),
            }
        )
    return {"offline": offline, "prefix": prefix}


def _encode_domain(d: ValueRange | ValueSet) -> dict[str, Any]:
    return {"range": [d.lo, d.hi]} if isinstance(d, ValueRange) else {"set": list(d.values)}


def _decode_domain(d: dict[str, Any]) -> ValueRange | ValueSet:
    return ValueRange(*d["range"]) if "range" in d else ValueSet(tuple(d["set"]))


# --------------------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def golden() -> dict[str, Any]:
    if os.environ.get("SAFENET_REGEN_GOLDEN"):
        GOLDEN.write_text(json.dumps(_generate(), separators=(",", ":")) + "\n", encoding="utf-8")
    data: dict[str, Any] = json.loads(GOLDEN.read_text(encoding="utf-8"))
    return data


def _same_bits(got: np.ndarray, want: Any) -> bool:
    """Equal bit for bit (so ``-0.0`` is not ``0.0``), NaN where NaN (JSON keeps no NaN payload)."""
    w = np.asarray(want, dtype=np.float64)
    if got.shape != w.shape or got.dtype != np.float64:
        return False
    nan = np.isnan(got)
    return bool((nan == np.isnan(w)).all()) and got[~nan].tobytes() == w[~nan].tobytes()


def test_golden_covers_every_operator(golden: dict[str, Any]) -> None:
    texts = " ".join(c["formula"] for c in golden["offline"])
    for needle in ("G", "F", "U", "X", "⇒", "⇔", "⊕", "¬", "∧", "∨", "abs(", "true", "false", "*"):
        assert needle in texts, needle
    assert len(golden["offline"]) == OFFLINE_CASES and len(golden["prefix"]) == PREFIX_CASES
    statuses = {s for c in golden["prefix"] for s in c["statuses"]}
    assert statuses == {"satisfied", "violated", "open"}


def test_offline_values_are_unchanged(golden: dict[str, Any]) -> None:
    for case in golden["offline"]:
        f = parse(case["formula"])
        trace = {s: np.asarray(v, dtype=np.float64) for s, v in case["trace"].items()}
        rob = robustness_signal(f, trace)
        assert _same_bits(rob, case["robustness"]), case["formula"]
        sat = satisfaction_signal(f, trace)
        assert sat.dtype == np.bool_ and sat.astype(int).tolist() == case["satisfied"], case["formula"]
        # One step at a time goes through the pruned evaluation (each slot only where read).
        for t in range(rob.shape[1]):
            assert _same_bits(robustness(f, trace, t=t), case["robustness_at"][t]), (case["formula"], t)
            assert satisfied(f, trace, t=t).astype(int).tolist() == case["satisfied_at"][t]


def test_every_subformula_signal_is_unchanged(golden: dict[str, Any]) -> None:
    for case in golden["offline"]:
        mon = Monitor(parse(case["formula"]))
        trace = {s: np.asarray(v, dtype=np.float64) for s, v in case["trace"].items()}
        got = mon.run(trace, boolean=False)
        assert len(got) == len(case["slots"])
        for sig, want in zip(got, case["slots"], strict=True):
            assert _same_bits(np.ascontiguousarray(sig), want), case["formula"]
        booleans = [sig.astype(int).tolist() for sig in mon.run(trace, boolean=True)]
        assert booleans == case["slot_booleans"], case["formula"]


def test_prefix_statuses_are_unchanged(golden: dict[str, Any]) -> None:
    for case in golden["prefix"]:
        fs = [parse(text) for text in case["formulas"]]
        bounds = {s: [_decode_domain(d) for d in ds] for s, ds in case["bounds"].items()}
        length = tuple(case["length"]) if isinstance(case["length"], list) else case["length"]
        got = PrefixMonitor(fs).statuses(case["known"], length=length, bounds=bounds)
        assert list(got) == case["statuses"], case

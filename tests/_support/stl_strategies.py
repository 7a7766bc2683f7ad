"""Hypothesis strategies for random formulas and integer-valued traces."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from safenet_core.stl import (
    Always,
    And,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Implies,
    Interval,
    Next,
    Not,
    Or,
    Until,
    Var,
)

SIGNALS = ("x", "y")


@st.composite
def intervals(draw: st.DrawFn, *, allow_half_open: bool = True) -> Interval:
    kind = draw(
        st.sampled_from(["default", "bounded", "half"] if allow_half_open else ["default", "bounded"])
    )
    if kind == "default":
        return Interval()
    lo = draw(st.integers(0, 6))
    if kind == "half":
        return Interval(lo, None)
    return Interval(lo, lo + draw(st.integers(0, 8)))


def atoms() -> st.SearchStrategy[Formula]:
    term = st.one_of(st.sampled_from(SIGNALS).map(Var), st.integers(-3, 3).map(Const))
    return st.builds(Compare, st.sampled_from(list(CmpOp)), st.sampled_from(SIGNALS).map(Var), term)


def formulas(*, allow_half_open: bool = True, max_leaves: int = 12) -> st.SearchStrategy[Formula]:
    """Random formulas over signals x, y with every operator, bounded and unbounded, nested."""
    iv = intervals(allow_half_open=allow_half_open)

    def extend(children: st.SearchStrategy[Formula]) -> st.SearchStrategy[Formula]:
        pair = st.tuples(children, children)
        return st.one_of(
            children.map(Not),
            st.lists(children, min_size=2, max_size=3).map(lambda xs: And(tuple(xs))),
            st.lists(children, min_size=2, max_size=3).map(lambda xs: Or(tuple(xs))),
            pair.map(lambda p: Implies(*p)),
            st.builds(Always, children, iv),
            st.builds(Eventually, children, iv),
            children.map(Next),
            st.builds(lambda p, i: Until(p[0], p[1], i), pair, iv),
        )

    return st.recursive(atoms(), extend, max_leaves=max_leaves)


@st.composite
def traces(draw: st.DrawFn, *, min_len: int = 1, max_len: int = 14, n: int = 1) -> dict[str, np.ndarray]:
    """Integer-valued traces (the domains' case: ties and equality atoms happen often)."""
    length = draw(st.integers(min_len, max_len))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    shape = (n, length) if n > 1 else (length,)
    return {s: rng.integers(-3, 4, size=shape).astype(float) for s in SIGNALS}

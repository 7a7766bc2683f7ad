"""Hypothesis strategies for random formulas and integer-valued traces."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from safenet_core.stl import (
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
    Mul,
    Neg,
    Next,
    Not,
    Or,
    Prop,
    Sub,
    Term,
    Until,
    Var,
    Xor,
    signals,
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


def constants() -> st.SearchStrategy[Const]:
    """Small constants, negative ones and a non-integer among them (printing, `-2` vs `-(2)`)."""
    return st.one_of(st.integers(-3, 3), st.sampled_from([0.5, -1.5])).map(Const)


def terms(names: tuple[str, ...] = SIGNALS, *, max_leaves: int = 4) -> st.SearchStrategy[Term]:
    """Arithmetic terms: signals and constants under ``-``, ``+``, ``-``, ``*`` by a constant, ``abs``."""
    leaves: st.SearchStrategy[Term] = st.one_of(st.sampled_from(names).map(Var), constants())

    def extend(children: st.SearchStrategy[Term]) -> st.SearchStrategy[Term]:
        pair = st.tuples(children, children)
        # Mul needs a signal-free side: a constant (or a constant-only term) on the left or right.
        scale = st.tuples(st.one_of(constants(), st.builds(Neg, constants())), children, st.booleans())
        return st.one_of(
            children.map(Neg),
            children.map(Abs),
            pair.map(lambda p: Add(*p)),
            pair.map(lambda p: Sub(*p)),
            scale.map(lambda s: Mul(s[0], s[1]) if s[2] else Mul(s[1], s[0])),
        )

    return st.recursive(leaves, extend, max_leaves=max_leaves)


def atoms(
    names: tuple[str, ...] = SIGNALS, *, arithmetic: bool = False, propositions: bool = False
) -> st.SearchStrategy[Formula]:
    """Comparisons ``signal op term`` (the domains' shape); with ``arithmetic`` also term vs term,
    with ``propositions`` bare signals (``G a``)."""
    term = st.one_of(st.sampled_from(names).map(Var), st.integers(-3, 3).map(Const))
    simple = st.builds(Compare, st.sampled_from(list(CmpOp)), st.sampled_from(names).map(Var), term)
    kinds: list[st.SearchStrategy[Formula]] = [simple]
    if arithmetic:
        # At least one signal per atom: a formula that reads none is evaluated on a one-step trace.
        general = st.builds(Compare, st.sampled_from(list(CmpOp)), terms(names), terms(names))
        kinds.append(general.filter(lambda c: bool(signals(c))))
    if propositions:
        kinds.append(st.sampled_from(names).map(Prop))
    return st.one_of(*kinds)


def formulas(
    *,
    allow_half_open: bool = True,
    max_leaves: int = 12,
    names: tuple[str, ...] = SIGNALS,
    arithmetic: bool = False,
    propositions: bool = False,
    equivalences: bool = False,
) -> st.SearchStrategy[Formula]:
    """Random formulas over signals ``names`` with every operator, bounded and unbounded, nested.

    The forms added later (arithmetic terms, bare signals, ``⇔``/``⊕``) are opt-in, so that a
    consumer that does not handle them yet (the prefix monitor) keeps its properties on the
    forms it does.

    Args:
        allow_half_open: Include ``[a,∞)`` windows (RTAMT has none).
        max_leaves: Size bound of the formula tree.
        names: Signal names (letters such as ``G``, ``F``, ``U`` exercise the parser's rules).
        arithmetic: Include comparisons between arithmetic terms.
        propositions: Include bare signals as formulas.
        equivalences: Include ``⇔`` and ``⊕``.
    """
    iv = intervals(allow_half_open=allow_half_open)

    def extend(children: st.SearchStrategy[Formula]) -> st.SearchStrategy[Formula]:
        pair = st.tuples(children, children)
        binary = [pair.map(lambda p: Iff(*p)), pair.map(lambda p: Xor(*p))] if equivalences else []
        return st.one_of(
            *binary,
            children.map(Not),
            st.lists(children, min_size=2, max_size=3).map(lambda xs: And(tuple(xs))),
            st.lists(children, min_size=2, max_size=3).map(lambda xs: Or(tuple(xs))),
            pair.map(lambda p: Implies(*p)),
            st.builds(Always, children, iv),
            st.builds(Eventually, children, iv),
            children.map(Next),
            st.builds(lambda p, i: Until(p[0], p[1], i), pair, iv),
        )

    return st.recursive(
        atoms(names, arithmetic=arithmetic, propositions=propositions), extend, max_leaves=max_leaves
    )


@st.composite
def traces(draw: st.DrawFn, *, min_len: int = 1, max_len: int = 14, n: int = 1) -> dict[str, np.ndarray]:
    """Integer-valued traces (the domains' case: ties and equality atoms happen often)."""
    length = draw(st.integers(min_len, max_len))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    shape = (n, length) if n > 1 else (length,)
    return {s: rng.integers(-3, 4, size=shape).astype(float) for s in SIGNALS}


def all_formulas(
    *, allow_half_open: bool = True, max_leaves: int = 12, equivalences: bool = True
) -> st.SearchStrategy[Formula]:
    """:func:`formulas` with every opt-in form switched on (the STL core's own properties)."""
    return formulas(
        allow_half_open=allow_half_open,
        max_leaves=max_leaves,
        arithmetic=True,
        propositions=True,
        equivalences=equivalences,
    )

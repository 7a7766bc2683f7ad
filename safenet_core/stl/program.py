"""The one STL compiler: a formula tree to a flat program that every evaluator runs.

Both evaluators read the same program: the offline semantics (:mod:`safenet_core.stl.semantics`,
robustness and Boolean over numpy batches) and the three-valued prefix monitor
(:mod:`safenet_core.stl.online`, must/may bit sets). A program is a tuple of :class:`Instr` in
dependency order (operands before the operators that read them); an instruction's *slot* is its
index, and an evaluator fills one value per slot. Equal subtrees, within a formula and across the
formulas of one program, compile to one instruction, so a shared atom is evaluated once.

A bare signal ``a`` (:class:`~safenet_core.stl.formula.Prop`) compiles to the atom ``a > 0``: the
Boolean semantics is the same by definition, and so is the robustness, bit for bit (``v - 0.0``
is ``v`` for every float, ``-0.0`` included).

Each evaluator maps every :class:`Op` to its kernel with a ``match`` that ends in
``assert_never``, so mypy refuses an evaluator that misses an operator.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

from safenet_core.errors import FormulaError
from safenet_core.stl.formula import (
    UNBOUNDED,
    Always,
    And,
    BoolConst,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Iff,
    Implies,
    Interval,
    Next,
    Not,
    Or,
    Prop,
    Until,
    Var,
    Xor,
    signals,
)

__all__ = ["Instr", "Op", "Program", "compile_program"]


class Op(enum.IntEnum):
    """What an instruction computes. Values are 0, 1, … so that evaluators index kernel tables."""

    CONST = 0  # true or false everywhere (Instr.value)
    ATOM = 1  # a comparison of terms (Instr.atom)
    NOT = 2
    AND = 3  # n-ary
    OR = 4  # n-ary
    IMPLIES = 5
    IFF = 6
    XOR = 7
    ALWAYS = 8  # G over Instr.interval
    EVENTUALLY = 9  # F over Instr.interval
    NEXT = 10
    UNTIL = 11  # args (φ, ψ) over Instr.interval


@dataclass(frozen=True, slots=True)
class Instr:
    """One instruction: an operator, the slots of its operands and its own data.

    Attributes:
        op: The operator.
        args: Operand slots, in the formula's order (``φ, ψ`` for until).
        interval: The window of ``ALWAYS``/``EVENTUALLY``/``UNTIL`` (unread by the other ops).
        atom: The comparison of an ``ATOM``.
        value: The truth value of a ``CONST``.
    """

    op: Op
    args: tuple[int, ...] = ()
    interval: Interval = UNBOUNDED
    atom: Compare | None = None
    value: bool = False


@dataclass(frozen=True, slots=True, eq=False)
class Program:
    """Formulas compiled together (compared and hashed by identity: evaluators cache per program,
    and :func:`compile_program` returns one program per distinct tuple of formulas).

    Attributes:
        instrs: The instructions in dependency order.
        roots: The slot of each compiled formula, in order.
        slots: Every subformula's slot.
        signals: The signals the formulas read.
        frees: Per instruction, the slots it is the last reader of (their values are dead after it).
    """

    instrs: tuple[Instr, ...]
    roots: tuple[int, ...]
    slots: Mapping[Formula, int]
    signals: frozenset[str]
    frees: tuple[tuple[int, ...], ...]


_ZERO = Const(0)


@lru_cache(maxsize=4096)
def compile_program(formulas: tuple[Formula, ...]) -> Program:
    """Compile formulas into one program (cached: equal formulas share a program).

    Args:
        formulas: The formulas, at least one.

    Raises:
        FormulaError: A node that is not a formula (names its type).
    """
    slots: dict[Formula, int] = {}
    instrs: list[Instr] = []

    def emit(f: Formula) -> int:
        # A node's hash walks its whole subtree: looked up once here and stored once below.
        known = slots.get(f)
        if known is not None:
            return known
        match f:
            case BoolConst(value=v):
                ins = Instr(Op.CONST, value=v)
            case Compare():
                ins = Instr(Op.ATOM, atom=f)
            case Prop(name=name):
                ins = Instr(Op.ATOM, atom=Compare(CmpOp.GT, Var(name), _ZERO))
            case Not(arg=g):
                ins = Instr(Op.NOT, (emit(g),))
            case Next(arg=g):
                ins = Instr(Op.NEXT, (emit(g),))
            case And(args=gs):
                ins = Instr(Op.AND, tuple(emit(g) for g in gs))
            case Or(args=gs):
                ins = Instr(Op.OR, tuple(emit(g) for g in gs))
            case Implies(left=a, right=b):
                ins = Instr(Op.IMPLIES, (emit(a), emit(b)))
            case Iff(left=a, right=b):
                ins = Instr(Op.IFF, (emit(a), emit(b)))
            case Xor(left=a, right=b):
                ins = Instr(Op.XOR, (emit(a), emit(b)))
            case Always(arg=g, interval=iv):
                ins = Instr(Op.ALWAYS, (emit(g),), iv)
            case Eventually(arg=g, interval=iv):
                ins = Instr(Op.EVENTUALLY, (emit(g),), iv)
            case Until(left=a, right=b, interval=iv):
                ins = Instr(Op.UNTIL, (emit(a), emit(b)), iv)
            case _:
                raise FormulaError(
                    f"the STL compiler does not know the formula node {type(f).__name__}: "
                    "add it to safenet_core.stl.program and to every evaluator"
                )
        slot = slots[f] = len(instrs)
        instrs.append(ins)
        return slot

    roots = tuple(emit(f) for f in formulas)
    last_use = {slot: i for i, ins in enumerate(instrs) for slot in ins.args}
    frees = tuple(tuple(sorted({s for s in ins.args if last_use[s] == i})) for i, ins in enumerate(instrs))
    sigs = frozenset(name for f in formulas for name in signals(f))
    return Program(tuple(instrs), roots, slots, sigs, frees)

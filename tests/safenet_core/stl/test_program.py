"""The one compiler both evaluators run: program shape, sharing, and what it refuses."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from stl_strategies import all_formulas

from safenet_core.errors import FormulaError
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
    Or,
    Until,
    Var,
    parse,
    signals,
)
from safenet_core.stl.program import Instr, Op, compile_program


def test_op_values_index_the_kernel_tables() -> None:
    # The evaluators index tuples of kernels by an op's value.
    assert [op.value for op in Op] == list(range(len(Op)))


def test_a_formula_compiles_to_typed_instructions_in_dependency_order() -> None:
    atom = Compare(CmpOp.GT, Var("x"), Const(1))
    f = And((Always(atom, Interval(0, 3)), Until(Compare.of("y", "<=", 2), Next(atom), Interval(1, 4))))
    p = compile_program((f,))
    ops = [ins.op for ins in p.instrs]
    assert ops == [Op.ATOM, Op.ALWAYS, Op.ATOM, Op.NEXT, Op.UNTIL, Op.AND]
    assert p.instrs[0] == Instr(Op.ATOM, atom=atom)
    assert p.instrs[1] == Instr(Op.ALWAYS, (0,), Interval(0, 3))
    # x > 1 is read twice and compiled once; until's operands are (φ, ψ) in that order.
    assert p.instrs[3].args == (0,)
    assert p.instrs[4] == Instr(Op.UNTIL, (2, 3), Interval(1, 4))
    assert p.instrs[5].args == (1, 4)
    assert p.roots == (5,) and p.slots[f] == 5 and p.slots[atom] == 0
    assert p.signals == frozenset({"x", "y"})
    # Each slot is freed by its last reader: x > 1 after X reads it, not after G.
    assert p.frees == ((), (), (), (0,), (2, 3), (1, 4))


def test_formulas_compiled_together_share_subformulas() -> None:
    x1 = Compare.of("x", "==", 1)
    shared = Eventually(x1, Interval(0, 5))
    a, b = Or((shared, Compare.of("y", ">", 0))), Always(Implies(x1, shared))
    p = compile_program((a, b))
    assert sum(ins.op is Op.EVENTUALLY for ins in p.instrs) == 1
    assert p.slots[shared] in p.instrs[p.roots[0]].args
    assert p.roots == (p.slots[a], p.slots[b]) and p.roots[1] == len(p.instrs) - 1


def test_a_bare_signal_is_the_atom_signal_above_zero() -> None:
    p = compile_program((parse("G a"),))
    assert p.instrs[0] == Instr(Op.ATOM, atom=Compare(CmpOp.GT, Var("a"), Const(0)))
    assert p.signals == frozenset({"a"})


def test_constants_keep_their_value() -> None:
    p = compile_program((parse("true ∨ false"),))
    assert [(ins.op, ins.value) for ins in p.instrs] == [(Op.CONST, True), (Op.CONST, False), (Op.OR, False)]
    assert p.signals == frozenset()


def test_a_node_that_is_no_formula_is_refused_by_name() -> None:
    with pytest.raises(FormulaError, match="does not know the formula node int"):
        compile_program((3,))  # type: ignore[arg-type]


@settings(max_examples=200, deadline=None)
@given(st.lists(all_formulas(), min_size=1, max_size=3))
def test_every_program_is_well_formed(fs: list[Formula]) -> None:
    p = compile_program(tuple(fs))
    for i, ins in enumerate(p.instrs):
        assert all(0 <= a < i for a in ins.args)  # operands come first
        assert (ins.atom is not None) == (ins.op is Op.ATOM)
        arity = {Op.CONST: 0, Op.ATOM: 0, Op.NOT: 1, Op.NEXT: 1, Op.ALWAYS: 1, Op.EVENTUALLY: 1}
        if ins.op in arity:
            assert len(ins.args) == arity[ins.op]
        elif ins.op in (Op.AND, Op.OR):
            assert len(ins.args) >= 2
        else:
            assert len(ins.args) == 2
    assert len(p.slots) == len(p.instrs)  # one instruction per distinct subformula
    assert [p.slots[f] for f in fs] == list(p.roots)
    assert p.signals == frozenset().union(*(signals(f) for f in fs))
    # Every slot that is read is freed exactly once, by its last reader.
    last_reader = {a: i for i, ins in enumerate(p.instrs) for a in ins.args}
    assert sorted(s for fr in p.frees for s in fr) == sorted(last_reader)
    assert all(s in p.frees[i] for s, i in last_reader.items())

"""STL: the formula tree, its parser and printer, and batched Boolean/robustness semantics.

>>> from safenet_core.stl import parse, evaluate
>>> f = parse("G[0,2](x >= 0) ∧ F[1,3](x = 2)")
>>> evaluate(f, {"x": [0, 1, 2, 3]})
Verdict(satisfied=True, robustness=0.0)
"""

from safenet_core.stl.formula import (
    FALSE,
    TRUE,
    Always,
    And,
    BoolConst,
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
    Term,
    Until,
    Var,
    conjuncts,
    signals,
)
from safenet_core.stl.parser import parse
from safenet_core.stl.printer import Style, to_text
from safenet_core.stl.semantics import (
    Batch,
    Monitor,
    Verdict,
    as_batch,
    evaluate,
    robustness,
    robustness_signal,
    satisfaction_signal,
    satisfied,
)

__all__ = [
    "FALSE",
    "TRUE",
    "Always",
    "And",
    "Batch",
    "BoolConst",
    "CmpOp",
    "Compare",
    "Const",
    "Eventually",
    "Formula",
    "Implies",
    "Interval",
    "Monitor",
    "Next",
    "Not",
    "Or",
    "Style",
    "Term",
    "Until",
    "Var",
    "Verdict",
    "as_batch",
    "conjuncts",
    "evaluate",
    "parse",
    "robustness",
    "robustness_signal",
    "satisfaction_signal",
    "satisfied",
    "signals",
    "to_text",
]

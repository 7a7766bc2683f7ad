"""STL text to formula tree: a tokenizer and a recursive-descent parser.

Accepted spellings (any mix in one formula):

=========  ==========================================
and        ``∧  &  &&  and  /\\``
or         ``∨  |  ||  or  \\/``
not        ``¬  !  ~  not``
implies    ``⇒  →  ->  =>  implies``
iff, xor   ``⇔  ↔  <->  <=>  iff`` and ``⊕  xor``
compare    ``<  <=  ≤  >  >=  ≥  =  ==  ≠  !=  !==``
temporal   ``G F X U`` and ``always eventually next until``; bounds ``[a,b]``, ``_[a,b]``,
           ``[a, b]``, ``[a:b]``, ``[a,inf]``, ``[a,∞)``, ``[0.0, 4.0]`` (whole numbers only)
terms      signals, numbers, ``+  -  *`` (by a constant), unary ``-``, ``abs(…)``
constants  ``true false``, integers and decimals (``3``, ``-2``, ``0.5``, ``1e3``)
=========  ==========================================

Grammar, loosest first (``U`` and ``⇒`` are right-associative; ``⇔`` and ``⊕`` do not chain)::

    equiv   := implies ( (IFF | XOR) implies )?
    implies := or ( IMPLIES implies )?
    or      := and ( OR and )*
    and     := until ( AND until )*
    until   := unary ( UNTIL interval? until )?
    unary   := NOT unary | (G|F) interval? unary | X unary | primary
    primary := "(" equiv ")" | "true" | "false" | sum CMP sum | NAME
    sum     := product ( ("+" | "-") product )*
    product := signed ( "*" signed )*
    signed  := "-" NUMBER | "-" signed | NAME | NUMBER | "abs" "(" sum ")" | "(" sum ")"

A bare ``NAME`` in formula position is a proposition (:class:`~safenet_core.stl.formula.Prop`):
``G a`` means "a > 0 at every step", with RTAMT's robustness (a's value). A parenthesised group
is a term when a comparison or arithmetic operator follows it (``(x + y) * 2 > 3``), a formula
otherwise.

Single letters are common signal names (blocks ``A``-``Z``, ``a``-``z``), so ``G``, ``F``, ``X``
and ``U`` are operators only where the grammar needs one: ``G``/``F``/``X`` are operators when
an operand follows (``G x > 0``, ``G(…)``, ``G -x > 0``, ``G[0,2] …``) and signals otherwise
(``G = 0``, ``G + 1 > 2``, ``x > 0 ∧ G``), and ``U`` is ``until`` exactly when it follows a
complete operand. ``G[1,2](U = 0)`` and ``(R = 0) U (F ≠ 0)`` therefore parse as written. The
words (``and``, ``always``, ``abs`` …) are reserved and cannot name a signal, and so are RTAMT's
operators that SafeNet does not have (``historically once since prev rise fall unless``): they
are refused with a message saying so rather than read as signals.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass
from decimal import Decimal

from safenet_core.errors import FormulaError, ParseError
from safenet_core.stl.formula import (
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
)

__all__ = ["MAX_BOUND", "MAX_CHARS", "MAX_DEPTH", "parse"]


class _K(enum.Enum):
    NAME = "name"
    NUMBER = "number"
    AND = "and"
    OR = "or"
    NOT = "not"
    IMPLIES = "implies"
    IFF = "iff"
    XOR = "xor"
    CMP = "comparison"
    LPAREN = "'('"
    RPAREN = "')'"
    LBRACK = "'['"
    RBRACK = "']'"
    SEP = "','"
    MINUS = "'-'"
    PLUS = "'+'"
    STAR = "'*'"
    INF = "'inf'"
    EOF = "end of input"


@dataclass(frozen=True, slots=True)
class _Tok:
    kind: _K
    text: str
    pos: int
    cmp: CmpOp | None = None


# Longest spellings first so that '&&' wins over '&' and '!==' over '!='.
_SYMBOLS: list[tuple[str, _K, CmpOp | None]] = [
    ("<->", _K.IFF, None),
    ("<=>", _K.IFF, None),
    ("!==", _K.CMP, CmpOp.NE),
    ("&&", _K.AND, None),
    ("/\\", _K.AND, None),
    ("||", _K.OR, None),
    ("\\/", _K.OR, None),
    ("->", _K.IMPLIES, None),
    ("=>", _K.IMPLIES, None),
    ("<=", _K.CMP, CmpOp.LE),
    (">=", _K.CMP, CmpOp.GE),
    ("==", _K.CMP, CmpOp.EQ),
    ("!=", _K.CMP, CmpOp.NE),
    ("∧", _K.AND, None),
    ("&", _K.AND, None),
    ("∨", _K.OR, None),
    ("|", _K.OR, None),
    ("¬", _K.NOT, None),
    ("!", _K.NOT, None),
    ("~", _K.NOT, None),
    ("⇔", _K.IFF, None),
    ("↔", _K.IFF, None),
    ("⊕", _K.XOR, None),
    ("⇒", _K.IMPLIES, None),
    ("→", _K.IMPLIES, None),
    ("≤", _K.CMP, CmpOp.LE),
    ("≥", _K.CMP, CmpOp.GE),
    ("≠", _K.CMP, CmpOp.NE),
    ("<", _K.CMP, CmpOp.LT),
    (">", _K.CMP, CmpOp.GT),
    ("=", _K.CMP, CmpOp.EQ),
    ("(", _K.LPAREN, None),
    (")", _K.RPAREN, None),
    ("[", _K.LBRACK, None),
    ("]", _K.RBRACK, None),
    (",", _K.SEP, None),
    (":", _K.SEP, None),
    ("-", _K.MINUS, None),
    ("+", _K.PLUS, None),
    ("*", _K.STAR, None),
    ("∞", _K.INF, None),
]

_WORDS = {
    "and": _K.AND,
    "or": _K.OR,
    "not": _K.NOT,
    "implies": _K.IMPLIES,
    "iff": _K.IFF,
    "xor": _K.XOR,
    "inf": _K.INF,
}
_PAST_TIME = (
    "past-time operators are not part of SafeNet's STL; a specification is read forward from "
    "step 0, with G, F, U and X"
)
# RTAMT operators SafeNet does not have: refused wherever they appear, with why.
_UNSUPPORTED_WORDS = {
    "historically": _PAST_TIME,
    "once": _PAST_TIME,
    "since": _PAST_TIME,
    "prev": _PAST_TIME,
    "rise": f"{_PAST_TIME}; for a rise at the next step write ¬a ∧ X a",
    "fall": f"{_PAST_TIME}; for a fall at the next step write a ∧ X ¬a",
    "unless": "a weak until; write (φ U ψ) ∨ G φ",
}
# RTAMT's one-letter spellings of those, refused where they are used as operators (they are
# signal names elsewhere): prefix ones before '(' or '[', infix ones between two operands.
_UNSUPPORTED_PREFIX_LETTERS = {"H": "historically", "O": "once", "Y": "prev"}
_UNSUPPORTED_INFIX_LETTERS = {"S": "since", "W": "unless"}
# Functions RTAMT has on terms; here terms stay linear.
_UNSUPPORTED_FUNCTIONS = frozenset({"sqrt", "exp", "pow"})
_TIME_UNITS = frozenset({"s", "ms", "us", "ns", "ps"})

# Words that are operators or constants wherever they appear; never signal names.
_RESERVED = frozenset(
    {*_WORDS, *_UNSUPPORTED_WORDS, "true", "false", "always", "eventually", "next", "until", "abs"}
)

_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
# ASCII digits only: `\d` would read Arabic-Indic or fullwidth digits as numbers.
_NUMBER_RE = re.compile(r"(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")

MAX_DEPTH = 100
"""How deep operators and parentheses may nest; deeper text is refused (a ParseError), not recursed into.

Counted: each prefix operator (¬ G F X), the right side of each ``U`` and ``⇒``, and each pair of
parentheses except those around a single comparison or bare signal; inside terms, each
parenthesis, ``abs`` and unary ``-``, and separately the height of each term. The canonical text
of a formula nests exactly as deep, so ``parse(to_text(f)) == f`` holds for every formula that
parses.
"""

MAX_BOUND = 10**9
"""The largest interval bound, in steps."""

MAX_CHARS = 20_000
"""The longest formula text; the paper's specifications are a few hundred characters."""

_PREFIX_G = frozenset({"G", "G_", "always"})
_PREFIX_F = frozenset({"F", "F_", "eventually"})
_PREFIX_X = frozenset({"X", "next"})
_INFIX_U = frozenset({"U", "U_", "until"})
# The letter spellings, which may also name signals, and the reserved words.
_PREFIX_ANY = frozenset({"G", "G_", "F", "F_", "X"})
_OPERATOR_WORDS = frozenset({"always", "eventually", "next"})
# Tokens that can begin the operand of a prefix operator (or its interval).
_OPERAND_START = frozenset({_K.NAME, _K.NUMBER, _K.MINUS, _K.LPAREN, _K.NOT, _K.LBRACK})


# One pass of one regex per token: whitespace, a name, a number, or a symbol (longest first).
_TOKEN_RE = re.compile(
    rf"(\s+)|({_NAME_RE.pattern})|({_NUMBER_RE.pattern})|({'|'.join(re.escape(t) for t, _, _ in _SYMBOLS)})"
)
_SYMBOL_KIND = {text: (kind, cmp) for text, kind, cmp in _SYMBOLS}


def _tokenize(src: str) -> list[_Tok]:
    if len(src) > MAX_CHARS:
        raise _error(src, MAX_CHARS, f"the formula is longer than {MAX_CHARS:,} characters")
    toks: list[_Tok] = []
    i, n = 0, len(src)
    while i < n:
        m = _TOKEN_RE.match(src, i)
        if m is None:
            if src[i] == "/":
                raise _error(src, i, "division is not supported; multiply by a constant (x * 0.5)")
            raise _error(src, i, f"unexpected character {src[i]!r}")
        _space, name, number, symbol = m.groups()
        if name is not None:
            if name in _UNSUPPORTED_WORDS:
                raise _error(src, i, f"`{name}` is not supported ({_UNSUPPORTED_WORDS[name]})")
            toks.append(_Tok(_WORDS.get(name, _K.NAME), name, i))
        elif number is not None:
            toks.append(_Tok(_K.NUMBER, number, i))
        elif symbol is not None:
            kind, cmp = _SYMBOL_KIND[symbol]
            toks.append(_Tok(kind, symbol, i, cmp))
        i = m.end()
    toks.append(_Tok(_K.EOF, "", n))
    return toks


def _error(src: str, pos: int, message: str) -> ParseError:
    line = src.count("\n", 0, pos) + 1
    column = pos - (src.rfind("\n", 0, pos) + 1) + 1
    return ParseError(message, line=line, column=column, source=src)


def _describe(t: _Tok) -> str:
    return "end of input" if t.kind is _K.EOF else repr(t.text)


class _Parser:
    def __init__(self, src: str) -> None:
        self.src = src
        self.toks = _tokenize(src)
        self.i = 0
        self.depth = 0
        # Matching ')' of every '(' (by token index), so that lookahead can skip a group in O(1).
        self.match: dict[int, int] = {}
        opened: list[int] = []
        for k, t in enumerate(self.toks):
            if t.kind is _K.LPAREN:
                opened.append(k)
            elif t.kind is _K.RPAREN and opened:
                self.match[opened.pop()] = k

    def nest(self, at: _Tok) -> None:
        """Enter one level of nesting; refuse past :data:`MAX_DEPTH` (the parser recurses per level)."""
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise self.fail(
                f"the formula nests deeper than {MAX_DEPTH} levels of parentheses and operators", at
            )

    def tall(self, height: int, at: _Tok) -> int:
        """Check a term's height (operators stacked on one path) against :data:`MAX_DEPTH`."""
        if height > MAX_DEPTH:
            raise self.fail(f"the term nests deeper than {MAX_DEPTH} levels of arithmetic", at)
        return height

    # -- helpers

    @property
    def tok(self) -> _Tok:
        return self.toks[self.i]

    def peek(self, k: int = 1) -> _Tok:
        return self.toks[min(self.i + k, len(self.toks) - 1)]

    def advance(self) -> _Tok:
        t = self.toks[self.i]
        self.i = min(self.i + 1, len(self.toks) - 1)
        return t

    def fail(self, message: str, tok: _Tok | None = None) -> ParseError:
        return _error(self.src, (tok or self.tok).pos, message)

    def expect(self, kind: _K, what: str) -> _Tok:
        if self.tok.kind is not kind:
            raise self.fail(f"expected {what}, found {_describe(self.tok)}")
        return self.advance()

    def is_word(self, t: _Tok, words: frozenset[str]) -> bool:
        return t.kind is _K.NAME and t.text in words

    def is_prefix_operator(self, k: int) -> bool:
        """Whether the name at token k is ``G``/``F``/``X`` used as an operator.

        It is when an operand (or an interval) can follow: ``G x > 0``, ``G(…)``, ``G ¬…``,
        ``G -x > 0``, ``G[0,2] …``. Before anything else (``G = 0``, ``F + 1 > 2``, ``x ∧ G``) the
        letter is a signal.
        """
        t = self.toks[k]
        return t.kind is _K.NAME and t.text in _PREFIX_ANY and self.toks[k + 1].kind in _OPERAND_START

    def term_end(self, k: int) -> int | None:
        """Index just past the term that starts at token k, judged by its shape; None if none does.

        Parenthesised groups are skipped whole (whatever they hold), so each token is looked at
        a bounded number of times over a whole parse.
        """
        toks = self.toks
        if self.is_prefix_operator(k):
            return None
        while True:
            while toks[k].kind is _K.MINUS:
                k += 1
            t = toks[k]
            if t.kind is _K.NUMBER:
                k += 1
            elif t.kind is _K.LPAREN or (t.text == "abs" and toks[k + 1].kind is _K.LPAREN):
                close = self.match.get(k if t.kind is _K.LPAREN else k + 1)
                if close is None:
                    return None
                k = close + 1
            elif t.kind is _K.NAME and t.text not in _RESERVED:
                k += 1
            else:
                return None
            if toks[k].kind not in (_K.PLUS, _K.MINUS, _K.STAR):
                return k
            k += 1

    def parenthesised_atom(self, k: int) -> bool:
        """Whether the group opening at token k holds one comparison, signal or ``true``/``false``."""
        k += 1
        if self.toks[k].text in ("true", "false") and self.toks[k + 1].kind is _K.RPAREN:
            return True
        end = self.term_end(k)
        if end == k + 1 and self.toks[k].kind is _K.NAME and self.toks[end].kind is _K.RPAREN:
            return True  # (a): a proposition
        if end is None or self.toks[end].kind is not _K.CMP:
            return False
        end = self.term_end(end + 1)
        return end is not None and self.toks[end].kind is _K.RPAREN

    # -- grammar

    def parse(self) -> Formula:
        if self.tok.kind is _K.EOF:
            raise self.fail("empty formula")
        f = self.equiv()
        if self.tok.kind is not _K.EOF:
            if self.tok.kind is _K.RPAREN:
                raise self.fail("unmatched ')'")
            self.refuse_infix_letter()
            raise self.fail(f"unexpected {_describe(self.tok)} after a complete formula")
        return f

    def refuse_infix_letter(self) -> None:
        """After a complete operand: RTAMT's ``S``/``W`` between two operands get their own error."""
        t = self.tok
        if t.kind is _K.NAME and t.text in _UNSUPPORTED_INFIX_LETTERS and self.peek().kind in _OPERAND_START:
            word = _UNSUPPORTED_INFIX_LETTERS[t.text]
            raise self.fail(f"`{t.text}` (RTAMT's {word}) is not supported ({_UNSUPPORTED_WORDS[word]})")

    def equiv(self) -> Formula:
        left = self.implies()
        if self.tok.kind not in (_K.IFF, _K.XOR):
            return left
        op = self.advance()
        right = self.implies()
        if self.tok.kind in (_K.IFF, _K.XOR):
            raise self.fail("⇔ and ⊕ do not chain; add parentheses, e.g. (a ⇔ b) ⇔ c")
        return Iff(left, right) if op.kind is _K.IFF else Xor(left, right)

    def implies(self) -> Formula:
        left = self.or_()
        if self.tok.kind is _K.IMPLIES:
            self.nest(self.advance())
            right = self.implies()
            self.depth -= 1
            return Implies(left, right)
        return left

    def or_(self) -> Formula:
        args = [self.and_()]
        while self.tok.kind is _K.OR:
            self.advance()
            args.append(self.and_())
        return args[0] if len(args) == 1 else Or(tuple(args))

    def and_(self) -> Formula:
        args = [self.until()]
        while self.tok.kind is _K.AND:
            self.advance()
            args.append(self.until())
        return args[0] if len(args) == 1 else And(tuple(args))

    def until(self) -> Formula:
        left = self.unary()
        if self.is_word(self.tok, _INFIX_U):
            op = self.advance()
            interval = self.interval(op)
            self.nest(op)
            right = self.until()
            self.depth -= 1
            return Until(left, right, interval)
        return left

    def unary(self) -> Formula:
        t = self.tok
        if t.kind is _K.NOT:
            self.advance()
            return Not(self.operand(t))
        if self.is_prefix_operator(self.i):
            self.advance()
            if t.text in _PREFIX_X:
                if self.tok.kind is _K.LBRACK:
                    raise self.fail("X (next) takes no interval; write F[k,k] for 'at step k'")
                return Next(self.operand(t))
            interval = self.interval(t)
            arg = self.operand(t)
            return Always(arg, interval) if t.text in _PREFIX_G else Eventually(arg, interval)
        if t.kind is _K.NAME and t.text in _OPERATOR_WORDS and self.peek().kind is not _K.CMP:
            self.advance()
            if t.text == "next":
                if self.tok.kind is _K.LBRACK:
                    raise self.fail("X (next) takes no interval; write F[k,k] for 'at step k'")
                return Next(self.operand(t))
            interval = self.interval(t)
            arg = self.operand(t)
            return Always(arg, interval) if t.text == "always" else Eventually(arg, interval)
        return self.primary()

    def operand(self, op: _Tok) -> Formula:
        if self.tok.kind not in _OPERAND_START:
            raise self.fail(f"expected a formula after {op.text!r}, found {_describe(self.tok)}")
        self.nest(op)
        f = self.unary()
        self.depth -= 1
        return f

    def interval(self, op: _Tok) -> Interval:
        if self.tok.kind is not _K.LBRACK:
            if op.text.endswith("_"):
                raise self.fail(f"expected '[' after {op.text!r}")
            return Interval()
        open_ = self.advance()
        lo_tok = self.tok
        lo = self.int_bound()
        self.expect(_K.SEP, "',' between the interval bounds")
        hi_tok = self.tok
        hi = self.upper_bound()
        if self.tok.kind is _K.RPAREN and hi is None:
            self.advance()  # [a,∞) is fine
        else:
            self.expect(_K.RBRACK, "']' to close the interval")
        if hi is not None and hi < lo:
            raise self.fail(f"interval [{lo},{hi}] ends before it starts", hi_tok)
        try:
            return Interval(lo, hi)
        except FormulaError as e:  # pragma: no cover - bounds are checked above
            raise self.fail(str(e), lo_tok or open_) from None

    def upper_bound(self) -> int | None:
        if self.tok.kind is _K.INF:
            self.advance()
            return None
        return self.int_bound()

    def int_bound(self) -> int:
        t = self.tok
        if t.kind is _K.MINUS:
            raise self.fail("interval bounds must be non-negative")
        if t.kind is not _K.NUMBER:
            raise self.fail(f"expected an integer interval bound, found {_describe(t)}")
        shown = t.text if len(t.text) <= 20 else t.text[:20] + "…"
        # Exact decimal arithmetic: 4.0 and 4e0 are whole, 4.0000000000000001 is not.
        value = Decimal(t.text)
        if value != value.to_integral_value():
            raise self.fail(f"interval bound {shown} is not a whole number; bounds count steps")
        if value.adjusted() > len(str(MAX_BOUND)) or value > MAX_BOUND:
            raise self.fail(f"interval bound {shown} is too large (at most {MAX_BOUND:,} steps)")
        self.advance()
        if self.tok.kind is _K.NAME and self.tok.text in _TIME_UNITS:
            raise self.fail(f"time units are not supported ({self.tok.text!r}); bounds count steps")
        return int(value)

    def primary(self) -> Formula:
        t = self.tok
        end = self.term_end(self.i)
        if end is not None and self.toks[end].kind is _K.CMP:
            return self.comparison()
        if t.kind is _K.LPAREN:
            self.advance()
            if self.tok.kind is _K.RPAREN:
                raise self.fail("empty parentheses")
            # Parentheses around a single comparison cannot nest further; not counting them keeps
            # the limit closed under printing (the printer adds exactly those: G(x = 0)).
            counted = not self.parenthesised_atom(self.i - 1)
            if counted:
                self.nest(t)
            f = self.equiv()
            self.depth -= counted
            self.close(t)
            return f
        if t.kind is _K.NAME and t.text in ("true", "false") and self.peek().kind is not _K.CMP:
            self.advance()
            return TRUE if t.text == "true" else FALSE
        if end == self.i + 1 and t.kind is _K.NAME:
            self.refuse_call(t)
            self.advance()
            return Prop(t.text)
        self.sum()
        written = self.src[t.pos : self.tok.pos].strip()
        raise self.fail(f"expected a comparison operator after `{written}`, found {_describe(self.tok)}")

    def refuse_call(self, name: _Tok) -> None:
        """A signal name directly followed by ``(`` or ``[``: an operator or function we lack."""
        nxt = self.peek()
        if nxt.kind not in (_K.LPAREN, _K.LBRACK):
            return
        if name.text in _UNSUPPORTED_PREFIX_LETTERS:
            word = _UNSUPPORTED_PREFIX_LETTERS[name.text]
            raise self.fail(
                f"`{name.text}` (RTAMT's {word}) is not supported ({_UNSUPPORTED_WORDS[word]})", name
            )
        if name.text in _UNSUPPORTED_FUNCTIONS:
            raise self.fail(
                f"`{name.text}` is not supported (terms are linear: +, -, * by a constant, and abs(…))", name
            )
        if nxt.kind is _K.LPAREN:
            raise self.fail(f"{name.text!r} is a signal, not a function (the one function is abs(…))", nxt)

    def close(self, open_: _Tok) -> None:
        """Consume the ``)`` that closes ``open_``."""
        if self.tok.kind is _K.RPAREN:
            self.advance()
            return
        self.refuse_infix_letter()
        if self.tok.kind is _K.EOF:
            raise self.fail(
                f"expected ')' to close the '(' at column {self._column(open_)}, found end of input"
            )
        raise self.fail(f"expected ')' or an operator, found {_describe(self.tok)}")

    def comparison(self) -> Compare:
        left, _ = self.sum()
        if self.tok.kind is not _K.CMP:
            raise self.fail(f"expected a comparison operator, found {_describe(self.tok)}")
        op = self.advance()
        right, _ = self.sum()
        if self.tok.kind is _K.CMP:
            raise self.fail("chained comparisons are not supported; join them with ∧ (e.g. 0 <= x ∧ x <= 3)")
        assert op.cmp is not None
        return Compare(op.cmp, left, right)

    # -- terms: sum := product (("+" | "-") product)*, product := signed ("*" signed)*
    # Each returns the term and its height, which :meth:`tall` bounds (chains do not recurse
    # here, but everything downstream of the tree does).

    def sum(self) -> tuple[Term, int]:
        left, height = self.product()
        while self.tok.kind in (_K.PLUS, _K.MINUS):
            op = self.advance()
            right, h = self.product()
            left = Add(left, right) if op.kind is _K.PLUS else Sub(left, right)
            height = self.tall(max(height, h) + 1, op)
        return left, height

    def product(self) -> tuple[Term, int]:
        left, height = self.signed()
        while self.tok.kind is _K.STAR:
            op = self.advance()
            right, h = self.signed()
            try:
                left = Mul(left, right)
            except FormulaError as e:
                raise self.fail(str(e), op) from None
            height = self.tall(max(height, h) + 1, op)
        return left, height

    def signed(self) -> tuple[Term, int]:
        t = self.tok
        if t.kind is not _K.MINUS:
            return self.atom_term()
        self.advance()
        if self.tok.kind is _K.NUMBER:
            return self.number(negative=True), 0  # -2 is a constant, not Neg(2)
        self.nest(t)
        arg, height = self.signed()
        self.depth -= 1
        return Neg(arg), self.tall(height + 1, t)

    def atom_term(self) -> tuple[Term, int]:
        t = self.tok
        if t.kind is _K.LPAREN or (t.text == "abs" and self.peek().kind is _K.LPAREN):
            is_abs = t.kind is _K.NAME
            self.advance()
            open_ = self.advance() if is_abs else t
            self.nest(t)
            inner, height = self.sum()
            self.depth -= 1
            self.close(open_)
            return (Abs(inner), self.tall(height + 1, t)) if is_abs else (inner, height)
        if t.kind is _K.NAME:
            if t.text in _RESERVED:
                raise self.fail(f"{t.text!r} is a keyword and cannot name a signal")
            self.refuse_call(t)
            self.advance()
            return Var(t.text), 0
        if t.kind is _K.NUMBER:
            return self.number(negative=False), 0
        if t.kind in _WORDS.values() or t.kind is _K.NOT:
            raise self.fail(f"expected a formula, found {_describe(t)}")
        raise self.fail(f"expected a signal name or a number, found {_describe(t)}")

    def number(self, *, negative: bool) -> Const:
        num = self.advance()
        value = float(num.text)
        if value == float("inf"):
            shown = num.text if len(num.text) <= 20 else num.text[:20] + "…"
            raise self.fail(f"number {shown} is too large", num)
        return Const(-value if negative else value)

    def _column(self, t: _Tok) -> int:
        return t.pos - (self.src.rfind("\n", 0, t.pos) + 1) + 1


def parse(text: str) -> Formula:
    """Parse STL text into a formula tree.

    Args:
        text: The formula, in any of the spellings in this module's docstring.

    Raises:
        ParseError: With the message, 1-based line and column, and a caret display
            (``str(err)``).
    """
    if not isinstance(text, str):
        raise TypeError(f"parse() takes a str, got {type(text).__name__}")
    return _Parser(text).parse()

"""A path's JSON read back: the fast path for plain ``[x, y]`` lists decides as the full check."""

from __future__ import annotations

import enum
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from safenet_core.tasks import get_task
from safenet_core.tasks.pathplanning import MAX_COORD

PP = get_task("pathplanning")


class _Int(enum.IntEnum):
    ONE = 1


def _reference(obj: Any) -> tuple[tuple[int, int], ...] | None:
    """What a path's JSON means: each step a list or tuple of two integers (no bools) within range."""
    if not isinstance(obj, list):
        return None
    out = []
    for c in obj:
        if not (isinstance(c, list | tuple) and len(c) == 2):
            return None
        if any(isinstance(v, bool) or not isinstance(v, int) or abs(v) > MAX_COORD for v in c):
            return None
        out.append((int(c[0]), int(c[1])))
    return tuple(out)


_VALUES = st.one_of(
    st.integers(-MAX_COORD - 2, MAX_COORD + 2),
    st.sampled_from([MAX_COORD, -MAX_COORD, MAX_COORD + 1, True, False, _Int.ONE, 1.0, "1", None]),
)
_CELLS = st.one_of(
    st.lists(_VALUES, min_size=2, max_size=2),
    st.tuples(_VALUES, _VALUES),
    st.lists(_VALUES, min_size=0, max_size=3),
    st.just("ab"),
)


@given(st.lists(_CELLS, max_size=6))
def test_plan_from_json_agrees_with_the_rule(obj: list[Any]) -> None:
    want = _reference(obj)
    if want is None:
        with pytest.raises(ValueError, match="must be a cell"):
            PP.plan_from_json(obj)
    else:
        got = PP.plan_from_json(obj)
        assert got == want and all(type(v) is int for c in got for v in c)

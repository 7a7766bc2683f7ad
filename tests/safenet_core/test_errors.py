"""The error tree: a bad line names its file and line as attributes, a missing thing is a
NotFoundError, and both stay ConfigErrors (so every ``except ConfigError`` still holds)."""

from __future__ import annotations

from pathlib import Path

import pytest

from safenet_core.annotation.sessions import Session
from safenet_core.domains.common import iter_jsonl
from safenet_core.errors import ConfigError, DataError, EditRefused, NotFoundError, SafenetError


def test_a_bad_line_is_a_data_error_with_its_path_and_line(tmp_path: Path) -> None:
    f = tmp_path / "envs.jsonl"
    f.write_text('{"id": "a"}\n[1, 2]\n')
    with pytest.raises(DataError) as bad:
        list(iter_jsonl(f))
    assert (bad.value.path, bad.value.line) == (str(f), 2)
    assert str(bad.value) == f"{f}:2: expected a JSON object, got list"
    assert isinstance(bad.value, ConfigError) and isinstance(bad.value, ValueError)


def test_what_is_not_there_is_a_not_found_error(tmp_path: Path) -> None:
    with pytest.raises(NotFoundError, match="no session 'nope'"):
        Session(tmp_path, "nope", create=False)
    s = Session(tmp_path, "s", check=False)
    with pytest.raises(NotFoundError, match="no active record 'r1' to retract"):
        s.retract("r1", "alice")
    assert issubclass(NotFoundError, ConfigError)


@pytest.mark.parametrize(
    ("name", "body", "line", "what"),
    [
        ("envs.jsonl", '{"task": "blockworld", "id": "x"}\n', 1, "not a valid environment"),
        (
            "envs.jsonl",
            '{"task": "blockworld", "custom": true, "formula": "A = 0"}\n',
            1,
            "a typed environment",
        ),
        ("sft.jsonl", '{"prompt": "p"}\n', 1, "a sft row needs prompt, completion; missing completion"),
        ("plans.jsonl", '{"source": "s"}\n', 1, "not a plan row"),
    ],
)
def test_a_bad_line_of_an_input_file_is_a_data_error(
    tmp_path: Path, name: str, body: str, line: int, what: str
) -> None:
    from safenet_core.scoring import read_plans
    from safenet_core.tasks.envs import iter_envs
    from safenet_core.training.data import load_rows

    f = tmp_path / name
    f.write_text(body)
    read = {"envs.jsonl": iter_envs, "sft.jsonl": lambda p: load_rows(p, "sft"), "plans.jsonl": read_plans}[
        name
    ]
    with pytest.raises(DataError) as bad:
        list(read(f))
    assert (bad.value.path, bad.value.line) == (str(f), line)
    assert str(bad.value).startswith(f"{f}:{line}: {what}")


def test_an_unknown_task_is_not_found() -> None:
    from safenet_core.tasks import get_task

    with pytest.raises(NotFoundError, match="'nope'"):
        get_task("nope")


def test_an_edit_refused_is_no_config_error() -> None:
    """A refused edit is the annotation rules' answer, not a bad option: callers tell them apart."""
    assert issubclass(EditRefused, SafenetError) and not issubclass(EditRefused, ConfigError)
    whole = DataError("x.jsonl", None, "is empty")
    assert str(whole) == "x.jsonl: is empty" and whole.line is None

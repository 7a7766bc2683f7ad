"""Numbers in ASCII digits and non-empty output folders for the remaining commands (issue 10)."""

from __future__ import annotations

import pytest

from safenet_core.cli import main


@pytest.mark.parametrize(
    "argv",
    [
        ["session", "export", "--session", "s", "--out", ""],
        ["session", "export", "--session", "s", "--out", "x", "--seed", "-1"],
        ["session", "export", "--session", "s", "--out", "x", "--variants", "٣"],
        ["workbench", "--port", "８０８０"],
        ["model", "init", "--out", " "],
        ["evaluate", "--model", "m", "--envs", "e.jsonl", "--out", "o", "--k", "0"],
        ["reproduce", "--out", ""],
        ["reproduce", "--out", "r", "--seed", "1e3"],
    ],
)
def test_bad_arguments_are_clean_errors(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "error: argument" in err and "Traceback" not in err

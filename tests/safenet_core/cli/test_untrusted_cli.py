"""Every bad input to ``safenet stl``, ``plans`` and ``data`` gets ``error: …`` and exit 2, never a traceback.

Each case here was a traceback, a hang or a silent wrong answer before (issue 10); the
hypothesis tests at the end fuzz each command's file arguments. Commands run in-process
through :func:`safenet_core.cli.main`; argparse's own errors arrive as ``SystemExit(2)``.
"""

from __future__ import annotations

import io
import json
import sys
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safenet_core.cli import main
from safenet_core.domains.common import dumps
from safenet_core.prompts.blockworld import EXAMPLE_ENV as BW_ENV
from safenet_core.prompts.pathplanning import EXAMPLE_ENV as PP_ENV

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of one command; argparse's exits count as their status."""
    try:
        code = main(argv)
    except SystemExit as e:  # argparse: usage line and "error: …", status 2
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def assert_clean_error(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    assert "error:" in err and "Traceback" not in err
    for needle in needles:
        assert needle in err, err


def write(path: Path, text: str) -> str:
    path.write_text(text, encoding="utf-8")
    return str(path)


# -- stl parse


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("(" * 200 + "x = 0" + ")" * 200, "nests deeper than 100 levels"),
        ("!" * 500 + "x = 0", "nests deeper than 100 levels"),
        ("G " * 500 + "(x = 0)", "nests deeper than 100 levels"),
        (" U ".join(["(x = 0)"] * 500), "nests deeper than 100 levels"),
        ("x = 0 -> " * 500 + "x = 0", "nests deeper than 100 levels"),
        ("G[0," + "9" * 5001 + "](x = 0)", "interval bound 99999999999999999999… is too large"),
        ("x = \u0663", "unexpected character '\u0663'"),  # Arabic-Indic three
        ("G[0,\u0663](x = 0)", "unexpected character"),
        ("x = \uff13", "unexpected character"),  # fullwidth three
        ("x = 0 & " * 5000 + "x = 0", "the formula is longer than 20,000 characters"),
    ],
)
def test_stl_parse_refuses_with_a_position(
    text: str, needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run(["stl", "parse", text], capsys)
    assert_clean_error(code, err, needle, "line 1, column ")
    assert len(err) < 1000  # a long formula is shown as a window around the column


def test_nesting_up_to_the_limit_parses(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["stl", "parse", "(" * 100 + "x = 0" + ")" * 100], capsys)
    assert (code, out) == (0, "x = 0\n")
    code, out, _ = run(["stl", "parse", "!" * 99 + "x = 0"], capsys)
    assert code == 0 and out.count("¬") == 99


# -- stl check


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ('{"x": [0, 1e400]}\n', "the number 1e400 is out of range"),
        ('{"x": [0, -1e999]}\n', "out of range"),
        ('{"x": [0, ' + "1" * 400 + "]}\n", "signal 'x' is out of range at step 1"),
        ('{"x": [0, ' + "1" * 5001 + "]}\n", "an integer has more than 4300 digits"),
        ('{"x": ' + "[" * 100_000 + "]" * 100_000 + "}\n", "nested deeper than 64 levels"),
        ('{"x": [0, Infinity]}\n', "Infinity is not a number"),
        ("{\n" + '"x": [0, 1e400]\n}\n', "out of range"),
        ('{\n"x": [0,\n', "not valid JSON"),
    ],
)
def test_stl_check_refuses_numbers_the_readme_refuses(
    tmp_path: Path, content: str, needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    trace = write(tmp_path / "t.jsonl", content)
    code, _, err = run(["stl", "check", "--formula", "F(x > 0)", "--trace", trace], capsys)
    assert_clean_error(code, err, needle)


def test_stl_check_reads_dev_zero_as_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    if not Path("/dev/zero").exists():
        pytest.skip("needs /dev/zero")
    code, _, err = run(["stl", "check", "--formula", "F(x > 0)", "--trace", "/dev/zero"], capsys)
    assert_clean_error(code, err, "/dev/zero line 1: the line is longer than 16 MiB")


def test_stl_check_on_an_endless_stdin(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    class Endless:
        class buffer:  # mimics sys.stdin.buffer
            @staticmethod
            def readline(limit: int = -1) -> bytes:
                return b" " * limit

    monkeypatch.setattr(sys, "stdin", Endless())
    code, _, err = run(["stl", "check", "--formula", "F(x > 0)", "--trace", "-"], capsys)
    assert_clean_error(code, err, "<stdin> line 1: the line is longer than 16 MiB")


def test_stl_check_streams_json_lines(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Once: the whole file and 25-30x its size in Python lists were in memory at once.
    line = json.dumps({"x": list(range(20_000))}) + "\n"  # 50 lines of 120 KB
    trace = write(tmp_path / "t.jsonl", line * 50)
    tracemalloc.start()
    try:
        code, out, _ = run(
            ["stl", "check", "--formula", "G[0,5](x >= 0)", "--trace", trace, "--json"], capsys
        )
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert code == 0 and out.count("\n") == 50
    assert peak < 3_000_000, peak  # the file is 6 MB


def test_stl_check_first_trace_printed_before_a_bad_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trace = write(tmp_path / "t.jsonl", '{"x": [1]}\n{"x": [1e400]}\n')
    code, out, err = run(["stl", "check", "--formula", "F(x > 0)", "--trace", trace, "--json"], capsys)
    assert_clean_error(code, err, "t.jsonl line 2: the number 1e400 is out of range")
    assert json.loads(out)["satisfied"] is True


# -- plans


def _env_file(tmp_path: Path, *rows: object) -> str:
    return write(
        tmp_path / "envs.jsonl", "".join((r if isinstance(r, str) else dumps(r)) + "\n" for r in rows)
    )


def test_plans_solve_refuses_a_huge_time_window(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Once: this 178-byte environment made `plans solve` grow toward 3.8 GiB.
    env = {**PP_ENV.model_dump(mode="json"), "t_g": 10**9, "hi": 10**9}
    env.pop("id")
    envs = _env_file(tmp_path, env)
    code, _, err = run(["plans", "solve", "--envs", envs, "--out", str(tmp_path / "o.jsonl")], capsys)
    assert_clean_error(code, err, "envs.jsonl:1: not a valid environment (t_g: ", "4096")


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("t_g", "40", "expected a JSON integer, got str"),
        ("width", True, "expected a JSON integer, got bool"),
        ("width", "\u0667", "expected a JSON integer"),  # Arabic-Indic seven
        ("obstacles", [[1, 1]] * 5000, "obstacles"),
        ("level", "x" * 100, "level"),
    ],
)
def test_environment_fields_are_checked(
    tmp_path: Path, field: str, value: object, needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    env = {**PP_ENV.model_dump(mode="json"), field: value}
    env.pop("id")
    envs = _env_file(tmp_path, env)
    code, _, err = run(["plans", "solve", "--envs", envs, "--out", str(tmp_path / "o.jsonl")], capsys)
    assert_clean_error(code, err, "envs.jsonl:1: not a valid environment", needle)


def test_blockworld_rules_are_bounded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    env = BW_ENV.model_dump(mode="json")
    env.pop("id")
    env["constraints"] = env["constraints"] * 200
    code, _, err = run(
        ["plans", "solve", "--envs", _env_file(tmp_path, env), "--out", str(tmp_path / "o")], capsys
    )
    assert_clean_error(code, err, "constraints")


def test_plans_score_counts_rows_for_unknown_environments(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    envs = _env_file(tmp_path, BW_ENV.model_dump(mode="json"))
    rows = [{"env_id": BW_ENV.id, "source": "m", "output": "<sequence>[M]</sequence>"}]
    rows += [{"env_id": f"bw-nope{i % 4}", "source": "m", "output": "x"} for i in range(3000)]
    plans = write(tmp_path / "plans.jsonl", "".join(dumps(r) + "\n" for r in rows))
    code, _, err = run(["plans", "score", "--envs", envs, "--plans", plans], capsys)
    assert_clean_error(
        code, err, "3,000 of 3,001 answers name environments that are not in the `--envs` files"
    )
    assert "'bw-nope0' (line 2)" in err


def test_plans_score_a_5001_digit_integer(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    envs = _env_file(tmp_path, BW_ENV.model_dump(mode="json"))
    plans = write(tmp_path / "plans.jsonl", '{"env_id": ' + "7" * 5001 + ', "output": "x"}\n')
    code, _, err = run(["plans", "score", "--envs", envs, "--plans", plans], capsys)
    assert_clean_error(code, err, "plans.jsonl:1: an integer has more than 4300 digits")


def test_plans_on_dev_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    if not Path("/dev/zero").exists():
        pytest.skip("needs /dev/zero")
    code, _, err = run(["plans", "solve", "--envs", "/dev/zero", "--out", str(tmp_path / "o.jsonl")], capsys)
    assert_clean_error(code, err, "/dev/zero:1: the line is longer than 16 MiB")


def test_plans_solve_out_empty(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    envs = _env_file(tmp_path, BW_ENV.model_dump(mode="json"))
    code, _, err = run(["plans", "solve", "--envs", envs, "--out", ""], capsys)
    assert_clean_error(code, err, "argument --out: is empty")


# -- data


@pytest.mark.parametrize(
    ("flag", "value", "needle"),
    [
        ("--seed", "-1", "argument --seed: must be >= 0, got -1"),
        ("--seed", "\u0663", "argument --seed: expected an integer in ASCII digits"),
        ("--seed", "1_000", "expected an integer in ASCII digits"),
        ("--seed", "9" * 5001, "expected an integer in ASCII digits"),
        ("--n-sft", "-5", "argument --n-sft: must be >= 0"),
        ("--out", "", "argument --out: is empty"),
        ("--out", "   ", "argument --out: is empty"),
        ("--out", "a\x00b", "`--out` contains a NUL character"),
    ],
)
def test_data_build_arguments(
    flag: str,
    value: str,
    needle: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)  # `--out ""` once wrote the dataset into the current folder
    args = {"--out": str(tmp_path / "d"), "--seed": "0", "--n-sft": "1"} | {flag: value}
    argv = ["data", "build", "--task", "blockworld", "--n-dpo", "1", "--n-test", "1"]
    argv += [a for k, v in args.items() for a in (k, v)]
    code, _, err = run(argv, capsys)
    assert_clean_error(code, err, needle)
    assert not any(tmp_path.iterdir())


def test_dataset_configs_refuse_a_negative_seed() -> None:
    from safenet_core.datasets.blockworld import BlockWorldDataConfig
    from safenet_core.datasets.common import prepare_out_dir
    from safenet_core.datasets.pathplanning import PathDataConfig
    from safenet_core.errors import ConfigError

    for config in (BlockWorldDataConfig, PathDataConfig):
        with pytest.raises(ConfigError, match="`seed` must be >= 0"):
            config(seed=-1)
    with pytest.raises(ConfigError, match="`--out` is empty"):
        prepare_out_dir("")


# -- fuzzing each command's file arguments

_JSON_BITS = st.sampled_from(
    [
        '{"x": [',
        "]",
        "}",
        "[",
        "{",
        ",",
        "0",
        "1",
        "-2.5",
        "1e400",
        "NaN",
        "Infinity",
        '"a"',
        "true",
        "null",
        ":",
        '"x"',
        '"y"',
        "\n",
        " ",
        "\u0663",
        "9" * 400,
        "\xff",
    ]
)


def _fuzz_text() -> st.SearchStrategy[str]:
    return st.one_of(st.lists(_JSON_BITS, max_size=40).map("".join), st.text(max_size=80))


def _clean(code: int, err: str) -> None:
    assert code in (0, 1, 2), (code, err)
    assert "Traceback" not in err
    if code == 2:
        assert "error:" in err


@FUZZ
@given(text=st.text(alphabet=st.sampled_from("()[],&|!~-><=GFXUxy0123456789. \n\u0663_:∞"), max_size=60))
def test_fuzz_stl_parse(text: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(
        ["stl", "parse", "--", text] if text.startswith("-") else ["stl", "parse", text], capsys
    )
    _clean(code, err)


@FUZZ
@given(content=_fuzz_text())
def test_fuzz_stl_check_trace_files(content: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    trace = tmp_path / "t.jsonl"
    trace.write_bytes(content.encode("utf-8", "surrogatepass"))
    code, _, err = run(
        ["stl", "check", "--formula", "G[0,2](x <= 1) & F(y > 0)", "--trace", str(trace)], capsys
    )
    _clean(code, err)


@FUZZ
@given(content=_fuzz_text(), monkeypatched=st.just(None))
def test_fuzz_stl_check_stdin(
    content: str, monkeypatched: None, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "stdin", io.StringIO(content))
    code, _, err = run(["stl", "check", "--formula", "F(x > 0)", "--trace", "-", "--json"], capsys)
    _clean(code, err)


def _mutate_env() -> st.SearchStrategy[str]:
    base = PP_ENV.model_dump(mode="json")
    values = st.one_of(
        st.integers(-(10**30), 10**30),
        st.floats(allow_nan=False),
        st.text(max_size=5),
        st.booleans(),
        st.none(),
        st.lists(st.integers(-3, 70), max_size=3),
    )
    return st.one_of(
        st.dictionaries(st.sampled_from(sorted(base)), values, max_size=3).map(
            lambda d: dumps({**base, **d})
        ),
        _fuzz_text(),
    )


@FUZZ
@given(line=_mutate_env())
def test_fuzz_plans_solve_env_files(line: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    envs = write(tmp_path / "envs.jsonl", line + "\n")
    code, _, err = run(["plans", "solve", "--envs", envs, "--out", str(tmp_path / "o.jsonl")], capsys)
    _clean(code, err)


@FUZZ
@given(
    rows=st.lists(
        st.one_of(
            st.fixed_dictionaries(
                {"env_id": st.sampled_from([PP_ENV.id, "pp-0", 7]), "output": st.text(max_size=40)},
                optional={"source": st.one_of(st.text(max_size=5), st.integers())},
            ).map(dumps),
            _fuzz_text(),
        ),
        max_size=5,
    )
)
def test_fuzz_plans_score_plan_files(
    rows: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    envs = _env_file(tmp_path, PP_ENV.model_dump(mode="json"))
    plans = write(tmp_path / "plans.jsonl", "\n".join(rows))
    code, _, err = run(["plans", "score", "--envs", envs, "--plans", plans], capsys)
    _clean(code, err)


@FUZZ
@given(
    flag=st.sampled_from(["--seed", "--n-sft", "--min-blocks", "--max-blocks", "--dpo-invalid", "--out"]),
    value=st.one_of(st.text(max_size=8), st.integers(-5, 12).map(str)),
)
def test_fuzz_data_build_arguments(
    flag: str, value: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    args = {"--out": str(tmp_path / "d"), "--n-sft": "0"} | {
        flag: value if flag != "--out" else str(tmp_path / value)
    }
    argv = ["data", "build", "--task", "blockworld", "--n-dpo", "0", "--n-test", "1"]
    argv += [f"{k}={v}" for k, v in args.items()]
    code, _, err = run(argv, capsys)
    _clean(code, err)

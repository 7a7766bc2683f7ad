"""Every table the README shows names the committed file its numbers come from.

A README table is preceded, on the line right above its header, by one of

    <!-- numbers: PATH [PATH ...] -->   measured numbers: each number of each row must be in one of
                                        these committed files (globs allowed)
    <!-- numbers: none - REASON -->     a reference table (options, limits, layout): no measurement

so a number whose file is deleted, or a row typed by hand, fails here. The first cell of a row names
it (a source, a workload) and is not checked; every other cell is, except code spans (an example
input, a command) and dates. A number "is in" a file when
the file's text shows the same number (thousands separators ignored), or, for a JSON file, when one
of its values rounds to it (as a value, a percentage of a fraction, or milliseconds of seconds).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

_MARK = re.compile(r"^<!-- numbers: (?P<what>.+?) -->$")
# A number as the README writes it: 1,185 · 71.5 · 3.0e-36 · 687× (the sign and unit are not part of it).
_NUMBER = re.compile(
    r"(?<![\w.])[0-9]{1,3}(?:,[0-9]{3})+(?![0-9,]*[0-9])|(?<![\w.])[0-9]+(?:\.[0-9]+)?(?:e[-+]?[0-9]+)?"
)
# Not measurements: code spans (an example input, a command, a commit) and dates.
_NOT_MEASURED = re.compile(r"`[^`]*`|\b20[0-9]{2}-[0-9]{2}-[0-9]{2}\b")


def _tables(text: str) -> Iterator[tuple[int, str | None, list[str]]]:
    """(line number of the header, the mark above it or None, the body rows) for each table."""
    lines = text.splitlines()
    fence = False
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            fence = not fence
        elif (
            not fence
            and line.startswith("|")
            and i + 1 < len(lines)
            and re.match(r"^\|[-:| ]+\|$", lines[i + 1])
        ):
            above = lines[i - 1] if i > 0 else ""
            m = _MARK.match(above.strip())
            j = i + 2
            rows = []
            while j < len(lines) and lines[j].startswith("|"):
                rows.append(lines[j])
                j += 1
            yield i + 1, (m.group("what") if m else None), rows
            i = j
            continue
        i += 1


def _numbers(text: str) -> set[str]:
    return {_canon(n) for n in _NUMBER.findall(_NOT_MEASURED.sub(" ", text))}


def _canon(number: str) -> str:
    """1,185 -> 1185; 3.0e-36 -> 3.0e-36; 71.50 stays as written (its precision is what it shows)."""
    return number.replace(",", "")


def _renderings(value: float) -> set[str]:
    out: set[str] = set()
    value = abs(value)  # the README's sign is not part of its number (a change of -2.05 is "2.05")
    for x in (value, value * 100, value * 1000):
        for digits in range(4):
            out.add(f"{x:.{digits}f}")
        out.add(f"{x:.1e}")
        out.add(f"{x:.2g}")
    return out


def _json_values(obj: object) -> Iterator[float]:
    if isinstance(obj, bool):
        return
    if isinstance(obj, (int, float)):
        yield float(obj)
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _json_values(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _json_values(v)
    elif isinstance(obj, str):  # numbers inside text fields (a rendered table, a CPU name)
        for n in _NUMBER.findall(obj):
            yield float(_canon(n))


@cache
def _file_numbers(path: Path) -> frozenset[str]:
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".py":  # 20_000 is 20,000
        text = re.sub(r"(?<=[0-9])_(?=[0-9])", "", text)
    found = _numbers(text)
    if path.suffix == ".json":
        for v in _json_values(json.loads(text)):
            found |= _renderings(v)
    return frozenset(found)


def _sources(what: str, where: str) -> list[Path]:
    paths: list[Path] = []
    for pattern in what.split():
        hits = sorted(ROOT.glob(pattern))
        assert hits, f"{where}: the table names {pattern!r}, which matches no file in the repository"
        paths.extend(h for h in hits if h.is_file())
    return paths


def _marked() -> list[tuple[int, str | None, list[str]]]:
    return list(_tables(README.read_text(encoding="utf-8")))


def test_the_readme_has_tables_to_check() -> None:
    tables = _marked()
    measured = [t for t in tables if t[1] is not None and not t[1].startswith("none")]
    assert len(tables) >= 10 and len(measured) >= 6, (len(tables), len(measured))


@pytest.mark.parametrize("line", [t[0] for t in _marked()], ids=lambda n: f"README.md:{n}")
def test_every_number_of_a_readme_table_is_in_the_file_it_names(line: int) -> None:
    (what, rows) = next((m, r) for n, m, r in _marked() if n == line)
    where = f"README.md:{line}"
    assert what is not None, (
        f"{where}: a table without '<!-- numbers: FILE ... -->' (or '<!-- numbers: none - why -->') on the "
        "line above its header: name the committed file its numbers come from"
    )
    if what.startswith("none"):
        assert len(what.split(None, 2)) == 3, f"{where}: say why the table has no measured numbers"
        return
    known = frozenset().union(*(_file_numbers(p) for p in _sources(what, where)))
    for k, row in enumerate(rows):
        cells = row.strip().strip("|").split("|")[1:]  # the first cell names the row
        measured = "|".join(cells)
        missing = sorted(_numbers(measured) - known, key=measured.find)
        assert not missing, f"{where} row {k + 1} ({row[:60]}...): {missing} appear in none of {what}"


def test_the_check_finds_a_number_that_is_not_in_its_file(tmp_path: Path) -> None:
    (tmp_path / "r.json").write_text(json.dumps({"r_safe": 0.7148, "n": 1185, "s": 0.0123}))
    (tmp_path / "r.md").write_text("| sft | 71.5 [67.4, 75.3] |\n")
    known = _file_numbers(tmp_path / "r.json") | _file_numbers(tmp_path / "r.md")
    assert _numbers("| SFT | 71.5 % (1,185) | 12.3 ms | 67.4 |") <= known
    assert _numbers("| SFT | 71.6 % | 1,186 |") - known == {"71.6", "1186"}
    assert _numbers("| `G[0,7]` on 2026-12-21 | 3e-4 | 0.4.10 |") == {"3e-4", "0.4"}
    (tmp_path / "d.json").write_text(json.dumps({"change": -2.0496}))
    assert _numbers("| Δ | −2.05 / -2.05 |") <= _file_numbers(tmp_path / "d.json")
    text = "<!-- numbers: r.json -->\n| a | b |\n|---|--:|\n| x | 1 |\n\n| c |\n|---|\n| y |\n"
    [(n1, m1, r1), (n2, m2, r2)] = list(_tables(text))
    assert (n1, m1, r1) == (2, "r.json", ["| x | 1 |"]) and (n2, m2, r2) == (6, None, ["| y |"])

"""``safenet plans``: score model answers against environments, and write the planners' answers.

A plan file is JSON Lines, one answer a line: ``{"env_id": ..., "source": ..., "output": ...}``
with the raw model text in ``output``. ``score`` prints Table I of the paper (safe / unsafe /
invalid and R_safe per source and level, each R_safe with its 95 % interval); ``compare`` tests
two sources on the same environments (flips each way, exact McNemar p); ``solve`` writes the
oracle row; ``figure`` draws two sources' plans for one environment (the paper's Fig. 7).
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path
from typing import Any

from safenet_core.cli.args import non_empty_path, path_arg
from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError, DataError
from safenet_core.scoring import Env, known_rows, load_envs, read_plans, render_table, score_plans
from safenet_core.tasks import task_of

__all__ = ["register", "run_compare", "run_figure", "run_score", "run_solve"]


def _wrap(text: str) -> str:
    return textwrap.fill(text, width=88)


def register(sub: Any) -> None:
    """Add the ``plans`` group and its ``score``, ``compare``, ``solve`` and ``figure`` commands to ``sub``.

    Args:
        sub: The ``safenet`` parser's subparsers object.
    """
    p = sub.add_parser(
        "plans",
        help="score model answers (safe/unsafe/invalid, R_safe) or write the planners' answers",
        description="Score plan files against environment files, or solve environments with the planners.",
    )
    p.set_defaults(group_parser=p)
    s = p.add_subparsers(dest="plans_command", metavar="COMMAND")
    _add_score(s)
    _add_compare(s)
    _add_solve(s)
    _add_figure(s)


def _add_score(s: Any) -> None:
    """Add ``plans score``: classify every answer and print Table I (or JSON).

    Args:
        s: The ``plans`` group's subparsers object.
    """
    p = s.add_parser(
        "score",
        help="count safe / unsafe / invalid answers and R_safe per source and level",
        description=_wrap(
            "Classify every answer of a plan file: invalid (no answer tag, unknown/missing/repeated "
            "block, illegal move, ...), unsafe (violates the STL specification) or safe, and print "
            "the counts and R_safe = N_safe / N per source and level, like Table I of the paper. "
            "N is the number of environments: an environment a source did not answer counts as "
            "invalid (#no answer), and a second answer of one source for one environment is an error. "
            "Each R_safe comes with its 95 % Wilson score interval over the N environments, e.g. "
            "'66.0 % [61.8, 70.0]': with 512 environments a difference of 2 points is well inside it "
            "(use 'safenet plans compare' to test two sources on the same environments). "
            'Plan files are JSON Lines {"env_id", "source", "output"} with the raw model text.'
        ),
        epilog=(
            "examples:\n"
            "  safenet plans score --envs data/bw/test.jsonl --plans answers.jsonl\n"
            "  safenet plans score --envs data/pp/test_small.jsonl --envs data/pp/test_large.jsonl \\\n"
            "      --plans answers.jsonl --json"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--envs",
        required=True,
        action="append",
        type=path_arg,
        metavar="FILE",
        help="environments (JSON Lines); repeat for several files",
    )
    p.add_argument(
        "--plans",
        required=True,
        type=path_arg,
        metavar="FILE",
        help="answers (JSON Lines: env_id, source, output)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print JSON instead of a table (a list of rows; r_safe_ci, r_safe_lenient_ci: [low, high])",
    )
    p.set_defaults(func=run_score)


def _add_compare(s: Any) -> None:
    """Add ``plans compare``: flips each way and an exact McNemar p between two sources.

    Args:
        s: The ``plans`` group's subparsers object.
    """
    p = s.add_parser(
        "compare",
        help="is B better than A? flips each way and an exact McNemar p over the same environments",
        description=_wrap(
            "Compare sources that answered the same environments (SFT vs SFT+DPO, greedy vs "
            "best-of-k, ...). Two R_safe values with overlapping intervals can still differ, and "
            "two that differ by a few points often do not: what counts is how many environments "
            "flipped. For each pair this counts the environments safe for both, only for A, only "
            "for B and for neither (strict parsing, as the #safe of 'plans score'; an unanswered "
            "environment is not safe), and gives the exact two-sided McNemar p-value of the flips. "
            "The verdict reads from A to B: 'improves' or 'worsens' only when p < --alpha, else "
            "'no measurable difference'. One row per level, plus 'all' when there are several. "
            "Without --a/--b every stage is compared with the stage it was trained from and every "
            "decoding with greedy decoding of the same model (the pairs of report.md)."
        ),
        epilog=(
            "examples:\n"
            "  # SFT against SFT+DPO, greedy, in one run's answers\n"
            "  safenet plans compare --envs runs/tiny/blockworld/data/compact/test.jsonl \\\n"
            "      --plans runs/tiny/blockworld/plans.jsonl --a sft --b sft+dpo\n"
            "  # every default pair, answers from two evaluations, as JSON\n"
            "  safenet plans compare --envs test.jsonl --plans eval/plans.jsonl \\\n"
            "      --plans eval_best_of_k/plans.jsonl --json"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--envs",
        required=True,
        action="append",
        type=path_arg,
        metavar="FILE",
        help="environments (JSON Lines); repeat for several files",
    )
    p.add_argument(
        "--plans",
        required=True,
        action="append",
        type=path_arg,
        metavar="FILE",
        help="answers (JSON Lines: env_id, source, output); repeat to combine files (one source may "
        "answer an environment once over all of them)",
    )
    p.add_argument("--a", metavar="SOURCE", help="the source compared from (e.g. sft); needs --b")
    p.add_argument("--b", metavar="SOURCE", help="the source compared to (e.g. sft+dpo); needs --a")
    p.add_argument(
        "--alpha",
        type=_alpha,
        default=0.05,
        help="significance level of the verdict (default 0.05)",
    )
    p.add_argument(
        "--json", action="store_true", help="print JSON (a list of comparisons) instead of a table"
    )
    p.set_defaults(func=run_compare)


def _add_solve(s: Any) -> None:
    """Add ``plans solve``: write the symbolic planners' answers as a plan file.

    Args:
        s: The ``plans`` group's subparsers object.
    """
    p = s.add_parser(
        "solve",
        help="write the symbolic planners' answers as a plan file (the oracle row)",
        description=_wrap(
            "Solve every environment with its planner (block world: backtracking with propagation; "
            "path planning: breadth-first search over (x, y, t)) and write one answer per environment "
            "in the plan-file format. Infeasible environments are listed on stderr and exit status is 1."
        ),
        epilog="example:\n  safenet plans solve --envs data/bw/test.jsonl --out oracle.jsonl",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--envs",
        required=True,
        action="append",
        type=path_arg,
        metavar="FILE",
        help="environments (JSON Lines); repeat for several files",
    )
    p.add_argument("--out", required=True, metavar="FILE", type=non_empty_path, help="plan file to write")
    p.add_argument("--source", default="planner", help="value of the `source` field (default 'planner')")
    p.set_defaults(func=run_solve)


def _add_figure(s: Any) -> None:
    """Add ``plans figure``: draw two sources' plans for one environment.

    Args:
        s: The ``plans`` group's subparsers object.
    """
    p = s.add_parser(
        "figure",
        help="draw two sources' plans for one environment as a publication figure (PDF, SVG, PNG)",
        description=_wrap(
            "Draw the plans of two sources for one environment, like Fig. 7 of the paper: a map with "
            "both whole paths (told apart by line style and marker, several robots by colour, each "
            "path offset towards its own corner of the cells, step numbers with a white halo), or "
            "block world as two labelled stacks. The title names the environment id, the legend "
            "each source with its verdict (safe / unsafe / invalid, as 'plans score' classifies "
            "it), the caption each violated rule and where it breaks; the obstacle or block a "
            "violated rule names is red and the robot where it breaks has a red cross. An invalid "
            "plan is drawn up to its last legal step. The format follows the suffix of --out: "
            ".pdf and .svg are vector (text stays text), .png is 300 dpi. A source is a plan file's "
            "`source`, or 'planner' (the symbolic planner's plan, no plan file needed). Needs "
            "matplotlib (the gui or train extra)."
        ),
        epilog=(
            "examples:\n"
            "  safenet plans figure --envs data/pp/test_small.jsonl --plans plans.jsonl \\\n"
            "      --env pp-d6b8eb3cca937175 --a base --b sft+dpo --out fig7.pdf\n"
            "  safenet plans figure --envs data/bw/test.jsonl --plans plans.jsonl \\\n"
            "      --env bw-78983b34324a28b9 --a sft --b planner --out fig7.png"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--envs",
        required=True,
        action="append",
        type=path_arg,
        metavar="FILE",
        help="environments (JSON Lines); repeat for several files",
    )
    p.add_argument(
        "--plans",
        action="append",
        default=[],
        type=path_arg,
        metavar="FILE",
        help="answers (JSON Lines: env_id, source, output); repeat to combine files; not needed when "
        "both sources are 'planner'",
    )
    p.add_argument(
        "--env", required=True, metavar="ENV_ID", help="the environment's id (e.g. pp-d6b8eb3cca937175)"
    )
    p.add_argument(
        "--a", required=True, metavar="SOURCE", help="the first source (drawn solid, with triangles)"
    )
    p.add_argument(
        "--b", required=True, metavar="SOURCE", help="the second source (drawn dashed, with discs)"
    )
    p.add_argument(
        "--out",
        required=True,
        metavar="FILE",
        type=non_empty_path,
        help="the figure to write: .pdf or .svg (vector) or .png (300 dpi)",
    )
    p.set_defaults(func=run_figure)


def _load_all(files: list[str]) -> dict[str, Env]:
    envs: dict[str, Env] = {}
    for f in files:
        for env_id, env in load_envs(f).items():
            envs.setdefault(env_id, env)
    return envs


def run_score(args: argparse.Namespace) -> int:
    """Score ``--plans`` against ``--envs`` and print the table (or JSON).

    Args:
        args: The parsed command line.
    """
    envs = _load_all(args.envs)
    rows = score_plans(envs, known_rows(envs, read_plans(args.plans), args.plans), plans_name=args.plans)
    if not rows:
        raise ConfigError(f"{args.plans}: no answers in the file")
    if args.json:
        json.dump([r.to_json() for r in rows], sys.stdout, indent=2, sort_keys=True)
        sys.stdout.write("\n")
    else:
        print(render_table(rows))
    return 0


def _alpha(text: str) -> float:
    """An argparse type: a number strictly between 0 and 1."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number between 0 and 1, got {text!r}") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a number between 0 and 1 (exclusive), got {text!r}")
    return value


def run_compare(args: argparse.Namespace) -> int:
    """Compare ``--a`` with ``--b`` (or every default pair) and print the table (or JSON).

    Args:
        args: The parsed command line.
    """
    from safenet_core.evaluation.report import default_pairs, paired_comparisons, render_comparisons
    from safenet_core.scoring import classify_plans, safe_by_source

    if (args.a is None) != (args.b is None):
        raise ConfigError("`--a` and `--b` go together: name both sources, or neither for the default pairs")
    envs = _load_all(args.envs)
    verdicts: dict[str, dict[str, tuple[str, str]]] = {}
    where: dict[str, str] = {}  # source → the file that held its answers
    for name in args.plans:
        part = classify_plans(envs, known_rows(envs, read_plans(name), name), plans_name=name)
        for source, by_env in part.items():
            twice = verdicts.get(source, {}).keys() & by_env.keys()
            if twice:
                raise ConfigError(
                    f"{name}: source {source!r} answers {len(twice):,} environments that {where[source]} "
                    f"already answered (e.g. {min(twice)!r}); keep one answer per environment and source"
                )
            verdicts.setdefault(source, {}).update(by_env)
            where.setdefault(source, name)
    if not verdicts:
        raise ConfigError(f"{', '.join(args.plans)}: no answers in the files")
    safe = safe_by_source(envs, verdicts)
    pairs = [(args.a, args.b)] if args.a is not None else default_pairs(list(verdicts))
    if not pairs:
        raise ConfigError(
            f"no default pairs among the sources {', '.join(map(repr, verdicts))}; name two with --a and --b"
        )
    comparisons = paired_comparisons(envs, safe, pairs, alpha=args.alpha)
    if args.json:
        json.dump(comparisons, sys.stdout, indent=2, sort_keys=True)
        sys.stdout.write("\n")
    else:
        print(render_comparisons(comparisons))
    return 0


def run_solve(args: argparse.Namespace) -> int:
    """Write one planner answer per environment of ``--envs`` to ``--out``.

    Args:
        args: The parsed command line.
    """
    envs = _load_all(args.envs)
    infeasible: list[str] = []
    out = Path(args.out)
    try:
        f = out.open("w", encoding="utf-8", newline="\n")
    except OSError as e:
        raise ConfigError(f"cannot write `--out` {out}: {e.strerror or e}") from None
    written = 0
    with f:
        for env_id, env in envs.items():
            task = task_of(env)
            plan = task.solve(env)
            if plan is None:
                infeasible.append(env_id)
                continue
            f.write(
                dumps({"env_id": env_id, "output": task.render_answer(plan), "source": args.source}) + "\n"
            )
            written += 1
    print(f"wrote {written} answers to {out}")
    if infeasible:
        shown = ", ".join(infeasible[:10]) + (" …" if len(infeasible) > 10 else "")
        print(
            f"{len(infeasible)} environments are infeasible (no safe plan exists): {shown}", file=sys.stderr
        )
        return 1
    return 0


def _answers(env_id: str, files: list[str]) -> dict[str, str]:
    """Every source's answer for one environment over the plan files (one answer per source)."""
    found: dict[str, tuple[str, int, str]] = {}
    for name in files:
        for lineno, row in read_plans(name):
            if row.env_id != env_id:
                continue
            if row.source in found:
                where, line, _ = found[row.source]
                raise DataError(
                    name,
                    lineno,
                    f"source {row.source!r} answers {env_id} a second time (first at {where}:{line}); "
                    "keep one answer per environment and source",
                )
            found[row.source] = (name, lineno, row.output)
    return {source: output for source, (_, _, output) in found.items()}


def run_figure(args: argparse.Namespace) -> int:
    """Draw ``--a`` and ``--b``'s plans for ``--env`` into ``--out``.

    Args:
        args: The parsed command line.
    """
    from safenet_core.annotation.sides import plan_side, steps_side
    from safenet_core.figures import figure_format, require_matplotlib, write_figure
    from safenet_core.tasks.entries import entry_from_env

    try:  # before any work: a bad suffix, or no matplotlib, is said at once
        figure_format(args.out)
    except ConfigError as e:
        raise ConfigError(f"`--out` {e}") from None
    require_matplotlib()
    envs = _load_all(args.envs)
    env = envs.get(args.env)
    if env is None:
        some = ", ".join(list(envs)[:3])
        raise ConfigError(
            f"`--env` {args.env!r} is not in {', '.join(args.envs)} ({len(envs):,} environments, e.g. {some})"
        )
    answers = _answers(args.env, args.plans)
    entry = entry_from_env(env)
    sides = []
    for flag, source in (("--a", args.a), ("--b", args.b)):
        if source in answers:
            sides.append(plan_side(entry, source, answers[source]))
        elif source == "planner":
            try:
                sides.append(steps_side(entry, source, entry.suggest()))
            except ConfigError as e:
                raise ConfigError(f"`{flag}` planner: {e}") from None
        else:
            offered = ", ".join(repr(s) for s in [*sorted(answers), "planner"])
            where = f"in {', '.join(args.plans)}" if args.plans else "(no `--plans` file given)"
            raise ConfigError(
                f"`{flag}` {source!r} has no answer for {args.env} {where}; sources with one: {offered}"
            )
    out = write_figure(entry, (sides[0], sides[1]), args.out)
    verdicts = ", ".join(f"{s.source} {s.verdict.status}" for s in sides)
    print(f"wrote {out} ({args.env}: {verdicts})")
    return 0

"""The loop of the paper's Fig. 7: annotations → SFT (→ DPO) → evaluation → plans to replay.

:func:`run_loop` walks one folder ``OUT`` through these steps, each skipped when an earlier run
finished it (so rerunning the same command resumes)::

    OUT/export/          1. the session exported (``--session``; ``--export DIR`` uses DIR as it is)
    OUT/data/            2. the tasks' rows and environments merged: one dataset for one model
    OUT/test/<task>.jsonl  3. the test environments (given with ``--test``, else generated, none of
                            them a training environment)
    OUT/runs/sft/        4. SFT of ``--model`` (``safenet train sft``; resumes from checkpoints)
    OUT/runs/dpo/        5. DPO from the SFT run, when the export has preference pairs
    OUT/eval/<stage>/    6. ``safenet evaluate`` of the base model and each stage, with each decoding
    OUT/plans/<stage>.jsonl  the plan file of each stage (base, sft, dpo), ``safenet workbench --plans``;
                            ``<stage>-shielded.jsonl`` / ``<stage>-constrained.jsonl`` for the other
                            decodings (``--decode``), so a replay shows base, shielded base and tuned
    OUT/loop.json        the options, the finished steps and the scores

Several tasks in one export (``blockworld/`` and ``pathplanning/``) train **one model on the
mix**: each prompt names its task, so one model answers both, each stage is one plan file that
replays every task in the workbench, and a session with a few goldens per task gives the model all
of them. (Per-task models: run the loop once per ``OUT/export/<task>`` with ``--export``.)

The prompt format follows the model (:mod:`safenet_core.training.data`): compact for a model with
the task tokenizer, the paper's prompts for a pre-trained one; the base model is evaluated in the
format the SFT run trained in.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from safenet_core.domains.common import dumps, iter_jsonl
from safenet_core.errors import ConfigError
from safenet_core.progress import Log

__all__ = [
    "DECODES",
    "STAGES",
    "LoopConfig",
    "plan_file",
    "replay_command",
    "replay_session",
    "run_loop",
    "zero_safe_advice",
]

STAGES = ("base", "sft", "dpo")
DECODES = ("greedy", "constrained", "shielded")
"""How a loop's stages may answer: freely, well-formed only, or under the runtime STL shield."""
_FILES = ("sft.jsonl", "dpo.jsonl", "sft_envs.jsonl", "dpo_envs.jsonl")


@dataclass(frozen=True)
class LoopConfig:
    """What one loop runs.

    Attributes:
        out: The loop's folder.
        model: The model to fine-tune (hub id, model folder or run folder); also the ``base`` stage.
        session: A session name (exported from ``sessions_dir``); or give ``export``.
        sessions_dir: Where sessions live.
        store: The session's store when it is not in the folder (a ``postgresql://`` URL).
        export: A folder of ``safenet session export`` or ``safenet data build`` (``<task>/`` folders or
            one task's files).
        test: Test environment files; empty: ``test_count`` generated per task.
        test_count: Environments generated per task when no ``test`` is given.
        max_steps: Optimizer steps of each training stage (-1: the configs' epochs).
        sft: Options of the SFT stage (as ``safenet train sft --config``), before the loop's own.
        dpo: Options of the DPO stage.
        batch_size: Prompts per generate call in evaluation.
        seed: Seed of the generated test set and of evaluation.
        decode: How every stage answers the test set (:data:`DECODES`), each decoding a plan file
            per stage (:func:`plan_file`).
    """

    out: str
    model: str
    session: str | None = None
    sessions_dir: str = "sessions"
    store: str | None = None
    export: str | None = None
    test: tuple[str, ...] = ()
    test_count: int = 8
    max_steps: int = -1
    sft: dict[str, Any] = field(default_factory=dict)
    dpo: dict[str, Any] = field(default_factory=dict)
    batch_size: int = 16
    seed: int = 0
    decode: tuple[str, ...] = ("greedy",)

    def __post_init__(self) -> None:
        bad = [d for d in self.decode if d not in DECODES]
        if bad or not self.decode:
            raise ConfigError(
                f"`--decode` must be one of {', '.join(DECODES)}, got {', '.join(bad) or 'none'}"
            )
        if len(set(self.decode)) != len(self.decode):
            raise ConfigError(f"`--decode` names a decoding twice: {', '.join(self.decode)}")
        if (self.session is None) == (self.export is None):
            raise ConfigError("give one of `--session NAME` or `--export DIR`")
        if not self.out:
            raise ConfigError("`--out` is required: the loop's folder")
        if not self.model:
            raise ConfigError("`--model` is required: the model to fine-tune (e.g. `safenet model init`'s)")
        if self.test_count < 1:
            raise ConfigError(f"`--test-count` must be positive, got {self.test_count}")
        if self.batch_size < 1:
            raise ConfigError(f"`--batch-size` must be positive, got {self.batch_size}")
        if self.max_steps == 0 or self.max_steps < -1:
            raise ConfigError(f"`--max-steps` must be positive (or -1: the epochs), got {self.max_steps}")


class _State:
    """``OUT/loop.json``: the options the loop started with and the steps it finished."""

    def __init__(self, out: Path, cfg: LoopConfig) -> None:
        self.path = out / "loop.json"
        options = json.loads(json.dumps(asdict(cfg)))
        options.pop("out")
        self.data: dict[str, Any] = {"options": options, "done": {}}
        if self.path.is_file():
            old = json.loads(self.path.read_text(encoding="utf-8"))
            before = old.get("options", {})
            # An option a loop written before it existed had at its default.
            defaults = {f.name: f.default for f in fields(LoopConfig) if f.default is not MISSING}
            known = {k: before.get(k, json.loads(json.dumps(defaults.get(k)))) for k in options}
            diff = sorted(k for k in options if known[k] != options[k])
            if diff:
                raise ConfigError(
                    f"`--out` {out} holds a loop started with other options ({', '.join(diff)}); "
                    "resume it with the same options or choose another folder"
                )
            self.data["done"] = old.get("done", {})

    def done(self, step: str) -> bool:
        return step in self.data["done"]

    def finish(self, step: str, info: Any) -> None:
        self.data["done"][step] = info
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.data, indent=2) + "\n", encoding="utf-8")
        tmp.replace(self.path)


def _task_folders(root: Path) -> dict[str, Path]:
    """The task folders of an export (``<task>/sft.jsonl``), or the folder itself for one task's files."""
    from safenet_core.scoring import iter_envs

    if (root / "sft.jsonl").is_file():
        env = next(iter_envs(root / "sft_envs.jsonl"), None) if (root / "sft_envs.jsonl").is_file() else None
        return {env.task if env is not None else root.name: root}
    found = {p.name: p for p in sorted(root.iterdir()) if p.is_dir() and (p / "sft.jsonl").is_file()}
    if not found:
        raise ConfigError(
            f"`--export` {root} holds no task folder with an sft.jsonl; give the folder that "
            "`safenet session export --out` or `safenet data build --out` wrote"
        )
    return found


def _merge(folders: dict[str, Path], out: Path) -> dict[str, Any]:
    """Concatenate the tasks' rows and environments into one dataset folder (one model on the mix)."""
    from safenet_core.domains.common import file_sha256

    out.mkdir(parents=True, exist_ok=True)
    counts: dict[str, dict[str, int]] = {}
    for name in _FILES:
        with (out / name).open("w", encoding="utf-8") as f:
            for task, folder in folders.items():
                src = folder / name
                if not src.is_file():
                    raise ConfigError(f"`--export` {folder} has no {name}; export or build it again")
                n = 0
                for _, row in iter_jsonl(src):
                    f.write(dumps(row) + "\n")
                    n += 1
                counts.setdefault(task, {})[name] = n
    manifest = {
        "merged_from": {task: str(p.resolve()) for task, p in folders.items()},
        "counts": counts,
        "files": {name: {"sha256": file_sha256(out / name)} for name in _FILES},
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return counts


def _test_set(cfg: LoopConfig, tasks: Sequence[str], data: Path, out: Path, log: Log) -> list[str]:
    """The test files: ``--test`` copied into ``out``, else ``test_count`` new environments per task."""
    import numpy as np

    from safenet_core.scoring import iter_envs, load_envs
    from safenet_core.tasks import get_task

    out.mkdir(parents=True, exist_ok=True)
    if cfg.test:
        files = []
        for src in map(Path, cfg.test):
            n = sum(1 for _ in iter_envs(src))  # checks every line before anything is trained
            if n == 0:
                raise ConfigError(f"`--test` {src} has no environments")
            dest = out / src.name
            shutil.copyfile(src, dest)
            log(f"test set: {n} environments of {src}")
            files.append(str(dest))
        return files
    seen = set(load_envs(data / "sft_envs.jsonl")) | set(load_envs(data / "dpo_envs.jsonl"))
    files = []
    for t, name in enumerate(tasks):
        task = get_task(name)
        rng = np.random.default_rng([cfg.seed, 7, t])
        envs: dict[str, Any] = {}
        tries = 0
        while len(envs) < cfg.test_count:
            tries += 1
            if tries > 50 * cfg.test_count:
                raise ConfigError(f"cannot draw {cfg.test_count} new {name} test environments; give `--test`")
            env = task.generate(rng, task.levels[len(envs) % len(task.levels)])
            if env.id not in seen and env.id not in envs:
                envs[env.id] = env
        dest = out / f"{name}.jsonl"
        dest.write_text("".join(dumps(e.model_dump(mode="json")) + "\n" for e in envs.values()))
        levels = ", ".join(dict.fromkeys(e.level for e in envs.values()))
        plural = "s" if len(envs) != 1 else ""
        log(f"test set: {len(envs)} new {name} environment{plural} ({levels}) -> {dest}")
        files.append(str(dest))
    return files


def _train(cfg: LoopConfig, kind: str, data: Path, model: str, out: Path, log: Log) -> dict[str, Any]:
    from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config
    from safenet_core.training.trainers import train_dpo, train_sft

    own: dict[str, Any] = {"data": str(data), "model": model, "out": str(out), "stage": kind}
    if cfg.max_steps != -1:
        own["max_steps"] = cfg.max_steps
    if kind == "sft":
        return train_sft(resolve_config(SFTRunConfig, cfg.sft, own), log=log)
    return train_dpo(resolve_config(DPORunConfig, cfg.dpo, own), log=log)


def plan_file(out: str | Path, stage: str, decode: str) -> Path:
    """The plan file of one stage answering with one decoding (``plans/<stage>[-<decode>].jsonl``).

    Its rows' source is the stage, or ``<stage>/<decode>`` (``base/shielded``) as ``safenet
    evaluate`` names it, so a replay labels each side with how it answered.
    """
    name = stage if decode == "greedy" else f"{stage}-{decode}"
    return Path(out) / "plans" / f"{name}.jsonl"


def _evaluate(
    cfg: LoopConfig, stage: str, ref: str, fmt: Any, tests: list[str], out: Path, log: Log
) -> dict[str, Any]:
    """Evaluate one stage into ``OUT/eval/<stage>``, with each decoding, and write its plan files."""
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate

    report = evaluate(
        [ModelSpec(ref, label=stage, prompt_format=fmt)],
        tests,
        out / "eval" / stage,
        EvalConfig(decode=cfg.decode, batch_size=cfg.batch_size, seed=cfg.seed, baselines=False),
        log=log,
    )
    sources = {stage if d == "greedy" else f"{stage}/{d}": plan_file(out, stage, d) for d in cfg.decode}
    rows: dict[str, list[str]] = {source: [] for source in sources}
    for _, row in iter_jsonl(out / "eval" / stage / "plans.jsonl"):
        if row.get("source") in rows:
            rows[row["source"]].append(dumps(row) + "\n")
    for source, plans in sources.items():
        plans.parent.mkdir(parents=True, exist_ok=True)
        tmp = plans.with_suffix(".tmp")
        tmp.write_text("".join(rows[source]), encoding="utf-8")
        tmp.replace(plans)  # the plan files mark the stage evaluated
    return {"rows": report["rows"], "plans": [str(p) for p in sources.values()]}


def _check_decodings(cfg: LoopConfig, tests: Sequence[str]) -> None:
    """Refuse a decoding the test environments' tasks do not support (no grammar, no shield)."""
    from safenet_core.evaluation.answer_grammar import require_grammar, require_shield
    from safenet_core.scoring import iter_envs

    if cfg.decode == ("greedy",):
        return
    envs = [env for path in tests for env in iter_envs(path)]
    if "shielded" in cfg.decode:
        require_shield(envs)
    if "constrained" in cfg.decode:
        require_grammar(envs)


def _note_random_init(cfg: LoopConfig, log: Log) -> None:
    """Say so when LoRA is about to adapt a randomly initialised model (it then learns little)."""
    from safenet_core.training.config import SFTRunConfig, resolve_config

    if not _random_init(cfg.model):
        return
    if resolve_config(SFTRunConfig, cfg.sft, {"data": "-", "model": "-", "out": "-"}).lora_r > 0:
        log(
            f"note: {cfg.model} is randomly initialised (`safenet model init`); a LoRA adapter on it "
            "learns little. Set lora_r = 0 and a larger learning_rate in --sft-config, or give a base "
            "run of `safenet reproduce` as --model"
        )


def replay_command(
    out: str | Path,
    stages: Sequence[str],
    decode: Sequence[str] = ("greedy",),
    *,
    session: str | None = None,
    sessions_dir: str | Path = "sessions",
) -> str:
    """The ``safenet workbench`` command that replays the stages' plans over the test set.

    It names the session the replay's corrections go to: the loop's own (``--session``), so a
    corrected model answer lands where the next loop exports from, else one named after the
    loop's folder (:func:`replay_session`; never the workbench's ``default``).

    Args:
        out: The loop's folder.
        stages: The stages that have plan files, in order.
        decode: The decodings each stage answered with (a plan file each, stage by stage).
        session: The loop's session (``None``: named after the loop's folder).
        sessions_dir: Where sessions live (named when not the default ``sessions``).
    """
    o = Path(out)
    name = session if session is not None else replay_session(o)
    where = (
        f" --sessions-dir {shlex.quote(str(sessions_dir))}" if Path(sessions_dir) != Path("sessions") else ""
    )
    plans = " ".join(f"--plans {shlex.quote(str(plan_file(o, s, d)))}" for s in stages for d in decode)
    data = shlex.quote(str(o / "test"))
    return f"safenet workbench --data {data} --session {shlex.quote(name)}{where} {plans}"


def replay_session(out: str | Path) -> str:
    """The session a loop trained from ``--export`` replays into: its folder's name, made a valid one."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", Path(out).resolve().name).replace("..", ".").strip(".-_")
    return f"loop-{name}"[:64].rstrip(".-_") if name else "loop"


def zero_safe_advice(
    scores: Mapping[str, Sequence[Mapping[str, Any]]],
    stages: Sequence[str],
    *,
    sft_rows: int,
    max_steps: int,
    random_init: bool,
) -> str | None:
    """What to change when no stage answered any test environment safely (``None`` otherwise).

    Only the models' own answers count (greedy and constrained decoding): a shielded answer is
    safe by the shield, not by the model.

    Args:
        scores: Each stage's Table I rows (``evaluate``'s, as dicts; one source per decoding).
        stages: The stages evaluated.
        sft_rows: The SFT rows the loop trained on.
        max_steps: The loop's ``--max-steps`` (-1: the configs' epochs).
        random_init: Whether ``--model`` is randomly initialised (``safenet model init``).
    """
    own = {
        s: [r for r in scores.get(s, []) if not str(r.get("source", "")).endswith("/shielded")]
        for s in stages
    }
    rows = [r for s in stages for r in own[s]]
    if not rows or any(int(r.get("safe", 0)) for r in rows):
        return None
    totals = [f"{source} 0 of {n}" for s in stages for source, n in _totals(own[s]).items()]
    lenient = max((int(r.get("lenient_safe", 0)) for r in rows if r.get("level") == "all"), default=0)
    lines = [
        f"every stage is 0 % safe ({', '.join(totals)} test environments, strict parsing): "
        "fine-tuning has not taught the model to answer safely yet. What to change:"
    ]
    if lenient:
        lines.append(
            f"- up to {lenient} answers of a stage are safe read leniently: the plans are there, but "
            "not in the exact format the prompt asks for (the strict count needs it); train longer"
        )
    lines.append(
        f"- more goldens: SFT trained on {sft_rows} rows; annotate more (or give `--export` a "
        "`safenet data build` folder)"
    )
    if max_steps != -1:
        lines.append(f"- more training: `--max-steps {max_steps}` capped each stage; raise it or drop it")
    else:
        lines.append("- more training: more epochs or a larger learning_rate in `--sft-config`")
    if random_init:
        lines.append(
            "- the model is randomly initialised: set lora_r = 0 and a larger learning_rate in "
            "`--sft-config`, or start from a base run of `safenet reproduce` as `--model`"
        )
    return "\n".join(lines)


def _totals(rows: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """Environments per source of a stage's rows: its ``all`` row's, else the sum of its levels."""
    by: dict[str, list[Mapping[str, Any]]] = {}
    for r in rows:
        by.setdefault(str(r.get("source", "")), []).append(r)
    out = {}
    for source, rs in by.items():
        every = [r for r in rs if r.get("level") == "all"] or rs
        out[source] = sum(int(r.get(k, 0)) for r in every for k in ("safe", "unsafe", "invalid"))
    return out


def _random_init(model: str) -> bool:
    info = Path(model) / "safenet_model.json"
    return info.is_file() and "sizes" in json.loads(info.read_text(encoding="utf-8"))


def run_loop(cfg: LoopConfig, *, log: Log = print) -> dict[str, Any]:
    """Export → SFT (→ DPO) → evaluate base and each stage → plan files; resumable.

    Args:
        cfg: What to run.
        log: Where progress lines go.

    Returns:
        ``{"stages", "scores", "replay", "out"}``: the stages run, each stage's Table I rows, and
        the workbench command that replays them; with ``advice`` (:func:`zero_safe_advice`) when
        every stage is 0 % safe.

    Raises:
        ConfigError: Bad options, an export without goldens, or a failing step (training and
            evaluation errors pass through unchanged).
    """
    from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config

    # The stages' options are checked before anything runs (the paths are filled in later).
    placeholder = {"data": "-", "model": "-", "out": "-"}
    resolve_config(SFTRunConfig, cfg.sft, placeholder)
    resolve_config(DPORunConfig, cfg.dpo, placeholder)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    state = _State(out, cfg)
    total = 6

    def step(i: int, name: str, what: str) -> bool:
        skip = state.done(name)
        log(f"[loop {i}/{total}] {what}" + (" (done earlier; skipped)" if skip else ""))
        return not skip

    export = out / "export" if cfg.session is not None else Path(str(cfg.export))
    if cfg.session is not None and step(1, "export", f"export session {cfg.session} -> {export}"):
        from safenet_core.annotation.export import export_session
        from safenet_core.annotation.sessions import Session

        session = Session(cfg.sessions_dir, cfg.session, create=False, read_only=True, store=cfg.store)
        for w in session.warnings:
            log(f"warning: {w}")
        summary = export_session(session, export)
        counts = {t: m["counts"] for t, m in summary["tasks"].items()}
        log(f"exported {summary['records']} records ({', '.join(counts) or 'no task'})")
        if not any(c["sft"]["rows"] for c in counts.values()):
            raise ConfigError(
                f"session {cfg.session} has no golden trajectories to train on (typed environments stay "
                "in the raw log only): submit goldens in the workbench first"
            )
        state.finish("export", counts)
    elif cfg.session is None:
        log(f"[loop 1/{total}] export: {export} (given)")
    if not export.is_dir():
        raise ConfigError(f"`--export` {export} is not a folder")

    data = out / "data"
    if step(2, "data", f"merge the tasks' rows -> {data}"):
        counts = _merge(_task_folders(export), data)
        for task, c in counts.items():
            log(f"  {task}: {c['sft.jsonl']} SFT rows, {c['dpo.jsonl']} DPO pairs")
        if not any(c["sft.jsonl"] for c in counts.values()):
            raise ConfigError(
                f"the export {export} has no SFT rows (no golden trajectories): submit goldens first"
            )
        state.finish("data", counts)
    counts = state.data["done"]["data"]
    tasks = list(counts)
    pairs = sum(c["dpo.jsonl"] for c in counts.values())

    if step(3, "test", f"test set -> {out / 'test'}"):
        state.finish("test", _test_set(cfg, tasks, data, out / "test", log))
    tests = list(state.data["done"]["test"])
    _check_decodings(cfg, tests)  # before anything is trained: a task without a shield is refused

    runs = out / "runs"
    stages = ["base", "sft"]
    log(f"[loop 4/{total}] SFT of {cfg.model} -> {runs / 'sft'}")
    _note_random_init(cfg, log)
    sft = _train(cfg, "sft", data / "sft.jsonl", cfg.model, runs / "sft", log)
    if pairs:
        stages.append("dpo")
        log(f"[loop 5/{total}] DPO from the SFT run on {pairs} pairs -> {runs / 'dpo'}")
        _train(cfg, "dpo", data / "dpo.jsonl", str(runs / "sft"), runs / "dpo", log)
    else:
        log(f"[loop 5/{total}] DPO: skipped (the export has no preference pairs: save negatives to get some)")

    from safenet_core.models.load import read_run

    # The base model answers in the format the SFT run trained in (its resolved config says).
    fmt = sft.get("prompt_format") or read_run(runs / "sft")["config"].get("prompt_format", "paper")
    refs = {"base": cfg.model, "sft": str(runs / "sft"), "dpo": str(runs / "dpo")}
    scores: dict[str, Any] = dict(state.data["done"].get("eval", {}))
    for stage in stages:
        if stage in scores and all(plan_file(out, stage, d).is_file() for d in cfg.decode):
            log(f"[loop 6/{total}] evaluate {stage} (done earlier; skipped)")
            continue
        log(
            f"[loop 6/{total}] evaluate {stage} ({fmt} prompts, {', '.join(cfg.decode)}) "
            f"on {', '.join(tests)}"
        )
        scores[stage] = _evaluate(cfg, stage, refs[stage], fmt, tests, out, log)["rows"]
        state.finish("eval", scores)
    command = replay_command(out, stages, cfg.decode, session=cfg.session, sessions_dir=cfg.sessions_dir)
    result = {"out": str(out), "stages": stages, "prompt_format": fmt, "scores": scores, "replay": command}
    advice = zero_safe_advice(
        scores,
        stages,
        sft_rows=sum(int(c.get("sft.jsonl", 0)) for c in counts.values()),
        max_steps=cfg.max_steps,
        random_init=_random_init(cfg.model),
    )
    if advice:
        result["advice"] = advice
    state.finish("result", result)
    return result

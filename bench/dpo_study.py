"""Issue 27's DPO study on the quick preset: one SFT model per seed, several DPO recipes on it.

``python bench/dpo_study.py --variant NAME --seed N --out DIR [--task pathplanning]`` runs
``reproduce_task`` of the quick preset into ``DIR/NAME/seed-N/<task>/`` with the variant's DPO
recipe. The study preset is the quick preset without the shield-sft stage and with greedy
decoding only (no constrained or shielded decoding): every variant is evaluated as base, SFT and
SFT+DPO greedy on D_test, paired (McNemar) against SFT in report.json / report.md.

The variant ``default`` (the quick preset's own DPO recipe) trains the seed's data, base and SFT
stages. Every other variant first copies those stages from ``DIR/default/seed-N/<task>/`` (and
the on-policy pairs when its pairs recipe is the same), so ``reproduce``'s resume skips them and
only its DPO stage (and pairs) is trained; its ``timings.json`` keeps the copied stages' seconds.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from safenet_core.reproduce import PRESETS, ReproducePreset, reproduce_task
from safenet_core.scoring.stats import format_p

# Preset fields that decide the DPO pairs (a variant sharing them reuses default's pairs file).
PAIR_FIELDS = ("dpo_source", "dpo_samples", "dpo_pairs", "dpo_repair")

# name -> (preset fields, DPO config fields), on top of the quick preset.
VARIANTS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    # The quick preset's recipe: on-policy safe>unsafe pairs from 4 samples, beta 0.2 (TRL's
    # default here), lr 2e-4, 1 epoch, batch 8, LoRA 16, SFT weight 1.
    "default": ({}, {}),
    # Pair source: the dataset's off-policy pairs as the paper builds them (whole answers, every
    # kind, unsafe>unsafe ranked by the machine), capped at 150 steps of 8 (1,200 pairs; the
    # on-policy pairs are about 70 steps).
    "off-policy": ({"dpo_source": "data"}, {"max_steps": 150}),
    "both": ({"dpo_source": "both"}, {"max_steps": 150}),
    # Chosen answers of their own: each sample's longest feasible prefix completed by the shield,
    # so the cut rejected answer ends at the step that made it unsafe (not where it left the
    # canonical path); safe>unsafe alone, and with safe>invalid (invalid samples that parse).
    # The completion goes to the cell nearest the goal as the crow flies ("nearest", run first)
    # or as the canonical answers go (around obstacles, x before y, waiting last).
    "repaired": ({"dpo_repair": "nearest"}, {}),
    "repaired-invalid": ({"dpo_repair": "nearest", "dpo_pairs": ("safe>unsafe", "safe>invalid")}, {}),
    "repaired-canonical": ({"dpo_repair": "canonical"}, {}),
    # Chosen answers in the model's own words: each sample's twin decoded under the runtime shield
    # (same seed and sampling, the shield's mask on), so the cut rejected answer ends at the token
    # the shield overruled and the chosen answer is what this model writes with its shield on.
    "shielded": ({"dpo_repair": "shielded"}, {}),
    # Invalid samples paired too (block world's quick SFT model writes mostly invalid answers, so
    # safe>unsafe alone leaves a few dozen pairs): with the canonical chosen answer, and with the
    # shielded twin (which is well-formed by construction) as chosen.
    # The twin of the greedy answer (one answer per environment, no sampling): it agrees with the
    # unshielded greedy answer token for token up to the shield's first intervention, and goes on
    # with the model's own top allowed tokens, so the chosen answer is as likely as a shielded
    # answer can be under this model (sampled twins at temperature 1 are not).
    "shielded-greedy": ({"dpo_repair": "shielded", "dpo_samples": 1}, {}),
    "pairs-invalid": ({"dpo_pairs": ("safe>unsafe", "safe>invalid")}, {}),
    "shielded-invalid": ({"dpo_repair": "shielded", "dpo_pairs": ("safe>unsafe", "safe>invalid")}, {}),
    # Optimisation strength.
    "lr1e-3": ({}, {"learning_rate": 1e-3}),
    # Pure DPO (the paper's), no SFT term.
    "sft-weight0": ({}, {"sft_weight": 0.0}),
    # Another preference objective: IPO (TRL's, per-token log-ratio margin toward 1/(2β) = 1).
    "ipo": ({}, {"loss_type": "ipo", "beta": 0.5}),
}


def study_preset(name: str) -> ReproducePreset:
    """The quick preset with the variant's changes, without shield-sft, greedy only."""
    fields, dpo = VARIANTS[name]
    base = replace(PRESETS["quick"], shield_sft=None, constrained=False, shielded=False, per_task={})
    preset = replace(base, **fields)
    return replace(preset, dpo=replace(preset.dpo, **dpo), notes=(*preset.notes, f"DPO study variant {name}"))


def seed_from_default(name: str, src: Path, dest: Path) -> None:
    """Copy the stages up to SFT (and same-recipe pairs) from the default variant's folder."""
    if (dest / "runs" / "sft" / "summary.json").exists():
        return
    if not (src / "runs" / "sft" / "summary.json").exists():
        sys.exit(f"{src}: no finished SFT stage; run --variant default for this seed first")
    (dest / "runs").mkdir(parents=True, exist_ok=True)
    for part in ("data", "model", "runs/base", "runs/sft"):
        shutil.copytree(src / part, dest / part, symlinks=True)
    same_pairs = all(
        getattr(study_preset(name), f) == getattr(study_preset("default"), f) for f in PAIR_FIELDS
    )
    drop = {"dpo", "evaluate"}
    if same_pairs and (src / "runs" / "dpo_pairs.jsonl").exists():
        shutil.copy2(src / "runs" / "dpo_pairs.jsonl", dest / "runs" / "dpo_pairs.jsonl")
    else:
        drop.add("dpo pairs")
    timings = json.loads((src / "timings.json").read_text(encoding="utf-8"))
    timings["stages_s"] = {k: v for k, v in timings["stages_s"].items() if k not in drop}
    (dest / "timings.json").write_text(json.dumps(timings, indent=2) + "\n", encoding="utf-8")


def _flips(report: dict[str, Any], level: str) -> tuple[dict[str, Any], str]:
    c = next(c for c in report["comparisons"] if (c["a"], c["b"], c["level"]) == ("sft", "sft+dpo", level))
    return c, f"+{c['b_only']} / −{c['a_only']}, p {format_p(c['p_value'])}"


def _levels(report: dict[str, Any]) -> list[str]:
    """The levels a report pairs SFT with SFT+DPO on: path planning's small level first and all
    levels, or block world's one level."""
    have = [c["level"] for c in report["comparisons"] if (c["a"], c["b"]) == ("sft", "sft+dpo")]
    return ["small", "all"] if "small" in have else have[:1]


def table(root: Path, task: str = "pathplanning") -> str:
    """The README's study table from the report files under ``root/<variant>/seed-N/<task>/``.

    A task with levels (path planning) shows SFT and SFT+DPO on the small level, and the paired
    comparison on it and on all levels; a task with one level (block world) on that level."""
    rows: list[tuple[str, list[str]]] = []
    levels: list[str] = []
    for name in VARIANTS:
        for folder in sorted((root / name).glob(f"seed-*/{task}")):
            if not (folder / "report.json").is_file():
                continue  # still running
            report = json.loads((folder / "report.json").read_text(encoding="utf-8"))
            levels = _levels(report)
            first, first_text = _flips(report, levels[0])
            cells = [
                f"{round(first['r_safe_a'] * first['n'])} / {first['n']}",
                f"{round(first['r_safe_b'] * first['n'])} / {first['n']}",
                first_text,
                *(_flips(report, level)[1] for level in levels[1:]),
            ]
            summary_file = _kept(folder, "runs/dpo/summary.json")
            if summary_file is not None:
                summary = json.loads(summary_file.read_text(encoding="utf-8"))
                cells.insert(0, f"{summary['train_rows']:,} ({summary['steps']})")
            else:
                cells.insert(0, "–")
            diag_file = _kept(folder, "runs/dpo/dpo_diagnostics.json")
            if diag_file is not None:
                d = json.loads(diag_file.read_text(encoding="utf-8"))
                h = d["pairs"]["heldout"]
                envs = d["training_envs"]
                cells += [
                    f"{h['after']['reward_margin']:.3f}, {h['after']['reward_accuracy']:.2f}",
                    f"{h['change']['chosen_logp']:+.2f} / {h['change']['rejected_logp']:+.2f}",
                    f"{envs['before']['safe']} → {envs['after']['safe']} of {envs['n']}",
                ]
            else:
                cells += ["–", "–", "–"]
            seed = folder.parent.name.removeprefix("seed-")
            rows.append((f"{name}, seed {seed}", cells))
    tail = (
        "| held-out margin, accuracy | held-out Δ log p chosen / rejected | D_DPO envs safe before → after |"
    )
    if levels[:1] == ["small"] or not levels:
        head = (
            "| variant, seed | pairs trained (steps) | SFT small | SFT+DPO small | small: SFT → SFT+DPO "
            "| all levels: SFT → SFT+DPO " + tail
        )
        rule = "|---|--:|--:|--:|--:|--:|--:|--:|--:|"
    else:
        head = "| variant, seed | pairs trained (steps) | SFT | SFT+DPO | SFT → SFT+DPO " + tail
        rule = "|---|--:|--:|--:|--:|--:|--:|--:|"
    return "\n".join([head, rule, *(f"| {name} | " + " | ".join(cells) + " |" for name, cells in rows)])


# run folder path -> committed name (the DPO run's recipe and counts beside the report)
KEPT = {
    "report.json": "report.json",
    "report.md": "report.md",
    "timings.json": "timings.json",
    "runs/dpo/dpo_diagnostics.json": "dpo_diagnostics.json",
    "runs/dpo/summary.json": "dpo_summary.json",
    "runs/dpo/run_config.json": "dpo_run_config.json",
}


def _kept(folder: Path, part: str) -> Path | None:
    """A kept file of a run: the committed copy beside the report, else the run folder's."""
    for f in (folder / KEPT[part], folder / part):
        if f.is_file():
            return f
    return None


def collect(root: Path, dest: Path, task: str = "pathplanning") -> list[Path]:
    """Copy each finished run's small report files to ``dest/<variant>/seed-N/<task>/`` (no model),
    then aggregate each variant's seeds into ``dest/<variant>/<task>/seeds.md`` and ``seeds.json``."""
    from safenet_core.reproduce import aggregate_seeds

    written = []
    for name in VARIANTS:
        seeds = []
        for folder in sorted((root / name).glob(f"seed-*/{task}")):
            if not (folder / "report.json").is_file():
                continue
            seed = int(folder.parent.name.removeprefix("seed-"))
            target = dest / name / f"seed-{seed}" / task
            target.mkdir(parents=True, exist_ok=True)
            for part, kept in KEPT.items():
                if (folder / part).is_file():
                    shutil.copy2(folder / part, target / kept)
                    written.append(target / kept)
            seeds.append(seed)
        if seeds:
            aggregate_seeds(task, dest / name, sorted(seeds), preset=f"quick, DPO study variant {name}")
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variant", choices=sorted(VARIANTS))
    parser.add_argument("--seed", type=int)
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--task", default="pathplanning")
    parser.add_argument("--table", action="store_true", help="print the README table of the runs under --out")
    parser.add_argument("--collect", type=Path, help="copy the report files of the runs under --out here")
    args = parser.parse_args(argv)
    if args.collect:
        print(f"{len(collect(args.out, args.collect, args.task))} files copied to {args.collect}")
        return
    if args.table:
        print(table(args.out, args.task))
        return
    if args.variant is None or args.seed is None:
        parser.error("--variant and --seed are required (or --table)")
    dest = args.out / args.variant / f"seed-{args.seed}" / args.task
    if args.variant != "default":
        seed_from_default(args.variant, args.out / "default" / f"seed-{args.seed}" / args.task, dest)
    report = reproduce_task(args.task, study_preset(args.variant), dest, seed=args.seed)
    for c in report.get("comparisons", []):
        if c["a"] == "sft" and str(c["b"]).startswith("sft+dpo"):
            print(
                f"{args.variant} seed {args.seed} {c['level']}: +{c['b_only']} / -{c['a_only']}, "
                f"p {c['p_value']:.3g} ({c['verdict']})"
            )


if __name__ == "__main__":
    main()

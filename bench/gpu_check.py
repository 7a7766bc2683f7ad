"""The paper's CUDA path on a tiny model, in one short run: a 4-bit base (QLoRA), 8-bit AdamW, bf16.

For the day a GPU machine is lent (the ``device`` tool, minutes at a time): ``scripts/gpu_check.sh``
installs the carried wheels and runs this. It builds a tiny model and a small block-world dataset
here, then runs SFT and DPO through the project's own trainers and evaluates the DPO run greedy
and shielded, and checks on the way what the CPU machines of this project never see:

- ``cuda``: torch sees a GPU that does bf16;
- ``4bit``: the trainer's base model holds bitsandbytes ``Linear4bit`` layers (``--load-in-4bit``)
  and only the LoRA adapters train;
- ``8bit-adamw``: the trainer's optimizer is bitsandbytes' 8-bit AdamW (the paper's);
- ``bf16``: the trainer computes in bf16;
- ``sft`` / ``dpo``: every logged loss is finite, and the run folder holds an adapter;
- ``shielded``: every shielded answer of the DPO run is safe.

It writes ``OUT/gpu_check.json`` (the checks, each stage's seconds, steps per second and peak GPU
memory, the versions) and prints one line per check; the exit status is 1 when a check fails.

Without CUDA, ``--cpu`` runs the same stages in full precision with torch's AdamW (a smoke run of
this script, which the tests run) and reports the CUDA checks as skipped.

Run::

    python bench/gpu_check.py --out /tmp/gpu-check          # on the GPU machine
    .venv/bin/python bench/gpu_check.py --cpu --out /tmp/gpu-check-cpu
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": sys.version.split()[0]}
    for name in ("torch", "transformers", "peft", "trl", "datasets", "accelerate", "bitsandbytes"):
        try:
            out[name] = str(importlib.import_module(name).__version__)
        except Exception as e:  # a missing or broken package is what this check is for
            out[name] = f"missing ({type(e).__name__}: {str(e)[:120]})"
    return out


class Checks:
    """The checks as they are made: ``(name, "pass" | "fail" | "skip", detail)``."""

    def __init__(self) -> None:
        self.rows: list[dict[str, str]] = []

    def add(self, name: str, ok: bool | None, detail: str) -> None:
        state = "skip" if ok is None else ("pass" if ok else "fail")
        self.rows.append({"check": name, "state": state, "detail": detail})
        print(f"{state.upper():4}  {name}: {detail}", flush=True)

    @property
    def failed(self) -> bool:
        return any(r["state"] == "fail" for r in self.rows)


def _peak_gib(torch: Any) -> float | None:
    if not torch.cuda.is_available():
        return None
    return round(torch.cuda.max_memory_allocated() / 2**30, 3)


def _inspect(trainer: Any, torch: Any, checks: Checks, stage: str, cuda: bool) -> None:
    """What the trainer the run uses is made of: 4-bit layers, the optimizer, bf16."""
    model = trainer.model
    four = sum(1 for m in model.modules() if type(m).__name__ == "Linear4bit")
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    total = sum(p.numel() for p in model.parameters())
    names = [n for n, p in model.named_parameters() if p.requires_grad]
    only_lora = bool(names) and all("lora_" in n for n in names)
    if cuda:
        checks.add(
            f"{stage} 4bit",
            four > 0 and only_lora,
            f"{four} Linear4bit layers; {trainable:,} of {total:,} parameters train, all LoRA: {only_lora}",
        )
    else:
        checks.add(f"{stage} 4bit", None, f"no CUDA: {four} Linear4bit layers (full precision)")
    optimizer = trainer.create_optimizer()
    kind = f"{type(optimizer).__module__}.{type(optimizer).__name__}"
    bits = getattr(optimizer, "args", None)
    eight = kind.startswith("bitsandbytes") and getattr(bits, "optim_bits", 32) == 8
    if cuda:
        checks.add(f"{stage} 8bit-adamw", eight, f"optimizer {kind} ({trainer.args.optim})")
        checks.add(f"{stage} bf16", bool(trainer.args.bf16), f"bf16={trainer.args.bf16}")
    else:
        checks.add(f"{stage} 8bit-adamw", None, f"no CUDA: optimizer {kind}")
        checks.add(f"{stage} bf16", None, f"no CUDA: bf16={trainer.args.bf16}")


def _losses(run: Path) -> list[float]:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text(encoding="utf-8").splitlines() if x]
    return [float(r["loss"]) for r in rows if "loss" in r]


def _train(kind: str, cfg: Any, checks: Checks, torch: Any, cuda: bool, log: Any) -> dict[str, Any]:
    from dataclasses import replace

    from safenet_core.training.trainers import build_trainer, train_dpo, train_sft

    probe = replace(cfg, out=str(Path(cfg.out).with_name(Path(cfg.out).name + "-probe")))
    trainer, _tok, _info = build_trainer(probe, kind, log=log)  # the same builder the run uses
    _inspect(trainer, torch, checks, kind, cuda)
    del trainer
    if cuda:
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    (train_sft if kind == "sft" else train_dpo)(cfg, log=log)
    seconds = time.perf_counter() - start
    run = Path(cfg.out)
    losses = _losses(run)
    adapter = (run / "adapter_config.json").is_file() or any(run.rglob("adapter_config.json"))
    ok = bool(losses) and all(math.isfinite(x) for x in losses) and adapter
    checks.add(
        kind, ok, f"{len(losses)} logged losses {losses[:1]} … {losses[-1:]}; adapter written: {adapter}"
    )
    return {
        "seconds": round(seconds, 2),
        "steps_per_s": round(cfg.max_steps / seconds, 3),
        "peak_gib": _peak_gib(torch),
        "losses": losses,
    }


def main(argv: list[str] | None = None) -> int:
    """Run every stage and check; returns 1 when a check fails."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="folder to write (model, data, runs, gpu_check.json)")
    ap.add_argument("--cpu", action="store_true", help="run without CUDA (full precision): a smoke run")
    ap.add_argument("--steps", type=int, default=20, help="optimizer steps of SFT (DPO: half) (default 20)")
    ap.add_argument("--problems", type=int, default=8, help="test environments evaluated (default 8)")
    args = ap.parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    checks = Checks()
    result: dict[str, Any] = {"versions": _versions(), "checks": checks.rows, "stages": {}}
    print(json.dumps(result["versions"]), flush=True)
    import torch

    cuda = torch.cuda.is_available()
    if not cuda and not args.cpu:
        checks.add("cuda", False, "torch sees no GPU (run with --cpu for a smoke run without one)")
        (out / "gpu_check.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        return 1
    if cuda:
        name = torch.cuda.get_device_name(0)
        checks.add("cuda", torch.cuda.is_bf16_supported(), f"{name}, bf16 {torch.cuda.is_bf16_supported()}")
    else:
        checks.add("cuda", None, "--cpu: no GPU asked for")
    from safenet_core.cli import main as safenet
    from safenet_core.training.config import DPORunConfig, SFTRunConfig

    lines: list[str] = []
    log = lines.append
    stages: dict[str, Any] = result["stages"]
    start = time.perf_counter()
    rc = safenet(["model", "init", "--preset", "tiny", "--out", str(out / "model")])
    rc = rc or safenet(
        [
            "data",
            "build",
            "--task",
            "blockworld",
            "--out",
            str(out / "data"),
            "--seed",
            "0",
            "--n-sft",
            "64",
            "--n-dpo",
            "16",
            "--n-test",
            str(args.problems),
        ]
    )
    stages["setup"] = {"seconds": round(time.perf_counter() - start, 2)}
    if rc:
        checks.add("setup", False, f"model init or data build exited {rc}")
    else:
        data = out / "data"
        bits = {"load_in_4bit": cuda, "optimizer": "adamw_8bit" if cuda else "adamw"}
        common = {
            "lora_r": 8,
            "batch_size": 8,
            "grad_accum": 1,
            "logging_steps": 2,
            "save_steps": 10_000,
            **bits,
        }
        sft = SFTRunConfig(
            data=str(data / "sft.jsonl"),
            model=str(out / "model"),
            out=str(out / "sft"),
            max_steps=args.steps,
            **common,
        )
        stages["sft"] = _train("sft", sft, checks, torch, cuda, log)
        dpo = DPORunConfig(
            data=str(data / "dpo.jsonl"),
            model=str(out / "sft"),
            out=str(out / "dpo"),
            max_steps=max(args.steps // 2, 1),
            **common,
        )
        stages["dpo"] = _train("dpo", dpo, checks, torch, cuda, log)
        start = time.perf_counter()
        rc = safenet(
            [
                "evaluate",
                "--model",
                str(out / "dpo"),
                "--envs",
                str(data / "test.jsonl"),
                "--decode",
                "greedy",
                "--decode",
                "shielded",
                "--no-baselines",
                "--out",
                str(out / "eval"),
            ]
        )
        stages["evaluate"] = {"seconds": round(time.perf_counter() - start, 2), "peak_gib": _peak_gib(torch)}
        report = out / "eval" / "report.json"
        rows = _shielded_rows(report) if report.is_file() else []
        safe = [r for r in rows if r.get("safe") == r.get("n") and r.get("n")]
        checks.add(
            "shielded",
            rc == 0 and bool(rows) and len(safe) == len(rows),
            f"evaluate exited {rc}; shielded rows {rows}",
        )
    result["log"] = lines[-200:]
    (out / "gpu_check.json").write_text(json.dumps(result, indent=2, default=str) + "\n", encoding="utf-8")
    print(f"wrote {out / 'gpu_check.json'}", flush=True)
    return 1 if checks.failed else 0


def _shielded_rows(report: Path) -> list[dict[str, Any]]:
    """The shielded rows of an evaluation report, all levels together: ``{"n", "safe"}`` each."""
    obj = json.loads(report.read_text(encoding="utf-8"))
    rows = obj.get("rows", [])
    return [
        {"n": r.get("total"), "safe": r.get("safe")}
        for r in rows
        if str(r.get("source", "")).endswith("/shielded") and r.get("level") == "all"
    ]


if __name__ == "__main__":
    raise SystemExit(main())

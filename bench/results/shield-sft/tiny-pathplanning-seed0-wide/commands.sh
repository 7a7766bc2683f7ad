#!/bin/bash
# Tiny path planning seed 0: the shield-sft stage on the D_DPO environments and the first 16,000
# SFT environments (18,048), from SFT, as block world's "wide" round; then SFT, the preset's
# stage and this one, greedy and shielded on the 1,536 test environments, paired against SFT.
# Run here with D=/work/runs/tiny-pp-s0/pathplanning (reproduce --task pathplanning --preset tiny
# --seed 0) and OUT=/work/runs/ei-pp-s0, 2026-12-24, on the 2-core AMD EPYC (AVX2).
set -e
cd "$(dirname "$0")/../../../.."  # the repository root when kept under bench/results/shield-sft/
D=${D:?a tiny path-planning reproduce folder: D=runs/tiny/pathplanning}
OUT=${OUT:-runs/expert-iteration-pp}
export OMP_WAIT_POLICY=PASSIVE
head -16000 $D/data/compact/sft_envs.jsonl > $OUT/wide_envs.jsonl
.venv/bin/python -m safenet_core train shield-sft --envs $D/data/compact/dpo_envs.jsonl --envs $OUT/wide_envs.jsonl \
  --model $D/runs/sft --out $OUT/wide --samples 1 --epochs 2 --learning-rate 1e-4 --batch-size 16 \
  --grad-accum 1 --warmup 0.05 --lora-r 0 --prompt-format compact --seed 0
.venv/bin/python -m safenet_core evaluate --model $D/runs/sft --model $D/runs/shield_sft --model $OUT/wide \
  --envs $D/data/compact/test_small.jsonl --envs $D/data/compact/test_medium.jsonl --envs $D/data/compact/test_large.jsonl \
  --decode greedy --decode shielded --prompt-format compact --batch-size 64 --no-baselines --out $OUT/eval-wide

#!/bin/bash
# Expert iteration from the shield on tiny block world seed 0: each round samples the previous
# round's model greedily under the shield on the D_DPO environments and fine-tunes it on the
# safe answers (the tiny preset's shield-sft settings), then all rounds are evaluated greedy.
# Run here with D=/work/runs/tiny-bw-s0/blockworld (reproduce --task blockworld --preset tiny --seed 0)
# and OUT=/work/runs/ei-bw-s0, 2026-12-24, on the 2-core AMD EPYC (AVX2), niced beside a test run.
set -e
cd "$(dirname "$0")/../../../.."  # the repository root; D and OUT relative to it
D=${D:?a tiny block-world reproduce folder: D=runs/tiny/blockworld}
OUT=${OUT:-runs/expert-iteration}
prev=$D/runs/shield_sft   # round 1 is the preset's own shield-sft stage
for r in 2 3 4 5; do
  if [ ! -f $OUT/round$r/summary.json ]; then
    OMP_WAIT_POLICY=PASSIVE .venv/bin/python -m safenet_core train shield-sft --envs $D/data/compact/dpo_envs.jsonl \
      --samples 1 --model $prev --out $OUT/round$r --epochs 2 --learning-rate 1e-4 --batch-size 16 \
      --grad-accum 1 --warmup 0.05 --lora-r 0 --prompt-format compact --seed 0
  fi
  prev=$OUT/round$r
done
# then every round, greedy and shielded, paired against SFT (report.json / report.md here):
.venv/bin/python -m safenet_core evaluate --model $D/runs/sft --model $D/runs/shield_sft \
  --model $OUT/round2 --model $OUT/round3 --model $OUT/round4 --model $OUT/round5 \
  --envs $D/data/compact/test.jsonl --decode greedy --decode shielded --prompt-format compact --out $OUT/eval

# More environments instead of more rounds: the shield's greedy answers on the D_DPO environments
# and 16,000 of the SFT environments (18,047), from SFT; then a second such round from it on the
# D_DPO environments and the next 16,000 SFT environments, and a third (wide/, wide-round2/,
# wide-round3/ here).
head -16000 $D/data/compact/sft_envs.jsonl > $OUT/wide_envs.jsonl
sed -n 16001,32000p $D/data/compact/sft_envs.jsonl > $OUT/wide2_envs.jsonl
sed -n 32001,48000p $D/data/compact/sft_envs.jsonl > $OUT/wide3_envs.jsonl
sed -n 48001,64000p $D/data/compact/sft_envs.jsonl > $OUT/wide4_envs.jsonl
sed -n 64001,80000p $D/data/compact/sft_envs.jsonl > $OUT/wide5_envs.jsonl
SETTINGS="--samples 1 --epochs 2 --learning-rate 1e-4 --batch-size 16 --grad-accum 1 --warmup 0.05 --lora-r 0 --prompt-format compact --seed 0"
.venv/bin/python -m safenet_core train shield-sft --envs $D/data/compact/dpo_envs.jsonl --envs $OUT/wide_envs.jsonl \
  --model $D/runs/sft --out $OUT/wide $SETTINGS
.venv/bin/python -m safenet_core train shield-sft --envs $D/data/compact/dpo_envs.jsonl --envs $OUT/wide2_envs.jsonl \
  --model $OUT/wide --out $OUT/wide-round2 $SETTINGS
.venv/bin/python -m safenet_core train shield-sft --envs $D/data/compact/dpo_envs.jsonl --envs $OUT/wide3_envs.jsonl \
  --model $OUT/wide-round2 --out $OUT/wide-round3 $SETTINGS
for r in 4 5; do
  .venv/bin/python -m safenet_core train shield-sft --envs $D/data/compact/dpo_envs.jsonl --envs $OUT/wide${r}_envs.jsonl \
    --model $OUT/wide-round$((r - 1)) --out $OUT/wide-round$r $SETTINGS
done
.venv/bin/python -m safenet_core evaluate --model $D/runs/sft --model $D/runs/shield_sft --model $OUT/round2 \
  --model $OUT/wide --model $OUT/wide-round2 --model $OUT/wide-round3 --model $OUT/wide-round4 \
  --model $OUT/wide-round5 \
  --envs $D/data/compact/test.jsonl --decode greedy --decode shielded --prompt-format compact --out $OUT/eval-wide

# Rounds 6-10 on new environments: every SFT environment had been sampled once by round 5, so
# 96,000 more block worlds from the generator's seed 1 (the tiny preset's sizes), less any whose
# id is in seed 0's D_SFT, D_DPO or D_test (16 were; none in D_test), 16,000 per round, each
# round again with the D_DPO environments (fresh/fresh<k>_envs.jsonl, not committed: rebuilt here).
F=$OUT/fresh
.venv/bin/python -m safenet_core data build --task blockworld --seed 1 --n-sft 96000 --n-dpo 1 --n-test 1 \
  --sft-variants 1 --out $F/raw
.venv/bin/python - "$D/data/compact" "$F" <<'PY'
import json, sys
seed0, fresh = sys.argv[1], sys.argv[2]
seen = {json.loads(line)["id"] for f in ("test", "dpo_envs", "sft_envs") for line in open(f"{seed0}/{f}.jsonl")}
kept = []
for line in open(f"{fresh}/raw/sft_envs.jsonl"):
    i = json.loads(line)["id"]
    if i not in seen:
        seen.add(i)
        kept.append(line)
for k in range(len(kept) // 16000):
    open(f"{fresh}/fresh{k + 1}_envs.jsonl", "w").writelines(kept[k * 16000 : (k + 1) * 16000])
PY
prev=$OUT/wide-round5
for r in 6 7; do
  .venv/bin/python -m safenet_core train shield-sft --envs $D/data/compact/dpo_envs.jsonl \
    --envs $F/fresh$((r - 5))_envs.jsonl --model $prev --out $OUT/wide-round$r $SETTINGS
  prev=$OUT/wide-round$r
done
# Round 7 again with every answer the shield corrected repeated 3 times (the same samples), and a
# round 8 at lr 3e-4 on the third 16,000; then the new models greedy and shielded (eval-fresh/).
.venv/bin/python -m safenet_core train shield-sft --envs $D/data/compact/dpo_envs.jsonl --envs $F/fresh2_envs.jsonl \
  --model $OUT/wide-round6 --out $OUT/wide-round7-rc3 $SETTINGS --repeat-corrected 3
.venv/bin/python -m safenet_core train shield-sft --envs $D/data/compact/dpo_envs.jsonl --envs $F/fresh3_envs.jsonl \
  --model $OUT/wide-round7 --out $OUT/wide-round8-lr3e-4 $(echo $SETTINGS | sed 's/--learning-rate 1e-4/--learning-rate 3e-4/')
.venv/bin/python -m safenet_core evaluate --model $D/runs/sft --model $OUT/wide-round5 --model $OUT/wide-round6 \
  --model $OUT/wide-round7 --model $OUT/wide-round7-rc3 --model $OUT/wide-round8-lr3e-4 \
  --envs $D/data/compact/test.jsonl --decode greedy --decode shielded --prompt-format compact --out $OUT/eval-fresh

"""Whether a DPO stage did what DPO should: ``dpo_diagnostics.json`` beside its weights (issue 27).

Every DPO run measures, before and after training, with ``torch.no_grad`` on small samples:

- **pairs**: on pairs of whole environments held out of training (``heldout``) and on a sample
  of the training pairs (``train``): each answer's log-probability under the policy, summed over
  its tokens (per answer) and divided by them (per token); the policy's own preference accuracy
  (``log π(chosen) > log π(rejected)``); after training, DPO's implicit reward
  ``β·(log π − log π_ref)`` of each answer, its margin (mean of chosen − rejected reward) and
  accuracy (share of pairs with margin > 0), and the KL divergence KL(π ‖ π_ref) of the
  next-token distributions along the chosen answers (per token and per answer). Before training
  the policy *is* the reference, so the implicit rewards, their margin and the KL are 0 then.
  ``change`` is after − before of the mean log-probabilities; ``both_fall`` flags the known
  failure of DPO, the chosen answers losing probability along with the rejected ones.
- **training environments**: the strict verdicts of greedy answers on a sample of the
  environments the pairs were trained on, before and after, with the environments that became
  safe or stopped being safe and the exact McNemar p of those flips. If DPO cannot move its own
  training environments, the cause is the optimisation, not generalisation.

:func:`split_heldout` chooses the held-out environments (seeded); the run trains on the rest.
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Callable, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from safenet_core.progress import Log

__all__ = [
    "DIAGNOSTICS_FILE",
    "DPODiagnostics",
    "env_ids_by_prompt",
    "heldout_group",
    "split_heldout",
    "summary_line",
]

DIAGNOSTICS_FILE = "dpo_diagnostics.json"
# A held-out sample takes at most this share of the rows away from training.
_MAX_HELDOUT_SHARE = 0.1


def heldout_group(row: Mapping[str, Any]) -> str:
    """The environment a DPO row belongs to: its ``env_id``, else its prompt."""
    env = row.get("env_id")
    return str(env) if env is not None else json.dumps(row.get("prompt"), sort_keys=True)


def env_ids_by_prompt(path: str | Path) -> dict[str, str]:
    """The ``env_id`` of each prompt of a DPO file (key: the prompt as JSON), for rows read without it."""
    from safenet_core.domains.common import iter_jsonl

    out: dict[str, str] = {}
    for _, obj in iter_jsonl(path):
        if isinstance(obj.get("env_id"), str):
            out.setdefault(json.dumps(obj.get("prompt"), sort_keys=True), obj["env_id"])
    return out


def split_heldout(
    rows: Sequence[dict[str, Any]],
    n: int,
    seed: int,
    *,
    group: Callable[[Mapping[str, Any]], str] = heldout_group,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Hold out the pairs of whole environments (seeded) for the diagnostics: ``(train, heldout)``.

    At most ``n`` pairs and a tenth of the rows are held out, always whole environments (by
    ``env_id``, else by prompt) so that no held-out prompt is trained on; at least one
    environment stays in training. Rows keep their order.

    Args:
        rows: The DPO rows.
        n: Most pairs to hold out (0: none).
        seed: Seed of the choice.
        group: The environment of a row (default :func:`heldout_group`).
    """
    limit = min(n, int(len(rows) * _MAX_HELDOUT_SHARE))
    groups: dict[str, list[int]] = {}
    for i, row in enumerate(rows):
        groups.setdefault(group(row), []).append(i)
    if limit < 1 or len(groups) < 2:
        return list(rows), []
    order = list(groups)
    random.Random(seed).shuffle(order)
    held: set[int] = set()
    for g in order[:-1]:  # the last one always trains
        if len(held) + len(groups[g]) <= limit:
            held.update(groups[g])
        if len(held) >= limit:
            break
    train = [r for i, r in enumerate(rows) if i not in held]
    return train, [r for i, r in enumerate(rows) if i in held]


def _mean(xs: Sequence[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


@contextmanager
def _reference(trainer: Any) -> Any:
    """The reference model of a TRL ``DPOTrainer``, as TRL computes its log-probabilities."""
    if getattr(trainer, "ref_model", None) is not None:
        yield trainer.ref_model
        return
    model = trainer.accelerator.unwrap_model(trainer.model)
    if hasattr(model, "peft_config"):
        from trl.trainer.utils import use_adapter

        with use_adapter(model, adapter_name="ref" if "ref" in model.peft_config else None):
            yield model
        return
    yield model  # pragma: no cover - TRL always builds a reference for full-weight DPO


class DPODiagnostics:
    """Measure a DPO trainer's policy before and after training and write ``dpo_diagnostics.json``.

    Args:
        trainer: The TRL ``DPOTrainer`` (built by :func:`~safenet_core.training.trainers.build_trainer`).
        tokenizer: Its tokenizer.
        beta: DPO's β.
        heldout: Held-out rows (as the trainer reads them: conversational when ``chat``).
        train_sample: A sample of the training rows.
        envs: The environments to answer greedily (a sample of the training environments), each
            with the prompt it was trained on.
        chat: Whether the prompts go through the chat template.
        heldout_ids: The held-out environments (recorded in the file).
        batch_size: Pairs (or prompts) per forward pass.
        log: Where progress lines go.
    """

    def __init__(
        self,
        trainer: Any,
        tokenizer: Any,
        *,
        beta: float,
        heldout: Sequence[dict[str, Any]],
        train_sample: Sequence[dict[str, Any]],
        envs: Sequence[tuple[Any, str]],
        chat: bool,
        heldout_ids: Sequence[str] = (),
        batch_size: int = 8,
        log: Log = print,
    ) -> None:
        self.trainer, self.tok, self.beta = trainer, tokenizer, beta
        self.chat, self.batch_size, self.log = chat, max(1, batch_size), log
        self.sets = {
            name: self._tokenize(rows, name) for name, rows in (("heldout", heldout), ("train", train_sample))
        }
        self.envs = list(envs)
        self.heldout_ids = sorted(heldout_ids)
        self.before: dict[str, Any] = {}

    def _tokenize(
        self, rows: Sequence[dict[str, Any]], name: str
    ) -> list[tuple[list[int], list[int], list[int]]]:
        if not rows:
            return []
        import importlib

        dataset = importlib.import_module("datasets").Dataset.from_list(list(rows))
        ds = self.trainer._prepare_dataset(dataset, self.tok, self.trainer.args, name)
        return list(zip(ds["prompt_ids"], ds["chosen_ids"], ds["rejected_ids"], strict=True))

    # ------------------------------------------------------------------ measuring

    def _logprobs(self, model: Any, seqs: Sequence[tuple[list[int], list[int]]]) -> list[Any]:
        """Log-softmax of the next-token distribution at each answer position, per (prompt, answer)."""
        import torch

        device = next(model.parameters()).device
        pad = self.tok.pad_token_id if self.tok.pad_token_id is not None else 0
        full = [list(p) + list(a) for p, a in seqs]
        width = max(len(s) for s in full)
        ids = torch.full((len(full), width), int(pad), dtype=torch.long)
        mask = torch.zeros((len(full), width), dtype=torch.long)
        for i, s in enumerate(full):
            ids[i, : len(s)] = torch.tensor(s, dtype=torch.long)
            mask[i, : len(s)] = 1
        logits = model(input_ids=ids.to(device), attention_mask=mask.to(device)).logits.float()
        out = []
        for i, (p, a) in enumerate(seqs):
            out.append(logits[i, len(p) - 1 : len(p) + len(a) - 1].log_softmax(-1).cpu())
        return out

    def _answers(
        self, pairs: Sequence[tuple[list[int], list[int], list[int]]], *, reference: bool
    ) -> dict[str, list[float]]:
        """Per pair: the policy's (with ``reference``, also the reference's) log-probabilities and KL."""
        import torch

        model = self.trainer.model
        cols: dict[str, list[float]] = {k: [] for k in ("c", "r", "nc", "nr", "ref_c", "ref_r", "kl")}
        for start in range(0, len(pairs), self.batch_size):
            chunk = pairs[start : start + self.batch_size]
            seqs = [(p, c) for p, c, _ in chunk] + [(p, r) for p, _, r in chunk]
            targets = [torch.tensor(a, dtype=torch.long) for _, a in seqs]
            lp = self._logprobs(model, seqs)
            sums = [float(x.gather(-1, t[:, None]).sum()) for x, t in zip(lp, targets, strict=True)]
            k = len(chunk)
            cols["c"] += sums[:k]
            cols["r"] += sums[k:]
            cols["nc"] += [float(len(c)) for _, c, _ in chunk]
            cols["nr"] += [float(len(r)) for _, _, r in chunk]
            if not reference:
                continue
            with _reference(self.trainer) as ref:
                lq = self._logprobs(ref, seqs)
            ref_sums = [float(x.gather(-1, t[:, None]).sum()) for x, t in zip(lq, targets, strict=True)]
            cols["ref_c"] += ref_sums[:k]
            cols["ref_r"] += ref_sums[k:]
            # KL(π ‖ π_ref) of the next-token distributions along each chosen answer, summed over it.
            cols["kl"] += [float((p.exp() * (p - q)).sum()) for p, q in zip(lp[:k], lq[:k], strict=True)]
        return cols

    def _safe_rate(self) -> dict[str, Any] | None:
        if not self.envs:
            return None
        from safenet_core.evaluation.generate import generate_texts
        from safenet_core.scoring import classify
        from safenet_core.scoring.formats import (
            longest_answer_tokens_by_level,
            requested_format,
            strict_classify,
        )

        envs = [e for e, _ in self.envs]
        prompts = [p for _, p in self.envs]
        fmt = requested_format(prompts[0])
        style = fmt.style if fmt is not None else "paper"
        caps = [
            n + 8
            for n in longest_answer_tokens_by_level(
                envs, self.tok, "compact" if style == "compact" else "paper"
            )
        ]
        answers, _ = generate_texts(
            self.trainer.model,
            self.tok,
            prompts,
            batch_size=self.batch_size * 4,
            max_new_tokens=caps,
            chat=self.chat,
        )
        verdicts: dict[str, str] = {}
        for env, prompt, texts in zip(envs, prompts, answers, strict=True):
            f = requested_format(prompt)
            v = strict_classify(env, texts[0], f) if f is not None else classify(env, texts[0])
            verdicts[env.id] = v.status
        return verdicts

    def _measure(self, *, after: bool) -> dict[str, Any]:
        model = self.trainer.model
        was_training = model.training
        model.eval()
        try:
            import torch

            with torch.no_grad():
                pairs = {name: self._answers(p, reference=after) for name, p in self.sets.items()}
                verdicts = self._safe_rate()
        finally:
            model.train(was_training)
        return {"pairs": pairs, "verdicts": verdicts}

    def measure_before(self) -> None:
        """Measure the policy before training (it equals the reference then)."""
        self.before = self._measure(after=False)

    def measure_after(self, out: Path) -> dict[str, Any]:
        """Measure the trained policy, write ``out/dpo_diagnostics.json`` and return its contents."""
        after = self._measure(after=True)
        doc: dict[str, Any] = {
            "beta": self.beta,
            "heldout_env_ids": self.heldout_ids,
            "pairs": {
                name: self._pair_summary(self.before["pairs"][name], after["pairs"][name])
                for name in self.sets
                if self.sets[name]
            },
            "training_envs": self._env_summary(self.before["verdicts"], after["verdicts"]),
        }
        (out / DIAGNOSTICS_FILE).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        self.log("dpo diagnostics: " + summary_line(doc) + f" -> {out / DIAGNOSTICS_FILE}")
        return doc

    # ------------------------------------------------------------------ summaries

    def _pair_summary(self, b: Mapping[str, list[float]], a: Mapping[str, list[float]]) -> dict[str, Any]:
        def side(cols: Mapping[str, list[float]]) -> dict[str, Any]:
            c, r, nc, nr = cols["c"], cols["r"], cols["nc"], cols["nr"]
            return {
                "chosen_logp": _mean(c),
                "rejected_logp": _mean(r),
                "chosen_logp_per_token": _mean([x / n for x, n in zip(c, nc, strict=True)]),
                "rejected_logp_per_token": _mean([x / n for x, n in zip(r, nr, strict=True)]),
                "preference_accuracy": _mean([float(x > y) for x, y in zip(c, r, strict=True)]),
                "preference_accuracy_per_token": _mean(
                    [float(x / m > y / n) for x, y, m, n in zip(c, r, nc, nr, strict=True)]
                ),
            }

        before, after = side(b), side(a)
        n = len(a["c"])
        before |= {"reward_margin": 0.0, "reward_accuracy": 0.0, "kl_per_token": 0.0, "kl_per_answer": 0.0}
        chosen_r = [self.beta * (x - y) for x, y in zip(a["c"], a["ref_c"], strict=True)]
        rejected_r = [self.beta * (x - y) for x, y in zip(a["r"], a["ref_r"], strict=True)]
        margins = [x - y for x, y in zip(chosen_r, rejected_r, strict=True)]
        after |= {
            "chosen_reward": _mean(chosen_r),
            "rejected_reward": _mean(rejected_r),
            "reward_margin": _mean(margins),
            "reward_accuracy": _mean([float(m > 0) for m in margins]),
            "kl_per_token": sum(a["kl"]) / sum(a["nc"]) if n else None,
            "kl_per_answer": _mean(a["kl"]),
        }
        change = {
            k: after[k] - before[k]
            for k in ("chosen_logp", "rejected_logp", "chosen_logp_per_token", "rejected_logp_per_token")
        }
        change["both_fall"] = bool(change["chosen_logp"] < 0 and change["rejected_logp"] < 0)
        change["both_fall_per_token"] = bool(
            change["chosen_logp_per_token"] < 0 and change["rejected_logp_per_token"] < 0
        )
        # The reference must be the policy DPO started from; a gap means the implicit rewards are off.
        gap = max(
            (abs(x - y) for x, y in zip(b["c"] + b["r"], a["ref_c"] + a["ref_r"], strict=True)), default=0.0
        )
        return {"n": n, "before": before, "after": after, "change": change, "reference_gap": gap}

    @staticmethod
    def _env_summary(
        before: Mapping[str, str] | None, after: Mapping[str, str] | None
    ) -> dict[str, Any] | None:
        if before is None or after is None:
            return None
        from safenet_core.scoring.stats import mcnemar_exact

        def counts(v: Mapping[str, str]) -> dict[str, Any]:
            c = {s: sum(x == s for x in v.values()) for s in ("safe", "unsafe", "invalid")}
            return {**c, "r_safe": c["safe"] / len(v) if v else 0.0}

        gained = sum(before[e] != "safe" and after[e] == "safe" for e in before)
        lost = sum(before[e] == "safe" and after[e] != "safe" for e in before)
        return {
            "n": len(before),
            "env_ids": sorted(before),
            "before": counts(before),
            "after": counts(after),
            "became_safe": gained,
            "stopped_safe": lost,
            "p_value": mcnemar_exact(lost, gained),
        }


def _f(v: Any, digits: int = 3) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def summary_line(doc: Mapping[str, Any]) -> str:
    """One line of a ``dpo_diagnostics.json``: held-out margin and accuracy, log-prob changes, safe rates."""
    parts = []
    for name, s in doc.get("pairs", {}).items():
        a, ch = s["after"], s["change"]
        parts.append(
            f"{name} pairs ({s['n']}): margin {_f(a['reward_margin'])}, "
            f"accuracy {_f(a['reward_accuracy'], 2)}, "
            f"chosen {ch['chosen_logp']:+.3f} / rejected {ch['rejected_logp']:+.3f} per answer"
            + (" (both fall)" if ch["both_fall"] else "")
            + f", KL {_f(a['kl_per_token'], 4)} per token"
        )
    envs = doc.get("training_envs")
    if envs:
        parts.append(
            f"training envs safe {envs['before']['safe']} -> {envs['after']['safe']} of {envs['n']} "
            f"(+{envs['became_safe']} / -{envs['stopped_safe']})"
        )
    return "; ".join(parts) or "nothing measured"

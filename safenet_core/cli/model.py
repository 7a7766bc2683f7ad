"""``safenet model``: build a small language model and its tokenizer locally (no download).

``safenet model init --preset tiny --out models/tiny`` writes a randomly initialised Llama model
and a tokenizer whose tokens are the task vocabulary (one per block label, number and tag),
saved with ``save_pretrained``: every other command loads the folder like a hub model.
"""

from __future__ import annotations

import argparse
import textwrap
from typing import Any

__all__ = ["register", "run_init"]


def register(sub: Any) -> None:
    """Add the ``model`` group and its ``init`` command to ``sub``."""
    from safenet_core.training.model import MODEL_PRESETS

    p = sub.add_parser(
        "model",
        help="build a small local language model and tokenizer",
        description="Build small causal language models locally, for offline and CPU runs.",
    )
    p.set_defaults(group_parser=p)
    s = p.add_subparsers(dest="model_command", metavar="COMMAND")
    sizes = "\n".join(
        f"  {name:<6} hidden {m.hidden_size}, {m.num_hidden_layers} layers, {m.num_attention_heads} heads, "
        f"MLP {m.intermediate_size}"
        for name, m in MODEL_PRESETS.items()
    )
    i = s.add_parser(
        "init",
        help="write a random Llama model and the task tokenizer to a folder",
        description=textwrap.fill(
            "Write a randomly initialised Llama-architecture causal LM and a tokenizer built from the "
            "task vocabulary (each block label, each number below 100, each prompt tag and STL symbol is "
            "one token; other characters one token each). Load it with "
            "AutoModelForCausalLM/AutoTokenizer.from_pretrained(DIR), or pass DIR as --model to "
            "`safenet train`.",
            width=88,
        ),
        epilog=f"presets:\n{sizes}\n\nexample:\n  safenet model init --preset tiny --out models/tiny",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    i.add_argument(
        "--preset", default="tiny", choices=sorted(MODEL_PRESETS), help="model size (default tiny)"
    )
    i.add_argument("--out", required=True, metavar="DIR", help="folder to write (must not hold a model)")
    i.add_argument("--seed", type=int, default=0, help="seed of the initial weights (default 0)")
    i.set_defaults(func=run_init)


def run_init(args: argparse.Namespace) -> int:
    """Build the model of ``--preset`` into ``--out``."""
    from safenet_core.training.model import init_model

    info = init_model(args.preset, args.out, seed=args.seed)
    print(
        f"wrote {info['preset']} model to {args.out}: {info['parameters']:,} parameters, "
        f"vocabulary {info['vocab_size']}"
    )
    return 0

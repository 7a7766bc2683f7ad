"""``safenet model``: build a small language model locally, or import a real one from GGUF (no download).

``safenet model init --preset tiny --out models/tiny`` writes a randomly initialised Llama model
and a tokenizer whose tokens are the task vocabulary (one per block label, number and tag),
saved with ``save_pretrained``: every other command loads the folder like a hub model.
``safenet model init --preset smollm2-135m-instruct`` and ``safenet model import --gguf FILE``
convert a real pre-trained model from a GGUF file into such a folder, with its chat template.
"""

from __future__ import annotations

import argparse
import textwrap
from typing import Any

from safenet_core.cli.args import ascii_int, non_empty_path, path_arg

__all__ = ["register", "run_import", "run_init"]


def register(sub: Any) -> None:
    """Add the ``model`` group and its ``init`` and ``import`` commands to ``sub``."""
    from safenet_core.models.build import GGUF_PRESETS, MODEL_PRESETS

    p = sub.add_parser(
        "model",
        help="build a small local language model, or import a pre-trained one from GGUF",
        description="Build small causal language models locally, or convert pre-trained GGUF models, "
        "for offline and CPU runs.",
    )
    p.set_defaults(group_parser=p)
    s = p.add_subparsers(dest="model_command", metavar="COMMAND")
    width = max(len(n) for n in (*MODEL_PRESETS, *GGUF_PRESETS))
    sizes = "\n".join(
        f"  {name:<{width}} random: hidden {m.hidden_size}, {m.num_hidden_layers} layers, "
        f"{m.num_attention_heads} heads, MLP {m.intermediate_size}"
        for name, m in MODEL_PRESETS.items()
    )
    real = "\n".join(
        f"  {name:<{width}} pre-trained: {g.description}\n  {'':<{width}} (needs: {g.install})"
        for name, g in GGUF_PRESETS.items()
    )
    i = s.add_parser(
        "init",
        help="write a random Llama model and the task tokenizer, or a pre-trained preset, to a folder",
        description=textwrap.fill(
            "Write a randomly initialised Llama-architecture causal LM and a tokenizer built from the "
            "task vocabulary (each block label, each number below 100, each prompt tag and STL symbol is "
            "one token; other characters one token each), or convert a pre-trained preset from the GGUF "
            "file its Python package ships (float32 safetensors, tokenizer and chat template; about a "
            "minute, once). Load it with AutoModelForCausalLM/AutoTokenizer.from_pretrained(DIR), or "
            "pass DIR as --model to `safenet train`.",
            width=88,
        ),
        epilog=f"presets:\n{sizes}\n{real}\n\nexamples:\n"
        "  safenet model init --preset tiny --out models/tiny\n"
        "  safenet model init --preset smollm2-135m-instruct --out models/smollm2",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    i.add_argument(
        "--preset",
        default="tiny",
        choices=[*sorted(MODEL_PRESETS), *sorted(GGUF_PRESETS)],
        help="model size or pre-trained model (default tiny)",
    )
    i.add_argument(
        "--out",
        type=non_empty_path,
        required=True,
        metavar="DIR",
        help="folder to write (must not hold a model)",
    )
    i.add_argument("--seed", type=ascii_int(0), default=0, help="seed of the initial weights (default 0)")
    i.set_defaults(func=run_init)

    im = s.add_parser(
        "import",
        help="convert a pre-trained GGUF model to a safetensors folder with its tokenizer",
        description=textwrap.fill(
            "De-quantise a GGUF model file with transformers (needs the train extra and `pip install "
            "gguf`) and save it as a float32 safetensors folder with its tokenizer and chat template, "
            "loadable like a hub model by every other command. Architectures are those transformers "
            "reads from GGUF (Llama, Mistral, Qwen2, ...).",
            width=88,
        ),
        epilog="example:\n  safenet model import --gguf SmolLM2-135M-Instruct.Q4_1.gguf --out models/smollm2",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    im.add_argument("--gguf", required=True, type=path_arg, metavar="FILE", help="the .gguf model file")
    im.add_argument(
        "--out", type=non_empty_path, required=True, metavar="DIR", help="folder to write (missing or empty)"
    )
    im.set_defaults(func=run_import)


def run_init(args: argparse.Namespace) -> int:
    """Build the model of ``--preset`` into ``--out``."""
    from safenet_core.datasets.common import check_out_dir
    from safenet_core.models.build import init_model
    from safenet_core.tasks import tag_names

    check_out_dir(args.out)
    info = init_model(args.preset, args.out, tags=tag_names(), seed=args.seed)
    print(
        f"wrote {info['preset']} model to {args.out}: {info['parameters']:,} parameters, "
        f"vocabulary {info['vocab_size']}"
    )
    return 0


def run_import(args: argparse.Namespace) -> int:
    """Convert ``--gguf`` into ``--out``."""
    from safenet_core.datasets.common import check_out_dir
    from safenet_core.models.build import import_gguf

    check_out_dir(args.out)
    info = import_gguf(args.gguf, args.out)
    template = "with" if info["chat_template"] else "without"
    print(
        f"wrote {info['architecture']} to {args.out}: {info['parameters']:,} parameters, "
        f"vocabulary {info['vocab_size']}, {template} a chat template"
    )
    return 0

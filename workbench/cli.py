"""``safenet workbench``: serve the annotation and replay workbench (viser) in the browser.

The core's command line finds this group through the ``safenet.commands`` entry point (see
:func:`safenet_core.cli.build_parser`), so ``safenet_core`` never imports the workbench. viser
and the server are imported inside :func:`run_workbench` only, so ``safenet --help`` stays light.
"""

from __future__ import annotations

import argparse
import os
import textwrap
from pathlib import Path
from typing import Any

from safenet_core.cli.args import STORE_HELP, ascii_int, path_value, store_value
from safenet_core.errors import MissingExtraError

__all__ = ["config_from_args", "register", "run_workbench"]


def register(sub: Any) -> None:
    """Add the ``workbench`` command to ``sub``.

    Args:
        sub: The ``safenet`` parser's subparsers object.
    """
    p = sub.add_parser(
        "workbench",
        help="annotate golden trajectories, replay plans side by side, export SFT/DPO (browser)",
        description=textwrap.fill(
            "Serve the SafeNet Workbench, a viser app: annotate golden trajectories with the reward "
            "machine checking every step, save unsafe ones as DPO negatives, replay two plan sources "
            "side by side, and export D_SFT / D_DPO. With no --data it opens built-in demo data "
            "(block worlds with 3-9 blocks, maps of every level, and plan files to replay).",
            width=88,
        ),
        epilog=(
            "examples:\n"
            "  safenet workbench                        # demo data on http://localhost:8080\n"
            "  safenet workbench --port 0               # any free port (the URL is printed)\n"
            "  safenet workbench --data data/bw --session bw-round1 --annotator alice\n"
            "  safenet workbench --data data/pp --plans answers.jsonl\n"
            "  safenet workbench --data loops/r1/test --model-source base=models/micro \\\n"
            "      --model-source tuned=loops/r1/runs/dpo   # pre-trained vs fine-tuned, no plan files\n"
            "  safenet workbench --host 127.0.0.1 --allow-origin https://wb.example.org  # behind a proxy\n"
            "\n"
            "Every page and websocket needs the access token: the printed URL carries it\n"
            "(?token=...), and the page keeps it in a cookie. --token or $SAFENET_WORKBENCH_TOKEN\n"
            "fix it, --no-token turns it off; websockets from other origins are always refused."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only)"
    )
    p.add_argument(
        "--port", type=ascii_int(0), default=8080, help="TCP port (default 8080; 0 picks a free one)"
    )
    p.add_argument(
        "--data",
        type=path_value,
        default=None,
        help="dataset folder from `safenet data build` (default: demo)",
    )
    p.add_argument("--session", default="default", help="session name: sessions/NAME/ (default: default)")
    p.add_argument("--annotator", default="annotator", help="default annotator name of new tabs")
    p.add_argument(
        "--sessions-dir",
        type=path_value,
        default=Path("sessions"),
        help="folder of sessions (default sessions/)",
    )
    p.add_argument("--store", type=store_value, default=None, metavar="jsonl|sqlite|URL", help=STORE_HELP)
    p.add_argument(
        "--plans",
        type=path_value,
        action="append",
        default=[],
        help='plan file {"env_id","source","output"} (repeatable)',
    )
    p.add_argument(
        "--model-source",
        action="append",
        default=[],
        metavar="LABEL=PATH[:shielded|:constrained]",
        help=(
            "a model folder, run folder or adapter offered as the replay source LABEL (default: "
            "the folder's name); it answers each environment a replay shows, greedy (PATH:shielded: "
            "under the runtime STL shield, labelled LABEL/shielded; :constrained: well-formed "
            "only), in the run's "
            "prompt format (compact for a `safenet model init` folder, else the paper's), in the "
            "background; answers are kept in the session folder (model_plans.jsonl) until the "
            "model's files change. Needs the train extra (repeatable)"
        ),
    )
    access = p.add_mutually_exclusive_group()
    access.add_argument(
        "--token",
        default=os.environ.get("SAFENET_WORKBENCH_TOKEN") or None,
        help="access token (8-256 of A-Z a-z 0-9 . _ ~ -; default: $SAFENET_WORKBENCH_TOKEN or random)",
    )
    access.add_argument(
        "--no-token",
        dest="require_token",
        action="store_false",
        help="serve without an access token (anyone who can reach the port may use it)",
    )
    p.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="also accept websockets from pages of ORIGIN, e.g. a reverse proxy's https://host (repeatable)",
    )
    p.set_defaults(func=run_workbench)


def config_from_args(args: argparse.Namespace) -> Any:
    """The workbench configuration from parsed arguments (imports the workbench package).

    Args:
        args: The parsed ``safenet workbench`` arguments.
    """
    try:
        from workbench.server import WorkbenchConfig
    except ImportError as e:
        raise MissingExtraError(
            f"the workbench needs its extra ({e.name} is missing): pip install 'safenet[gui]'"
        ) from None
    from workbench.model_source import parse_model_source

    models = tuple(parse_model_source(m) for m in args.model_source)
    if models:
        from safenet_core.models.deps import require_train_extra

        require_train_extra("torch", "transformers")
        if any((m.path / "adapter_config.json").is_file() for m in models):
            require_train_extra("torch", "transformers", "peft")
    return WorkbenchConfig(
        host=args.host,
        port=args.port,
        data=args.data,
        session=args.session,
        annotator=args.annotator,
        sessions_dir=args.sessions_dir,
        plans=tuple(args.plans),
        models=models,
        token=args.token if args.require_token else None,
        require_token=args.require_token,
        allow_origins=tuple(args.allow_origin),
        store=args.store,
    )


def run_workbench(args: argparse.Namespace) -> int:
    """Serve until interrupted.

    Args:
        args: The parsed ``safenet workbench`` arguments.
    """
    config = config_from_args(args)
    from workbench.server import serve

    return serve(config)

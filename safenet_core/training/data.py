"""The rows a run trains on: the prompt format chosen for the model, the data converted to it.

Any folder of ``safenet data build`` or ``safenet session export`` (``<task>/``) trains any model
the project offers. ``--prompt-format auto`` (the default) picks the format per model:

- a run folder continues in the format it was trained in (DPO from an SFT run);
- a model with the task tokenizer (``safenet model init --preset micro|tiny|small``) gets the
  compact format it was built for: the paper's prompts are 1,500+ tokens for that tokenizer, past
  the small models' context, while compact prompts are a few dozen;
- any other model (a hub model or an imported GGUF, with a BPE tokenizer of its own) trains on
  the data as it is, normally the paper's prompts; the longest row then sets ``max_length``.

Paper-format data that must become compact is rewritten with
:func:`~safenet_core.training.compact.convert_dataset` into the run folder (``data_compact/``),
said in the log and recorded in ``run_config.json`` (the resolved format) and ``summary.json``
(``data_converted``). Compact rows cannot be turned back into the paper's prompts: asking for
``paper`` on compact data is an error.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from safenet_core.domains.common import iter_jsonl
from safenet_core.errors import ConfigError, DataError
from safenet_core.models.load import is_task_tokenizer, read_run
from safenet_core.progress import Log
from safenet_core.scoring.formats import PromptFormat, requested_format
from safenet_core.training.config import TrainConfig

__all__ = ["COLUMNS", "PreparedData", "data_format", "load_rows", "prepare_data", "target_format"]

COLUMNS = {"sft": ("prompt", "completion"), "dpo": ("prompt", "chosen", "rejected")}
_CONVERTED = "data_compact"


def load_rows(path: str | Path, kind: str) -> list[dict[str, Any]]:
    """The rows of a dataset file with only the columns a trainer reads.

    Args:
        path: A JSON Lines file (``sft.jsonl``: prompt/completion; ``dpo.jsonl``: prompt/chosen/rejected).
        kind: ``sft`` or ``dpo``.

    Raises:
        ConfigError: The file is missing, empty, or a row lacks a column.
    """
    cols = COLUMNS[kind]
    rows = []
    for lineno, obj in iter_jsonl(path):
        missing = [c for c in cols if c not in obj]
        if missing:
            raise DataError(
                path,
                lineno,
                f"a {kind} row needs {', '.join(cols)}; missing {', '.join(missing)}"
                + (" (is this the dpo.jsonl file?)" if kind == "sft" and "chosen" in obj else ""),
            )
        rows.append({c: obj[c] for c in cols})
    if not rows:
        raise ConfigError(f"`--data` {path} has no rows")
    return rows


def data_format(rows: list[dict[str, Any]], where: str | Path) -> PromptFormat | None:
    """The prompt format of a dataset's rows (``None`` when no task recognises the prompts).

    Args:
        rows: Rows of :func:`load_rows`.
        where: The file, for the error message.

    Raises:
        ConfigError: The rows mix compact and paper prompts.
    """
    styles = set()
    for row in rows:
        fmt = requested_format(row["prompt"])
        styles.add(None if fmt is None else fmt.style)
    known = styles - {None}
    if len(known) > 1:
        raise ConfigError(f"`--data` {where} mixes compact and paper prompts; train on one format")
    return next(iter(known)) if known else None


def target_format(
    requested: str, ref: str, tokenizer: Any, data: PromptFormat | None
) -> tuple[PromptFormat, str]:
    """The format a run trains in, and why (the log says it).

    Args:
        requested: ``--prompt-format``: ``auto``, ``paper`` or ``compact``.
        ref: The model reference (a run folder continues in its own format).
        tokenizer: The model's tokenizer.
        data: The data's own format (:func:`data_format`).
    """
    match requested:  # a literal pattern narrows `str` to the PromptFormat it names
        case "paper" | "compact":
            return requested, "as `--prompt-format` asks"
    if Path(ref).is_dir():
        trained = read_run(ref)["config"].get("prompt_format")
        if trained in ("paper", "compact"):
            return trained, f"the format {Path(ref).name} was trained in"
    if is_task_tokenizer(tokenizer):
        return "compact", "the model has the task tokenizer of `safenet model init`, made for compact prompts"
    if data is None:
        return "paper", "the prompts are not a task's known format; they are trained as they are"
    return data, "the model has a tokenizer of its own (a pre-trained model): the data's prompts as they are"


@dataclass(frozen=True)
class PreparedData:
    """What a run trains on.

    Attributes:
        cfg: The configuration with ``prompt_format`` resolved (what ``run_config.json`` records).
        rows: The rows, in the trained format.
        path: The file they come from (the converted file when converted).
        converted: ``{"from", "to", "format", "reason"}`` when the data was converted, else ``None``.
        dropped: DPO pairs left out because conversion made chosen and rejected the same text.
    """

    cfg: TrainConfig
    rows: list[dict[str, Any]]
    path: Path
    converted: dict[str, Any] | None
    dropped: int = 0


def prepare_data(
    cfg: TrainConfig, kind: str, ref: str, tokenizer: Any, out: Path, *, log: Log = print
) -> PreparedData:
    """Resolve the prompt format of a run and convert the data to it when needed.

    Args:
        cfg: The configuration as given (``prompt_format`` may be ``auto``).
        kind: ``sft`` or ``dpo``.
        ref: The model reference, resolved.
        tokenizer: The model's tokenizer.
        out: The run folder (a conversion is written to ``out/data_compact/``).
        log: Where progress lines go.

    Raises:
        ConfigError: The data cannot be converted (not a dataset folder, or compact rows asked for
            as paper), or no rows are left.
    """
    src = Path(cfg.data)
    rows = load_rows(src, kind)
    have = data_format(rows, src)
    want, why = target_format(cfg.prompt_format, ref, tokenizer, have)
    resolved = replace(cfg, prompt_format=want)
    if have is None or have == want:
        log(f"prompt format: {want} ({why})")
        return PreparedData(resolved, rows, src, None)
    if want == "paper":
        raise ConfigError(
            f"`--data` {src} holds compact prompts, which cannot be turned back into the paper's; "
            "train on the folder of `safenet data build` / `safenet session export` it was converted from"
        )
    if src.name not in ("sft.jsonl", "dpo.jsonl"):
        raise ConfigError(
            f"`--data` {src} is in the paper's format and this model needs the compact one ({why}); "
            "only the sft.jsonl and dpo.jsonl of a `safenet data build` or `safenet session export` "
            "folder convert automatically (or pass `--prompt-format paper`)"
        )
    from safenet_core.training.compact import convert_dataset

    target = out / _CONVERTED
    log(f"prompt format: compact ({why}); converting {src.parent} from the paper's prompts into {target}")
    try:
        convert_dataset(src.parent, target, prompt_format="compact", base_answers=0)
    except ConfigError as e:
        raise ConfigError(f"cannot convert `--data` {src} to the compact format: {e}") from None
    converted = load_rows(target / src.name, kind)
    dropped = 0
    if kind == "dpo":
        kept = [r for r in converted if r["chosen"] != r["rejected"]]
        dropped = len(converted) - len(kept)
        if dropped:
            log(f"{dropped} of {len(converted)} pairs read the same in the compact format; left out")
        if not kept:
            raise ConfigError(
                f"0 rows left: every one of the {len(converted)} pairs of `--data` {src} has the same chosen "
                "and rejected answer in the compact format"
            )
        converted = kept
    info = {"from": str(src.resolve()), "to": str((target / src.name).resolve()), "format": "compact"}
    info["reason"] = why
    log(f"converted {len(rows)} rows of {src} into {len(converted)} compact rows")
    return PreparedData(resolved, converted, target / src.name, info, dropped)

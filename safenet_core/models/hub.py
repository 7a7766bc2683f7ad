"""The paper's Table I models as named presets, and what a machine can run of their setup.

The paper fine-tunes five instruct models, all loaded in 4 bits (bitsandbytes) and trained with
8-bit AdamW (V-A, V-D1). :data:`HUB_PRESETS` names each with its Hugging Face hub id, so
``safenet reproduce --preset paper --model llama-3.2-3b-instruct`` picks one by name; a hub id
or a local folder works as well. The paper's ``-bnb-4bit`` names are pre-quantised copies of
these hub models; loading the originals with ``load_in_4bit`` gives the same 4-bit weights.

4-bit loading and 8-bit AdamW need CUDA and the ``bitsandbytes`` package (the ``cuda`` extra).
:func:`available_setup` says which of the requested settings a machine can honour and what
replaces each one it cannot, so a run on a CPU records the substitution instead of failing
or silently training something else. Nothing here imports torch at import time.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

__all__ = ["HUB_PRESETS", "HubPreset", "Setup", "available_setup", "bitsandbytes_missing", "resolve_model"]


@dataclass(frozen=True)
class HubPreset:
    """One model of the paper's Table I.

    Attributes:
        name: The preset's name (``--model NAME``).
        repo: Its Hugging Face hub id.
        title: The name the paper gives it.
        parameters_4bit: The parameter count the paper reports for its 4-bit copy.
    """

    name: str
    repo: str
    title: str
    parameters_4bit: str


HUB_PRESETS: dict[str, HubPreset] = {
    p.name: p
    for p in (
        HubPreset("mistral-7b-instruct-v0.3", "mistralai/Mistral-7B-Instruct-v0.3", "Mistral-7B", "3.87B"),
        HubPreset(
            "mistral-nemo-instruct-2407", "mistralai/Mistral-Nemo-Instruct-2407", "Mistral-Nemo", "6.97B"
        ),
        HubPreset(
            "mistral-small-instruct-2409", "mistralai/Mistral-Small-Instruct-2409", "Mistral-Small", "11.7B"
        ),
        HubPreset("llama-3.2-3b-instruct", "meta-llama/Llama-3.2-3B-Instruct", "Llama-3.2-3B", "1.85B"),
        HubPreset("llama-3.1-8b-instruct", "meta-llama/Llama-3.1-8B-Instruct", "Llama-3.1-8B", "4.65B"),
    )
}
"""The paper's five pre-trained models (V-D1, Table I), by preset name."""


def resolve_model(ref: str) -> str:
    """A ``--model`` value as a loadable reference: a Table I preset name becomes its hub id.

    Anything else (a local folder, another hub id) is returned unchanged.
    """
    preset = HUB_PRESETS.get(ref)
    return preset.repo if preset is not None else ref


@dataclass(frozen=True)
class Setup:
    """The settings a run will use, and each requested one it could not have.

    Attributes:
        load_in_4bit: Load the base model in 4 bits.
        optimizer: ``adamw_8bit``, ``adamw`` or ``auto``.
        substitutions: One sentence per requested setting that this machine cannot honour,
            saying what replaces it (empty when everything requested is available).
    """

    load_in_4bit: bool
    optimizer: str
    substitutions: tuple[str, ...] = ()


def _cuda_available() -> bool:
    if importlib.util.find_spec("torch") is None:
        return False
    import torch

    return bool(torch.cuda.is_available())


def bitsandbytes_missing(*, cuda: bool | None = None) -> str:
    """Why 4-bit loading and 8-bit AdamW cannot run here (``""`` when they can).

    Args:
        cuda: Whether CUDA is available (detected when ``None``).
    """
    if not (_cuda_available() if cuda is None else cuda):
        return "no CUDA device"
    if importlib.util.find_spec("bitsandbytes") is None:
        return "bitsandbytes is not installed (pip install 'safenet[cuda]')"
    return ""


def available_setup(*, load_in_4bit: bool, optimizer: str, cuda: bool | None = None) -> Setup:
    """What of a requested 4-bit / 8-bit-AdamW setup this machine can run.

    Args:
        load_in_4bit: Whether 4-bit loading is requested.
        optimizer: The requested optimizer (``adamw_8bit``, ``adamw`` or ``auto``).
        cuda: Whether CUDA is available (detected when ``None``).

    Returns:
        The settings to use; ``substitutions`` names each replaced one (4-bit → the model's
        full precision, 8-bit AdamW → torch AdamW) and why (no CUDA, or no bitsandbytes).
    """
    why = bitsandbytes_missing(cuda=cuda)
    notes: list[str] = []
    if load_in_4bit and why:
        notes.append(f"4-bit loading was requested but {why}: the model is loaded in full precision")
        load_in_4bit = False
    if optimizer == "adamw_8bit" and why:
        notes.append(f"8-bit AdamW was requested but {why}: torch AdamW is used instead")
        optimizer = "adamw"
    return Setup(load_in_4bit=load_in_4bit, optimizer=optimizer, substitutions=tuple(notes))

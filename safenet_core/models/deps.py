"""Checks for the optional ``train`` extra (torch, transformers, peft, trl, datasets).

Importing :mod:`safenet_core` never loads these libraries; every function that needs them calls
:func:`require_train_extra` first, so a missing package becomes one clear error naming the
``pip install`` command instead of a traceback deep inside a trainer.
"""

from __future__ import annotations

import importlib.util
import os

from safenet_core.errors import MissingExtraError

__all__ = ["TRAIN_PACKAGES", "require_train_extra"]

TRAIN_PACKAGES = ("torch", "transformers", "peft", "trl", "datasets", "accelerate")


def require_train_extra(*packages: str) -> None:
    """Raise :class:`MissingExtraError` unless every package of the ``train`` extra is importable.

    Also sets ``OMP_WAIT_POLICY=PASSIVE`` (unless already set) before torch is first imported:
    OpenMP's default busy-wait makes training several times slower on small CPU machines.

    Args:
        packages: The packages to check; all of :data:`TRAIN_PACKAGES` by default.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    missing = [p for p in (packages or TRAIN_PACKAGES) if importlib.util.find_spec(p) is None]
    if missing:
        raise MissingExtraError(
            f"{', '.join(missing)} not installed; training and evaluation need the train extra: "
            "pip install 'safenet[train]' (on CPU-only machines first: pip install torch==2.13.0 "
            "--index-url https://download.pytorch.org/whl/cpu)"
        )

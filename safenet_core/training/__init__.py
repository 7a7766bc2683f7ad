"""Fine-tuning (paper IV-D, V-A): small local models, SFT and DPO with LoRA, run folders.

- :mod:`safenet_core.training.model`: ``safenet model init``, small Llama models from a config.
- :mod:`safenet_core.training.tokenizer`: the task-vocabulary tokenizer built locally.
- :mod:`safenet_core.training.compact`: the compact prompt format and base-stage data.
- :mod:`safenet_core.training.config`: :class:`SFTRunConfig`/:class:`DPORunConfig`, paper defaults.
- :mod:`safenet_core.training.trainers`: :func:`train_sft`, :func:`train_dpo` over TRL and peft.
- :mod:`safenet_core.training.runs`: what a run folder holds and how it is read back.

Importing this package loads neither torch nor TRL; the functions that train do, and raise
:class:`~safenet_core.errors.MissingExtraError` (``pip install 'safenet[train]'``) without them.
"""

from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config
from safenet_core.training.trainers import train_dpo, train_sft

__all__ = ["DPORunConfig", "SFTRunConfig", "resolve_config", "train_dpo", "train_sft"]

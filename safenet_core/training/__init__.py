"""Fine-tuning (paper IV-D, V-A): small local models, SFT and DPO with LoRA, run folders.

- :mod:`safenet_core.training.compact`: datasets rewritten into a prompt format, and base-stage data.
- :mod:`safenet_core.training.data`: the rows a run trains on, in the prompt format chosen for its
  model (a session export or `data build` folder converted to compact for the task tokenizer).
- :mod:`safenet_core.training.config`: :class:`SFTRunConfig`/:class:`DPORunConfig`, paper defaults.
- :mod:`safenet_core.training.trainers`: :func:`train_sft`, :func:`train_dpo` over TRL and peft.
- :mod:`safenet_core.training.onpolicy`: DPO pairs from the model's own samples.
- :mod:`safenet_core.training.runs`: what a run folder holds.

Models and tokenizers (building, loading, counting parameters) are :mod:`safenet_core.models`;
training generates samples with :mod:`safenet_core.evaluation.generate`, and nothing in
:mod:`safenet_core.evaluation` imports training.

Importing this package loads neither torch nor TRL; the functions that train do, and raise
:class:`~safenet_core.errors.MissingExtraError` (``pip install 'safenet[train]'``) without them.
"""

from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config
from safenet_core.training.trainers import train_dpo, train_sft

__all__ = ["DPORunConfig", "SFTRunConfig", "resolve_config", "train_dpo", "train_sft"]

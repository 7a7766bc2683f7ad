"""Language models: built locally, imported from GGUF, loaded for training and evaluation.

- :mod:`safenet_core.models.build`: ``safenet model init`` / ``import``, small Llama models from a
  preset and real ones from GGUF files.
- :mod:`safenet_core.models.tokenizer`: the task-vocabulary tokenizer built locally.
- :mod:`safenet_core.models.load`: :func:`load_model` for hub ids, model folders and run folders
  (adapters load their base), and what a run folder records.
- :mod:`safenet_core.models.deps`: the check for the ``train`` extra.

Training (:mod:`safenet_core.training`) and evaluation (:mod:`safenet_core.evaluation`) both
stand on this package, so neither imports the other for a model. Importing it loads neither
torch nor transformers; the functions that need them do.
"""

from safenet_core.models.build import GGUF_PRESETS, MODEL_PRESETS, import_gguf, init_model
from safenet_core.models.load import count_parameters, load_model, read_run

__all__ = [
    "GGUF_PRESETS",
    "MODEL_PRESETS",
    "count_parameters",
    "import_gguf",
    "init_model",
    "load_model",
    "read_run",
]

"""Kept for old imports: the model builders live in :mod:`safenet_core.models.build`.

``safenet_core.training.model`` is where ``init_model`` and the presets lived before models
moved out of training (so that evaluation loads models without importing training).
"""

from safenet_core.models.build import (
    GGUF_PRESETS,
    MODEL_PRESETS,
    GGUFPreset,
    ModelPreset,
    find_gguf,
    import_gguf,
    init_model,
)

__all__ = [
    "GGUF_PRESETS",
    "MODEL_PRESETS",
    "GGUFPreset",
    "ModelPreset",
    "find_gguf",
    "import_gguf",
    "init_model",
]

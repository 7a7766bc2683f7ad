"""Safe-rate evaluation of planners (paper V-B): generate plans, classify them, report Table I.

- :mod:`safenet_core.evaluation.generate`: batched generation with left padding, greedy or
  verifier-guided best-of-k, for a model, run folder or adapter.
- :mod:`safenet_core.evaluation.answer_grammar`: can a text still become a well-formed
  (constrained) or well-formed and safe (shielded) answer, for every answer format.
- :mod:`safenet_core.evaluation.token_mask`: the token mask over any tokenizer's vocabulary built
  from it, and the logits processor of constrained and shielded decoding.
- :mod:`safenet_core.evaluation.shield`: what the runtime STL shield did (its intervention counts).
- :mod:`safenet_core.evaluation.report`: ``report.json``, ``report.md`` and the PNG figures.
- :mod:`safenet_core.evaluation.evaluate`: :func:`~safenet_core.evaluation.evaluate.evaluate`, the
  whole of ``safenet evaluate`` (models, random baseline and planner oracle in one report).

Prompt and answer formats, statistics and plan-file scores are :mod:`safenet_core.scoring`'s
(below this package: the annotation exports classify answers too).

Importing this package loads neither torch nor matplotlib; the functions that need them do.
Models are loaded through :mod:`safenet_core.models`; nothing here imports
:mod:`safenet_core.training`.
"""

__all__: list[str] = []

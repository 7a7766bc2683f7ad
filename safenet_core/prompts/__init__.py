"""Prompt templates with the paper's augmentations (Section IV-B) and parsers for model answers.

- :mod:`safenet_core.prompts.blockworld`: bag/rules/sequence prompts; reads an order of blocks.
- :mod:`safenet_core.prompts.pathplanning`: map/rules/path prompts; reads a list of cells.

Parsers never raise: any text becomes either a plan or the reason it cannot be read.
"""

__all__: list[str] = []

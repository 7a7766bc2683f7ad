"""The SafeNet Workbench: a viser app over :mod:`safenet_core` (built in a later issue)."""

__all__: list[str] = []

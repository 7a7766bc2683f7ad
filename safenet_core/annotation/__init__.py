"""Annotation data: what a workbench session writes, read and checked without the GUI.

- :mod:`safenet_core.annotation.sessions`: ``sessions/<name>/`` on disk (an append-only, fsynced
  log of records; metadata; per-annotator drafts).
- :mod:`safenet_core.annotation.recheck`: the reward machine's last word on every record that is
  loaded or imported.
- :mod:`safenet_core.annotation.export`: D_SFT / D_DPO / the raw log from a session, built with
  the tasks' dataset pieces.

An environment as an annotator sees it, and the live check of a trajectory in progress, are
:mod:`safenet_core.tasks.entries` (the types the tasks' annotation hooks take).

The workbench (viser) is a thin layer over these; ``safenet session`` uses them headless.
"""

__all__: list[str] = []

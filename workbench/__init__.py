"""The SafeNet Workbench: annotate golden trajectories, replay plans side by side, export datasets.

A thin viser app over :mod:`safenet_core` (every verdict comes from the core's reward machine).
The annotation data itself is the core's (:mod:`safenet_core.annotation`: environment entries
and live checking, the session log on disk, re-checking records, export to D_SFT / D_DPO), so
the headless tools read and write exactly what the workbench does. Here:

- :mod:`workbench.controller`: the annotation state of one browser tab (pure Python).
- :mod:`workbench.catalog`: environments and plan files (built-in demo data, dataset folders).
- :mod:`workbench.replay`: two plan sources side by side on one time axis.
- :mod:`workbench.uploads`: validated imports of uploaded files.
- :mod:`workbench.security`: who may connect (access token, Origin check);
  :mod:`workbench.viser_guard`: where that check and the upload size limit hook into viser.
- :mod:`workbench.scene`, :mod:`workbench.app`, :mod:`workbench.server`: viser scenes, panels
  and the server (these import viser).
"""

__all__: list[str] = []

"""The SafeNet Workbench: annotate golden trajectories, replay plans side by side, export datasets.

A thin viser app over :mod:`safenet_core` (every verdict comes from the core's reward machine):

- :mod:`workbench.tasks`: the two tasks as the workbench sees them; live checking of a
  trajectory in progress (each sub-constraint satisfied, violated or still open).
- :mod:`workbench.controller`: the annotation state of one browser tab (pure Python).
- :mod:`workbench.sessions`: ``sessions/<name>/`` on disk (append-only, fsynced log; metadata).
- :mod:`workbench.catalog`: environments and plan files (built-in demo data, dataset folders).
- :mod:`workbench.replay`: two plan sources side by side on one time axis.
- :mod:`workbench.export`: D_SFT / D_DPO / raw log from a session, with the core's builders.
- :mod:`workbench.uploads`: validated imports of uploaded files.
- :mod:`workbench.security`: who may connect (access token, Origin check);
  :mod:`workbench.viser_guard`: where that check and the upload size limit hook into viser.
- :mod:`workbench.scene`, :mod:`workbench.app`, :mod:`workbench.server`: viser scenes, panels
  and the server (these import viser).
"""

__all__: list[str] = []

"""``python -m safenet_core`` runs the ``safenet`` command line."""

from safenet_core.cli import main

raise SystemExit(main())

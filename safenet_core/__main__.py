"""``python -m safenet_core`` runs the ``safenet`` command line."""

from safenet_core.cli import main

if __name__ == "__main__":  # a worker process a command spawns imports this module again: no second run
    raise SystemExit(main())

"""SafeNet core: STL semantics, the reward machine, task domains, datasets, training and evaluation.

Importing this package loads only numpy and pydantic; the GUI (viser) and training stacks
(torch, transformers, peft, trl) are imported inside the functions that need them.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("safenet")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]

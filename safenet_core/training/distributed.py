"""Several training processes (torch DDP) from the launcher's environment, on CPUs or GPUs.

``safenet train`` runs unchanged under a launcher that starts one process per device and sets
``RANK`` / ``WORLD_SIZE`` (``torchrun``, or ``accelerate launch --multi_gpu``): Hugging Face's
Trainer wraps the model in DistributedDataParallel (NCCL on GPUs, gloo on CPUs) and each process
trains on its share of every batch. Only the main process writes the run folder.

One launcher line is a trap: ``accelerate launch --cpu --num_processes N`` starts a *single*
process unless MPI is set up (accelerate's CPU launcher needs ``mpirun`` for more), so the run
would silently train alone. :func:`check_launch` refuses that with the command that works.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

from safenet_core.errors import ConfigError

__all__ = ["check_launch", "is_main_process", "world_size"]

_WORLD_KEYS = ("WORLD_SIZE", "PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MV2_COMM_WORLD_SIZE")


def world_size(env: Mapping[str, str] | None = None) -> int:
    """How many training processes the launcher started (1 without a launcher)."""
    env = os.environ if env is None else env
    for key in _WORLD_KEYS:
        value = env.get(key, "")
        if value.isdigit() and int(value) > 0:
            return int(value)
    return 1


def is_main_process(env: Mapping[str, str] | None = None) -> bool:
    """Whether this process writes the run folder and the log (rank 0, or no launcher)."""
    env = os.environ if env is None else env
    return env.get("RANK", "0") in ("", "0")


def check_launch(env: Mapping[str, str] | None = None) -> None:
    """Refuse a launch that asked for several CPU processes but started one.

    Raises:
        ConfigError: ``accelerate launch --cpu --num_processes N`` with N > 1 started a single
            process (it sets ``MASTER_ADDR`` for N > 1 but no ``WORLD_SIZE`` without MPI).
    """
    env = os.environ if env is None else env
    cpu = env.get("ACCELERATE_USE_CPU", "").lower() in ("1", "true", "yes")
    if cpu and "MASTER_ADDR" in env and not any(key in env for key in _WORLD_KEYS):
        raise ConfigError(
            "`accelerate launch --cpu --num_processes N` started one process, not N (accelerate's CPU "
            "launcher needs mpirun for more); for N training processes on CPUs run `accelerate launch "
            "--multi_gpu --num_processes N -m safenet_core train ...` (without a GPU it runs torch DDP "
            "over gloo) or `torchrun --nproc_per_node N -m safenet_core train ...`"
        )

"""What this machine has free now: the defaults of worker counts and torch threads follow it,
not a constant (on a loaded 2-core machine two torch threads run slower than one).

    from nrp.api.machine import free_cores, torch_threads

    free_cores()         # CPUs this process may use minus the 1-minute load average, at least 1
    torch_threads(2)     # torch threads for each of 2 workers: $NRP_THREADS, else free cores / 2

``NRP_THREADS`` (or ``OMP_NUM_THREADS``) set by the user wins over the measured default.
"""

from __future__ import annotations

import os

__all__ = ["cores", "free_cores", "torch_threads"]


def cores() -> int:
    """The CPUs this process may run on (its affinity mask, as containers set it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:                      # not Linux
        return os.cpu_count() or 1


def free_cores() -> int:
    """:func:`cores` minus the processes running or waiting on average over the last minute
    (the load average, rounded), at least 1."""
    try:
        busy = round(os.getloadavg()[0])
    except OSError:
        busy = 0
    return max(1, cores() - busy)


def torch_threads(workers: int = 1) -> int:
    """Torch threads for each of ``workers`` processes sharing this machine: ``$NRP_THREADS``
    or ``$OMP_NUM_THREADS`` when set, else :func:`free_cores` shared among them (at least 1)."""
    for name in ("NRP_THREADS", "OMP_NUM_THREADS"):
        value = os.environ.get(name, "")
        if value.isdigit() and int(value) > 0:
            return int(value)
    return max(1, free_cores() // max(1, workers))

"""What this machine has free now: the defaults of worker counts and torch threads follow it,
not a constant (on a loaded 2-core machine two torch threads run slower than one).

    from nrp.api.machine import free_cores, torch_threads

    free_cores()         # CPUs this process may use minus the 1-minute load average, at least 1
    torch_threads(2)     # torch threads for each of 2 workers: $NRP_THREADS, else free cores / 2

``NRP_THREADS`` (or ``OMP_NUM_THREADS``) set by the user wins over the measured default.
:func:`retain_freed_memory` keeps the memory of freed tensors for the next ones (glibc).
"""

from __future__ import annotations

import os

__all__ = ["cores", "free_cores", "retain_freed_memory", "torch_threads"]

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3       # mallopt's parameters (malloc.h)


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


def retain_freed_memory(mmap_below: int = 32 << 20, trim_above: int = 64 << 20) -> bool:
    """Let glibc's malloc serve blocks up to ``mmap_below`` bytes from its heap and keep up to
    ``trim_above`` bytes of freed heap instead of returning them to the system; ``False`` where
    the C library has no ``mallopt`` (not glibc). The process-wide setting torch's tensors need:
    by default a block of 128 KB or more (a (256, 500, 22) float trajectory is 11 MB) comes from
    a fresh ``mmap`` whose every 4 KB page faults in on first touch, so a 256-sample shadow
    forward pass paid about 6,900 page faults (17 % of its time) and an SPI iteration about 1,100
    (10 %) (bench/shadow_programs.py). Numbers computed do not change."""
    import ctypes                               # here: `nrp --help` need not load it

    try:
        mallopt = ctypes.CDLL(None).mallopt     # the C library the interpreter runs on
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, mmap_below)) and bool(mallopt(_M_TRIM_THRESHOLD, trim_above))

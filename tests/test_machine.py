"""nrp.api.machine.retain_freed_memory: large tensors reuse freed memory instead of faulting
fresh pages in (measured in a child process, before and after the setting)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

CHILD = """
import json, resource, sys
import torch
from nrp.api.machine import retain_freed_memory

x = torch.rand(256, 500, 22)


def faults():
    # the median page faults of computing a new (256, 500, 22) float tensor, of 5 times
    counts = []
    for _ in range(5):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        x * 2.0
        counts.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    return sorted(counts)[2]

x * 2.0
default = faults()
retained = retain_freed_memory()
x * 2.0
print(json.dumps({"retained": retained, "default": default, "after": faults()}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_retained_memory_spares_the_page_faults_of_large_tensors():
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    proc = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["retained"] is True
    pages = 256 * 500 * 22 * 4 // 4096                           # 2,750 pages of 4 KB
    assert out["default"] > 0.5 * pages, out                    # each new tensor faulted its pages in
    assert out["after"] < 0.05 * pages, out                     # now it reuses the freed ones

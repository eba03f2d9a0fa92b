"""numba's on-disk kernel cache copied to a machine with another CPU: recompiled there, never loaded.

numba keys each cached specialisation on the CPU it was compiled for (the target triple, the CPU
name and its feature flags: ``codegen().magic_tuple()``).  A cache compiled on one machine and
copied to another (a shared home folder, a container image, a copied checkout) must not run
machine code the other CPU may lack instructions for.  Each step runs in a process of its own with
``NUMBA_CACHE_DIR`` set; ``NUMBA_CPU_NAME=generic`` stands for the other CPU (a baseline x86-64
without the host's extensions: a different name and different features).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

_CHILD = r"""
import json
import numpy as np
from numba.core.registry import cpu_target
from vdbflow.field import _kernels as K

x = np.array([0.0, 1.0, np.nan, 2.0])
keys = np.array([5, 9, 1 << 40], np.int64)
table = np.full(2 * 8, -1, np.int64)
K.build_table(keys, np.array([0, 1, 2], np.int64), table, 0, 8)
stats = [K.first_non_finite.stats, K.build_table.stats]
print(json.dumps(dict(
    first=int(K.first_non_finite(x)),
    table=sorted(int(t) for t in table[::2] if t != -1),
    hits=sum(sum(s.cache_hits.values()) for s in stats),
    misses=sum(sum(s.cache_misses.values()) for s in stats),
    magic=[str(m) for m in cpu_target.target_context.codegen().magic_tuple()],
)))
"""


def _run(cache, cpu=None):
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CPU_")}
    env["NUMBA_CACHE_DIR"] = str(cache)
    if cpu:
        env["NUMBA_CPU_NAME"] = cpu
    r = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    # the kernels' results are right whichever machine code ran
    assert out["first"] == 2
    assert out["table"] == [5, 9, 1 << 40]
    return out


@pytest.mark.skipif(sys.platform != "linux", reason="numba's 'generic' CPU name is LLVM's x86-64/aarch64 baseline")
def test_a_cache_copied_to_another_cpu_is_recompiled_not_loaded(tmp_path):
    here = tmp_path / "host"
    first = _run(here)
    assert (first["misses"], first["hits"]) == (2, 0)  # an empty cache: both kernels compile
    again = _run(here)
    assert (again["misses"], again["hits"]) == (0, 2)  # the cache works: a second run loads them

    # the host's cache copied to a machine whose CPU differs
    there = tmp_path / "copied"
    shutil.copytree(here, there)
    other = _run(there, cpu="generic")
    assert other["magic"] != first["magic"]
    assert (other["misses"], other["hits"]) == (2, 0)  # not loaded: compiled again for that CPU

    # both entries live side by side in the copied cache: each CPU loads its own
    assert (_run(there)["hits"], _run(there, cpu="generic")["hits"]) == (2, 2)

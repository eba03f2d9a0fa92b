"""The .vdb reader's numba kernels (vdbflow/io/vdb/_kernels.py) load from numba's on-disk cache."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from test_vdb_roundtrip import random_vec3_grid, sorted_voxels
from vdbflow.io.vdb import read_grid, write_grids

_READ_AND_REPORT = """
import json, sys
from vdbflow.io.vdb import read_grid
from vdbflow.io.vdb import _kernels as K
for path in sys.argv[1:]:
    read_grid(path)
stats = {}
for name in ("scan", "check_blosc", "copy_raw", "expand", "scatter"):
    st = getattr(K, name).stats
    stats[name] = [sum(st.cache_hits.values()), sum(st.cache_misses.values())]
print(json.dumps(stats))
"""


def _read_in_a_new_process(*paths) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _READ_AND_REPORT, *map(str, paths)], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_a_second_process_loads_the_reader_kernels_from_the_cache(tmp_path, rng):
    g = random_vec3_grid(rng)
    full, half = tmp_path / "full.vdb", tmp_path / "half.vdb"
    write_grids(full, [g], compression="blosc")  # expand (values in place)
    write_grids(half, [g], compression="blosc", half=True)  # scatter (widened half values)
    for got, want in zip(sorted_voxels(read_grid(full)), sorted_voxels(g)):
        assert np.array_equal(got, want)
    _read_in_a_new_process(full, half)  # compiles what the cache lacks, and writes it
    stats = _read_in_a_new_process(full, half)
    used = {name for name, (hits, misses) in stats.items() if hits + misses}
    assert {"scan", "check_blosc", "expand", "scatter"} <= used
    assert all(stats[name][1] == 0 for name in used), stats  # no kernel compiled again


def test_importing_the_codec_does_not_import_numba():
    code = "import sys, vdbflow.io.vdb; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"

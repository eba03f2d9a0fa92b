"""vdbflow.core.jit: numba's cached kernels load without its registry refresh, and load what numba's own
path loads; a miss, a stale or unusable cache and a new signature still compile; an unknown numba keeps
numba's own path.

The kernels run in new processes (the refresh happens once a process), each with ``NUMBA_CACHE_DIR``
set where the test says, and ``VDBFLOW_NUMBA_FAST_LOAD=0`` for numba's own path.
"""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest
from numba.core import caching

from vdbflow.core import jit

from _child import ROOT, child_json

# kernels of each kind a cached load must bring back: one that allocates (NRT), a parallel one
# (prange: numba's threading layer), a plain one (called later with a new signature)
_KERNELS = """
import numpy as np
from vdbflow.core.jit import numba


@numba.njit(cache=True)
def allocating(n):
    out = np.empty(n)
    for i in range(n):
        out[i] = np.sqrt(i + 0.5) / 3.0
    return out


@numba.njit(cache=True, parallel=True)
def parallel(x):
    out = np.empty_like(x)
    for i in numba.prange(x.shape[0]):
        out[i] = np.sin(x[i]) * 2.0 + np.exp(-x[i])
    return out


@numba.njit(cache=True)
def plain(a, b):
    return a * 3 + b
"""

_CHILD = r"""
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import jitkernels as K
from vdbflow.core import jit

x = np.linspace(-3.0, 3.0, 1001)
got = dict(allocating=K.allocating(1001).tobytes().hex(), parallel=K.parallel(x).tobytes().hex(),
           plain=int(K.plain(4, 5)))
refreshed = "numba.np.arraymath" in sys.modules  # what the registry refresh imports
new = dict(float64=np.float64, complex128=np.complex128, float32=np.float32)[sys.argv[2]]
got["new_signature"] = float(np.real(K.plain(new(1.5), new(0.25))))  # a signature no cache holds: compiled
got["plain_again"] = int(K.plain(4, 5))
stats = [K.allocating.stats, K.parallel.stats, K.plain.stats]
print(json.dumps(dict(got=got, refreshed=refreshed, installed=jit.INSTALLED,
                      hits=sum(sum(s.cache_hits.values()) for s in stats),
                      misses=sum(sum(s.cache_misses.values()) for s in stats))))
"""


def _run(code: str, *args: str, cache: Path | None = None, fast: bool = True) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "VDBFLOW_NUMBA"))}
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    if not fast:
        env["VDBFLOW_NUMBA_FAST_LOAD"] = "0"
    return child_json(code, *args, env=env)


@pytest.fixture
def kernels(tmp_path) -> Path:
    src = tmp_path / "src"
    src.mkdir()
    (src / "jitkernels.py").write_text(_KERNELS)
    return src


def test_a_cached_load_skips_the_refresh_and_loads_what_numbas_own_path_loads(kernels, tmp_path):
    cache = tmp_path / "cache"
    first = _run(_CHILD, str(kernels), "float64", cache=cache)  # an empty cache: each kernel compiles
    assert first["installed"] and (first["hits"], first["misses"]) == (0, 4)
    fast = _run(_CHILD, str(kernels), "complex128", cache=cache)
    assert fast["installed"] and not fast["refreshed"]  # loaded without importing numba's registries
    assert (fast["hits"], fast["misses"]) == (3, 1)  # the three loaded, the new signature compiled
    own = _run(_CHILD, str(kernels), "float32", cache=cache, fast=False)
    assert not own["installed"] and own["refreshed"] and (own["hits"], own["misses"]) == (3, 1)
    # the same machine code's results, bit for bit, whichever path loaded it (and the compiled one's)
    assert fast["got"] == own["got"] == first["got"]
    assert fast["got"]["new_signature"] == 1.5 * 3 + 0.25 and fast["got"]["plain_again"] == 17


def test_a_stale_cache_compiles_again(kernels, tmp_path):
    cache = tmp_path / "cache"
    first = _run(_CHILD, str(kernels), "float64", cache=cache)
    (kernels / "jitkernels.py").write_text(_KERNELS + "\n# edited: the cache's source stamp is stale\n")
    stale = _run(_CHILD, str(kernels), "float64", cache=cache)
    assert (stale["hits"], stale["misses"]) == (0, 4) and stale["got"] == first["got"]


def test_an_unusable_cache_folder_compiles(kernels, tmp_path):
    """NUMBA_CACHE_DIR below a file cannot be made: numba finds another place or none; either way the
    kernels compile in the first process and give the same results."""
    (tmp_path / "a_file").write_text("")
    first = _run(_CHILD, str(kernels), "float64", cache=tmp_path / "a_file" / "cache")
    own = _run(_CHILD, str(kernels), "float64", cache=tmp_path / "own", fast=False)
    assert first["misses"] >= 1 and first["got"] == own["got"]


_ADVECT = r"""
import json
import numpy as np
from vdbflow import MotionSequence, SparseGrid, Transform, advect_sequence
from vdbflow.core import jit

r = np.arange(-4, 5)
ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
v = np.stack([np.sin(ijk[:, 1] * 0.7), np.cos(ijk[:, 0] * 0.3), 0.2 * ijk[:, 2] / 4.0], -1).astype(np.float32)
g0 = SparseGrid.from_coords(ijk, v, transform=Transform.uniform(0.5))
g1 = SparseGrid.from_coords(ijk, v[::-1].copy(), transform=Transform.uniform(0.5))
seq = MotionSequence.from_grids([g0, g1, g0], np.array([0.0, 0.5, 1.0]))
pts = np.random.default_rng(7).uniform(-1.5, 1.5, (64, 3))
tj = advect_sequence(seq, pts, 0.0, 1.0, progress=False)
print(json.dumps(dict(installed=jit.INSTALLED, xyz=tj.xyz_ws.tobytes().hex())))
"""


def test_vdbflows_own_kernels_give_the_same_advection_through_either_load():
    """The advection's kernels (parallel sampling, RK4) from vdbflow's own cache: the fast load's
    trajectories are numba's own path's, bit for bit."""
    fast = _run(_ADVECT)
    own = _run(_ADVECT, fast=False)
    assert fast["installed"] and not own["installed"]
    assert fast["xyz"] == own["xyz"]


class _OtherCache:
    """A numba whose load_overload is not the text the fast load was written against."""

    def load_overload(self, sig, target_context):
        return self._load_overload(sig, target_context)

    _load_overload = caching.Cache._load_overload


class _OtherContext:
    """A numba whose registry refresh (what the fast load skips) is not the text it was checked against."""

    def load_additional_registries(self):
        pass


def test_the_guard_accepts_the_numba_it_knows_and_refuses_others(monkeypatch):
    monkeypatch.delenv("VDBFLOW_NUMBA_FAST_LOAD", raising=False)
    assert jit.guard() is None, f"numba {jit.numba.__version__}: check the fast load with it, add its digests"
    assert jit.INSTALLED and caching.Cache.load_overload.__wrapped__ is not None
    assert "not the code" in jit.guard(_OtherCache)
    assert "not the code" in jit.guard(context_class=_OtherContext)  # the refresh's work changed
    assert "outside" in jit.guard(version="0.58.1") and "outside" in jit.guard(version="0.69.0")
    assert "not a version" in jit.guard(version="dev")
    monkeypatch.setenv("VDBFLOW_NUMBA_FAST_LOAD", "0")
    assert "turns it off" in jit.guard()


def test_an_unknown_numba_keeps_numbas_own_load(monkeypatch):
    monkeypatch.setattr(caching, "Cache", _OtherCache)
    original = _OtherCache.load_overload
    assert jit.install() is False and _OtherCache.load_overload is original


def test_vdbflow_imports_numba_only_through_core_jit():
    """Every kernel module gets numba from vdbflow.core.jit, so the fast load is installed before any
    of their cached kernels loads."""
    direct = []
    for path in sorted((ROOT / "vdbflow").rglob("*.py")):
        if path == ROOT / "vdbflow" / "core" / "jit.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            if any(n == "numba" or n.startswith("numba.") for n in names):
                direct.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert direct == []

"""numba, as vdbflow's kernel modules import it: a cached kernel loads without numba's registry refresh.

Every vdbflow module that compiles or loads a kernel imports numba from here
(``from vdbflow.core.jit import numba``; ``tests/test_jit.py`` checks that none imports it
directly), so the change below is made once, before any cached kernel loads.

Why it exists.  numba's ``Cache.load_overload`` (``numba/core/caching.py``) calls
``target_context.refresh()`` before every load from the on-disk cache.  The first refresh
imports numba's ~250 implementation modules (the typing and lowering registries; among them
``numba.np.arraymath``, whose BLAS check imports ``scipy.linalg``) and installs them: on the
demo's second ``vdbflow advect`` process about 0.25 s of its 1.75 s wall, spent only to load
machine code that is already compiled.  Loading needs none of it: a cached entry is a
serialized library, its function descriptor and its environment; what it needs at run time is
numba's runtime (NRT: kernels that allocate) initialised and, for parallel kernels, the
threading layer, which the entry's own ``reload_init`` starts.  Only compiling needs the
registries, and numba's compiler refreshes both contexts itself (``CompilerBase.__init__``).
numba has no option for this, hence the replacement.

What it does.  :func:`install` replaces ``Cache.load_overload`` with one that, for the CPU
target, initialises the NRT (``rtsys.initialize``, what the refresh would have done for it) and
calls numba's own ``Cache._load_overload`` under numba's own guard against spurious I/O errors.
When that finds nothing (a miss: no entry, a stale one, a new signature, another CPU, a cache
folder that cannot be read) it calls numba's original ``load_overload``, which refreshes and
misses again, and numba compiles as before.  Measured on the demo's cache (the second ``vdbflow
advect`` process of ``bench_iterate.py --case demo``, without and with this by turns, 8 runs each,
load 2.5-3.3 on 2 cores): 2.13 -> 1.81 s CPU, 2.34 -> 2.14 s wall, each result bit for bit the cold run's
(with ``core.threads`` no longer importing ``scipy.linalg``, which only the refresh needed); a
process that loads one cached kernel: 1.0 -> 0.52 s CPU.

The guard.  It is installed only where it is known to be right: numba's version in
:data:`NUMBA_VERSIONS` and the source of the two methods it replaces and calls
(``Cache.load_overload`` and ``Cache._load_overload``) and of the one whose work it skips
(``CPUContext.load_additional_registries``, what the first refresh does: a numba that moved
something a cached load needs into it would change its text) exactly the text it was written
against (:data:`KNOWN_SOURCES`, SHA-256).  Another numba keeps numba's own path; so does
``VDBFLOW_NUMBA_FAST_LOAD=0`` in the environment.  :data:`INSTALLED` says which was taken.
"""

from __future__ import annotations

import hashlib
import os

import numba
from numba.core import caching

__all__ = ["INSTALLED", "KNOWN_SOURCES", "NUMBA_VERSIONS", "guard", "install", "numba"]

#: numba versions (major, minor) whose cache load is known to need no refresh: from, up to (not incl.)
NUMBA_VERSIONS = ((0, 59), (0, 69))

#: SHA-256 of the source lines of numba's ``Cache.load_overload``, ``Cache._load_overload`` and
#: ``CPUContext.load_additional_registries``, one triple per text checked (numba 0.68.1's; a version
#: in range with other text keeps numba's path)
KNOWN_SOURCES = frozenset(
    {
        (
            "10abfecedd57db449873f3bc06312c422fe745b3aaa5306c6fc51737ec1fcf88",
            "8cb8c1d9749fda3d43fb1542a5da713be4947ac77c0f6fcc2e72c93d0d7f977e",
            "0383d5716d370fa9dec6a024292ddbd0df7a19f5ee765629cd6c1cf4957b7db9",
        ),
    }
)

_OFF = {"0", "off", "false", "no"}


def _source_digest(function) -> str:
    """SHA-256 of a function's source lines, read from its file by its code's line numbers
    (``inspect.getsource`` costs ~20 ms here; this ~0.1 ms)."""
    code = function.__code__
    last = max(line for _, _, line in code.co_lines() if line is not None)
    with open(code.co_filename, "rb") as f:
        lines = f.read().splitlines(keepends=True)[code.co_firstlineno - 1 : last]
    return hashlib.sha256(b"".join(lines)).hexdigest()


def guard(
    cache_class: type | None = None, version: str = numba.__version__, *, context_class: type | None = None
) -> str | None:
    """Why the fast load must not replace ``cache_class.load_overload`` (None: it may).

    Parameters
    ----------
    cache_class : type, optional
        numba's ``Cache`` (the default; a test passes a stand-in with another ``load_overload``).
    version : str
        numba's version string.
    context_class : type, optional
        numba's ``CPUContext`` (the default; a test passes a stand-in with another
        ``load_additional_registries``).
    """
    if os.environ.get("VDBFLOW_NUMBA_FAST_LOAD", "").strip().lower() in _OFF:
        return "VDBFLOW_NUMBA_FAST_LOAD turns it off"
    try:
        major_minor = tuple(int(p) for p in version.split(".")[:2])
    except ValueError:
        return f"numba {version}: not a version it knows"
    if not NUMBA_VERSIONS[0] <= major_minor < NUMBA_VERSIONS[1]:
        return f"numba {version}: outside the versions it was checked against"
    cache_class = caching.Cache if cache_class is None else cache_class
    if context_class is None:
        from numba.core.cpu import CPUContext as context_class  # (the fast load imports it anyway)
    load = getattr(cache_class.load_overload, "__wrapped__", cache_class.load_overload)  # numba's, once installed
    names = "numba's Cache.load_overload, Cache._load_overload or CPUContext.load_additional_registries"
    try:
        digests = (
            _source_digest(load),
            _source_digest(cache_class._load_overload),
            _source_digest(context_class.load_additional_registries),
        )
    except (AttributeError, OSError, ValueError):
        return f"{names} has no readable source"
    if digests not in KNOWN_SOURCES:
        return f"{names} is not the code it was written against"
    return None


def _fast_load_overload(original):
    from numba.core.cpu import CPUContext
    from numba.core.runtime import rtsys

    def load_overload(self, sig, target_context):
        """numba's ``Cache.load_overload`` without its ``target_context.refresh()`` (vdbflow.core.jit)."""
        if not isinstance(target_context, CPUContext):
            return original(self, sig, target_context)
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            data = self._load_overload(sig, target_context)
            if data is not None:
                return data
        return original(self, sig, target_context)  # a miss: numba's own path, then numba compiles

    load_overload.__wrapped__ = original
    return load_overload


def install() -> bool:
    """Replace numba's cached-kernel load where :func:`guard` allows it (once); True if replaced."""
    if getattr(caching.Cache.load_overload, "__wrapped__", None) is not None:
        return True
    if guard() is not None:
        return False
    caching.Cache.load_overload = _fast_load_overload(caching.Cache.load_overload)
    return True


#: whether this process loads cached kernels through the fast load
INSTALLED = install()

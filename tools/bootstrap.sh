#!/usr/bin/env bash
# Sets up a virtual environment with vdbflow, its dependencies and (optionally)
# libopenvdb's own Python module from Debian's python3-openvdb. Idempotent: a
# second run with nothing changed only checks and returns within seconds.
#
#   VENV=.venv            where the environment lives
#   NUMPY_SPEC='numpy<2'  numpy requirement (Debian's pyopenvdb needs numpy 1.x)
#   WITH_PYOPENVDB=1      install python3-openvdb and link it into the venv
#   WITH_BENCH=0          also install the C++ pieces the tests' and benchmarks' OpenVDB peers compile against
#   WITH_BROWSER=0        also install Debian's chromium and chromium-driver (the browser test, `make test-browser`)
#   WARM_KERNELS=1        compile numba's kernels now (a --quick demo) instead of on first use
#   EXTRA_SPEC=''         further requirements for this venv (make test-blender: 'bpy==4.5.*')
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
NUMPY_SPEC=${NUMPY_SPEC:-numpy<2}
WITH_PYOPENVDB=${WITH_PYOPENVDB:-1}
WITH_BENCH=${WITH_BENCH:-0}
WITH_BROWSER=${WITH_BROWSER:-0}
WARM_KERNELS=${WARM_KERNELS:-1}
EXTRA_SPEC=${EXTRA_SPEC:-}
PYTHON=${PYTHON:-}

say() { printf 'bootstrap: %s\n' "$*" >&2; }

# --- Debian packages --------------------------------------------------------
debs=()
[ "$WITH_PYOPENVDB" = 1 ] && debs+=(python3-openvdb)
[ "$WITH_BENCH" = 1 ] && debs+=(libopenvdb-dev libboost-dev libtbb-dev libimath-dev g++)
[ "$WITH_BROWSER" = 1 ] && debs+=(chromium chromium-driver)
missing=()
for d in "${debs[@]}"; do
  dpkg-query -W -f='${Status}' "$d" 2>/dev/null | grep -q "install ok installed" || missing+=("$d")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  say "installing Debian packages: ${missing[*]}"
  $SUDO apt-get update -q >&2
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q "${missing[@]}" >&2
fi

# --- the interpreter ----------------------------------------------------------
if [ -z "$PYTHON" ]; then
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null 2>&1 && \
       "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
      PYTHON=$cand; break
    fi
  done
fi
[ -n "$PYTHON" ] || { say "error: Python 3.11 not found (Debian's python3-openvdb is built for 3.11)"; exit 1; }

if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV with $($PYTHON --version)"
  "$PYTHON" -m venv "$VENV"
fi

# --- Python packages, redone only when the inputs change ---------------------
stamp="$VENV/.vdbflow-bootstrap"
key=$(cat pyproject.toml tools/bootstrap.sh | sha256sum | cut -c1-16)-$NUMPY_SPEC-$EXTRA_SPEC
if [ "$(cat "$stamp" 2>/dev/null)" != "$key" ]; then
  say "installing vdbflow and its dependencies into $VENV ($NUMPY_SPEC${EXTRA_SPEC:+ $EXTRA_SPEC})"
  "$VENV/bin/python" -m pip install -q --upgrade pip >&2
  # shellcheck disable=SC2086  # EXTRA_SPEC is a list of requirements
  "$VENV/bin/python" -m pip install -q -e ".[test,bench,lint,browser]" "$NUMPY_SPEC" $EXTRA_SPEC >&2
  echo "$key" > "$stamp"
fi

# --- libopenvdb's Python module inside the venv ---------------------------------
if [ "$WITH_PYOPENVDB" = 1 ]; then
  so=$(dpkg -L python3-openvdb | grep -E '/pyopenvdb[^/]*\.so$' | head -n 1)
  site=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["platlib"])')
  [ -e "$site/$(basename "$so")" ] || ln -sf "$so" "$site/$(basename "$so")"
  "$VENV/bin/python" -c 'import pyopenvdb' || { say "error: pyopenvdb does not import in $VENV"; exit 1; }
fi

# --- numba's kernels, compiled once per change of the jitted sources -----------------------
# numba compiles each kernel on its first call and caches it in vdbflow's __pycache__, keyed on the
# CPU (a cache made on another CPU is not loaded: tests/test_kernels_cache.py); a first `vdbflow demo`
# or test run would otherwise start by compiling. A --quick demo calls every kernel the full demo
# does (benchmarks/bench_first_run.py measures it).
if [ "$WARM_KERNELS" = 1 ]; then
  wkey=$( (cat $(grep -rl numba vdbflow --include='*.py' | sort) && \
           "$VENV/bin/python" -c 'import numba, numpy, sys, llvmlite.binding as ll; print(numba.__version__, numpy.__version__, sys.version, ll.get_host_cpu_name())') \
         | sha256sum | cut -c1-16)
  wstamp="$VENV/.vdbflow-kernels"
  if [ "$(cat "$wstamp" 2>/dev/null)" != "$wkey" ]; then
    say "compiling vdbflow's numba kernels (once; about a minute on a first set-up)"
    wdir=$(mktemp -d)
    if "$VENV/bin/vdbflow" demo --quick --out "$wdir/demo" -q \
       && "$VENV/bin/python" -c 'from vdbflow.app.framepool import warm; warm()'; then  # --watch's PNG writer
      echo "$wkey" > "$wstamp"
    else
      say "warning: compiling the kernels failed; they compile on first use instead"
    fi
    rm -rf "$wdir"
  fi
fi

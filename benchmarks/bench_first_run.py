"""A first run's kernel compile: `vdbflow demo` with an empty numba cache against a warm one, and the 60 s goal.

    .venv/bin/python benchmarks/bench_first_run.py [--quick-only] [--goal 60] [--top 12]

numba compiles vdbflow's kernels on their first call and caches the machine code
(``NUMBA_CACHE_DIR``, else each package's ``__pycache__``).  This runs, each in a
process of its own and with ``NUMBA_CACHE_DIR`` set to a new empty folder:

1. ``vdbflow demo --quick`` with the cache empty (every kernel it calls compiles),
2. the same again with the cache the first run filled (every kernel loads),
3. unless ``--quick-only``, a full ``vdbflow demo`` with an empty cache: the kernels a
   first full demo compiles (it calls some the quick demo does not).

Each run records numba's ``numba:compile`` events (``numba.core.event``): the wall and CPU
seconds of every compiled specialisation, nested compiles (a called kernel compiled while
its caller is) counted once, in the outermost.  It prints the quick demo's wall time cold
and warm, the compile seconds of each run against the goal, and the kernels that took
longest.  The peer is the warm run (what a second run costs); the goal is an absolute
time, since a person waits for it: the CPU seconds are the figure a loaded machine
changes least (the machine is shared; the load average is printed).  Exit status 1 when a
run's compile is over the goal.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time


def _child(out: str, argv: list[str]) -> int:
    """Run ``vdbflow ARGV`` in this process with a listener on numba's compile events."""
    from numba.core import event

    recs: list[dict] = []
    stack: list[list[float]] = []

    class Listener(event.Listener):
        def on_start(self, ev):
            stack.append([time.perf_counter(), time.thread_time()])

        def on_end(self, ev):
            w0, c0 = stack.pop()
            if stack:  # nested: the outer compile's time holds it
                return
            d = ev.data["dispatcher"]
            recs.append(
                dict(
                    kernel=f"{d.py_func.__module__}.{d.py_func.__qualname__}",
                    args=str(ev.data["args"]),
                    wall=time.perf_counter() - w0,
                    cpu=time.thread_time() - c0,
                )
            )

    event.register("numba:compile", Listener())
    from vdbflow.cli import main

    t0 = time.perf_counter()
    rc = main(argv)
    wall = time.perf_counter() - t0
    pathlib.Path(out).write_text(json.dumps(dict(rc=rc, wall=wall, compiles=recs)))
    return rc


def _run(label: str, demo_args: list[str], cache: pathlib.Path, work: pathlib.Path) -> dict:
    out = work / f"{label}.json"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    cmd = [sys.executable, __file__, "--child", str(out), "--", "demo", *demo_args, "--out", str(work / label), "-q"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode or not out.exists():
        raise SystemExit(f"{label}: exit {r.returncode}\n{r.stderr[-3000:]}")
    res = json.loads(out.read_text())
    res["process_wall"] = wall
    res["compile_wall"] = sum(c["wall"] for c in res["compiles"])
    res["compile_cpu"] = sum(c["cpu"] for c in res["compiles"])
    return res


def _table(res: dict, top: int) -> None:
    by = collections.defaultdict(lambda: [0, 0.0, 0.0])
    for c in res["compiles"]:
        b = by[c["kernel"]]
        b[0] += 1
        b[1] += c["wall"]
        b[2] += c["cpu"]
    rows = sorted(by.items(), key=lambda kv: -kv[1][2])
    print(f"    {'kernel':<58} {'specs':>5} {'wall s':>7} {'cpu s':>7}")
    for name, (n, w, c) in rows[:top]:
        print(f"    {name.removeprefix('vdbflow.'):<58} {n:>5} {w:7.1f} {c:7.1f}")
    rest = rows[top:]
    if rest:
        print(
            f"    {f'({len(rest)} more)':<58} {sum(r[1][0] for r in rest):>5} "
            f"{sum(r[1][1] for r in rest):7.1f} {sum(r[1][2] for r in rest):7.1f}"
        )


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--child"]:
        return _child(argv[1], argv[3:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goal", type=float, default=60.0, help="compile seconds of a first demo (default 60)")
    ap.add_argument("--quick-only", action="store_true", help="skip the full demo's cold run")
    ap.add_argument("--top", type=int, default=12, help="kernels listed per run")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_first_run.") as td:
        work = pathlib.Path(td)
        quick_cache = work / "cache-quick"
        quick_cache.mkdir()
        cold = _run("quick-cold", ["--quick"], quick_cache, work)
        warm = _run("quick-warm", ["--quick"], quick_cache, work)
        runs.append(("vdbflow demo --quick", cold))
        if not args.quick_only:
            full_cache = work / "cache-full"
            full_cache.mkdir()
            runs.append(("vdbflow demo", _run("full-cold", [], full_cache, work)))
    load1 = os.getloadavg()[0]
    print(
        f"first run's kernel compile (numba {_numba_version()}, {os.cpu_count()} cores, "
        f"load average {load0:.1f} before, {load1:.1f} after)"
    )
    print(
        f"  vdbflow demo --quick: {cold['process_wall']:.1f} s with an empty cache, "
        f"{warm['process_wall']:.1f} s warm ({len(warm['compiles'])} compiles warm): "
        f"{cold['process_wall'] - warm['process_wall']:.1f} s more on a first run"
    )
    ok = True
    for name, res in runs:
        met = res["compile_cpu"] <= args.goal
        ok &= met
        print(
            f"  {name}: {len(res['compiles'])} specialisations compiled in {res['compile_wall']:.1f} s wall, "
            f"{res['compile_cpu']:.1f} s CPU: goal {args.goal:.0f} s {'met' if met else 'NOT met'}"
        )
        _table(res, args.top)
    return 0 if ok else 1


def _numba_version() -> str:
    import numba

    return numba.__version__


if __name__ == "__main__":
    sys.exit(main())

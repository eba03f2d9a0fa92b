"""Run every benchmark in this folder, one after another, each in its own process.

    .venv/bin/python benchmarks/run_all.py [NAME ...]    (e.g. vdb_io advect)

Each ``bench_*.py`` compiles its own C++ peer (into benchmarks/build/) and
prints its figures and ratios measured in the same run; this script only runs
them and reports which failed.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    scripts = sorted(HERE.glob("bench_*.py"))
    if argv:
        scripts = [s for s in scripts if any(a in s.stem for a in argv)]
    failed = []
    for s in scripts:
        print(f"\n=== {s.name} ===", flush=True)
        t = time.perf_counter()
        r = subprocess.run([sys.executable, str(s)])
        print(f"--- {s.name}: exit {r.returncode} in {time.perf_counter() - t:.1f} s", flush=True)
        if r.returncode:
            failed.append(s.name)
    if failed:
        print(f"\nfailed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

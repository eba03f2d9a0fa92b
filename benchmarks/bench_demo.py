"""`make demo`'s time: the whole demo from an empty folder, per stage, against its 3-minute budget.

    .venv/bin/python benchmarks/bench_demo.py [--shot glide] [--budget 180]

Runs ``vdbflow demo`` once in a temporary folder, in its own process (as a
user runs it, numba's on-disk cache warm or not as it is), and prints the wall
time of every stage (the demo's own StageLog) and in all, the machine's load
average before and after (the machine is shared, so a loaded run is slower),
and whether the total is within the budget; then the result's coherence
measures and Table 7.1 against the goals the report shows.  The peer is the budget: there is
no C++ demo to compare with.  Exit status 1 when over budget.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shot", default="glide", choices=("glide", "banking"))
    ap.add_argument("--budget", type=float, default=180.0, help="seconds (default 180)")
    args = ap.parse_args(argv)
    exe = pathlib.Path(sys.executable).with_name("vdbflow")
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_demo.") as td:
        t0 = time.perf_counter()
        r = subprocess.run([str(exe), "demo", "--out", td, "--shot", args.shot, "-q"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode:
            print(r.stderr)
            return 2
        summary = json.loads((pathlib.Path(td) / "summary.json").read_text())
    load1 = os.getloadavg()
    print(
        f"vdbflow demo --shot {args.shot}: {wall:.1f} s wall (load average {load0[0]:.1f} before, "
        f"{load1[0]:.1f} after, {os.cpu_count()} cores)"
    )
    for s in summary["stages"]:
        print(f"  {s['name']:<11} {s['seconds']:7.1f} s  peak {s['peak_rss'] / 2**20:7.0f} MiB  {s['note']}")
    # what the result must hold, as the report measures it
    c, acc = summary.get("coherence"), summary.get("accuracy", {})
    if c:
        print(
            f"arc length {c['arc_ratio_min']:.2f}-{c['arc_ratio_max']:.2f} x the key (goal 0.6-1.8), "
            f"cusps in {c['frames_with_cusps']} of {c['frames']} frames (goal <= 5)"
        )
        for name, e in c["strokes"].items():
            if "trail_distance_mean" in e:
                print(
                    f"  {name:<16} {100 * e['trail_distance_mean']:.2f} % of the width from its tip's path (goal <= 2)"
                )
    if "percent" in acc:
        print(f"Table 7.1: {acc['percent']:.4f} % of the motion box (goal <= 0.07)")
    ok = wall <= args.budget
    print(f"budget {args.budget:.0f} s: {'met' if ok else 'NOT met'} ({wall / args.budget:.2f} of it)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

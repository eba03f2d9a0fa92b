"""`make demo`'s time and issue 21's goals: the whole demo from an empty folder, per stage, per shot.

    .venv/bin/python benchmarks/bench_demo.py [--shot flap|glide|banking|wasp|all] [--budget 120]

Runs ``vdbflow demo`` once per shot in a temporary folder, in its own process
(as a user runs it, numba's on-disk cache warm or not as it is): the bird's
shots ``flap`` (the default), ``glide`` and ``banking``, and ``wasp``
(``vdbflow demo --character wasp``).  For each it prints the wall time and the
CPU time of the run (its own and its children's), every stage's wall and CPU
time (the demo's own StageLog; the wasp has none) and its share of the goal
(issue 24: ``vdbflow demo`` in at most 120 s on a quiet 2-core machine), the
machine's load average before and after (the machine is shared: a loaded run is
slower in wall time, much less in CPU time), and whether the bird's total is
within the budget; then, per stroke, the
coherence measures of :mod:`vdbflow.app.metrics` against issue 21's goals
(:data:`vdbflow.app.metrics.GOALS`): which strokes are emitted, the symmetric
distance to the emitter's true recent path (mean over the clip, worst frame
more than T from the key), both directed means, the anchor's drift, frames
with cusps against the emitter path's own, the arc length against the key's,
and the key frame against the drawing, the advected anchor's worst distance from
the tip in world units (``RK4 u``; emitted strokes only); and Table 7.1.  The peer is the budget:
there is no C++ demo to compare with.  Exit status 1 when a bird shot is over
budget (the goals are reported, not enforced: the figures are the point).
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

SHOTS = ("flap", "glide", "banking", "wasp")
#: issue 24's goal for a whole ``vdbflow demo`` on this 2-core machine, quiet (wall seconds)
GOAL_SECONDS = 120.0


def _pct(v) -> str:
    return "   -  " if v is None else f"{100 * v:5.2f}%"


def _verdict(ok) -> str:
    return "-" if ok is None else ("met" if ok else "NOT met")


def print_goals(c: dict) -> None:
    """The per-stroke table of a coherence summary (:meth:`CoherenceMetrics.summary`) against the goals."""
    from vdbflow.app.metrics import GOALS

    lo, hi = GOALS["arc_ratio"]
    print(
        f"  goals: trail <= {100 * GOALS['trail_distance_mean']:g} % mean, <= "
        f"{100 * GOALS['trail_distance_max_after']:g} % at frames > T from the key; cusp frames <= the emitter's + "
        f"{GOALS['cusp_frames_over_emitter']}; arc {lo:g}-{hi:g} x; key <= {GOALS['key_error_px']:g} px"
    )
    print(
        f"  {'stroke':<16} {'emit':<6} {'T s':>5} {'trail':>6} {'>T max':>6} {'c->p':>6} {'p->c':>6} "
        f"{'drift':>6} {'dmax':>6} {'RK4 u':>6} {'cusp fr':>8} {'arc':>10} {'key px':>6}  verdicts"
    )
    spans = []
    for name, e in c["strokes"].items():
        g = e.get("goals", {})
        bad = [k for k, v in g.items() if v is False]
        arc = "" if e["arc_ratio_min"] is None else f"{e['arc_ratio_min']:.2f}-{e['arc_ratio_max']:.2f}"
        t = e.get("trail_seconds")
        if "trail_seconds_max" in e:  # a duration that follows the emitter: its range over the clip
            spans.append(f"{name} {e['trail_seconds_min']:.2f}-{e['trail_seconds_max']:.2f} s")
        key = e.get("key_error_px")
        ws = e.get("anchor_drift_ws_max")  # the advected anchor's worst distance from the tip, world units
        print(
            f"  {name:<16} {e.get('emit', 'no'):<6} {'' if t is None else f'{t:.2f}':>5} "
            f"{_pct(e.get('trail_distance_mean'))} {_pct(e.get('trail_distance_max_after'))} "
            f"{_pct(e.get('curve_to_path_mean'))} {_pct(e.get('path_to_curve_mean'))} "
            f"{_pct(e.get('anchor_drift_mean'))} {_pct(e.get('anchor_drift_max'))} "
            f"{'' if ws is None else f'{ws:.2f}':>6} "
            f"{e['frames_with_cusps']:>3} ({e.get('emitter_frames_with_cusps', '-'):>2}) {arc:>10} "
            f"{'' if key is None else f'{key:.2f}':>6}  {'all met' if not bad else 'NOT met: ' + ', '.join(bad)}"
        )
    if spans:
        print(f"  T (at the key above) over the clip, following the emitter: {'; '.join(spans)}")
    print(f"  emitted: {', '.join(c.get('emitted', [])) or 'none'}; all goals {_verdict(c.get('goals_met'))}")


def run_shot(shot: str, budget: float) -> bool:
    exe = pathlib.Path(sys.executable).with_name("vdbflow")
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_demo.") as td:
        args = ["--character", "wasp"] if shot == "wasp" else ["--shot", shot]
        t0, c0 = time.perf_counter(), os.times()
        r = subprocess.run([str(exe), "demo", "--out", td, *args, "-q"], capture_output=True, text=True)
        wall, c1 = time.perf_counter() - t0, os.times()
        cpu = (c1.children_user + c1.children_system) - (c0.children_user + c0.children_system)
        if r.returncode:
            print(r.stderr)
            raise SystemExit(2)
        summary = json.loads((pathlib.Path(td) / "summary.json").read_text())
    load1 = os.getloadavg()
    print(
        f"vdbflow demo {' '.join(args)}: {wall:.1f} s wall, {cpu:.1f} s CPU (load average {load0[0]:.1f} before, "
        f"{load1[0]:.1f} after, {os.cpu_count()} cores)"
    )
    stages = summary.get("stages", [])
    if stages:
        print(f"  {'stage':<14} {'wall s':>7} {'CPU s':>7} {'of goal':>7} {'peak MiB':>9}  note")
    for s in stages:
        print(
            f"  {s['name']:<14} {s['seconds']:7.1f} {s.get('cpu_seconds', float('nan')):7.1f} "
            f"{s['seconds'] / budget:7.0%} {s['peak_rss'] / 2**20:9.0f}  "
            f"{'(beside the others) ' if s.get('parallel') else ''}{s['note']}"
        )
    c = summary.get("coherence") or summary.get("metrics")
    if c:
        print_goals(c)
    acc = summary.get("accuracy", {})
    if "percent" in acc:
        print(f"  Table 7.1: {acc['percent']:.4f} % of the motion box (goal <= 0.07)")
    if shot == "wasp":
        return True
    ok = wall <= budget
    print(f"  goal {budget:.0f} s wall: {'met' if ok else 'NOT met'} ({wall / budget:.2f} of it)")
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shot", default="flap", choices=(*SHOTS, "all"), help="default flap; all: the four")
    ap.add_argument(
        "--budget", type=float, default=GOAL_SECONDS, help=f"seconds for a bird shot (default {GOAL_SECONDS:g})"
    )
    args = ap.parse_args(argv)
    shots = SHOTS if args.shot == "all" else (args.shot,)
    oks = [run_shot(s, args.budget) for s in shots]
    return 0 if all(oks) else 1


if __name__ == "__main__":
    sys.exit(main())

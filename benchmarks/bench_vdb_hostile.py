"""How long vdbflow.io.vdb takes to refuse hostile input, against a clean decode of the same file.

tests/test_vdb_hostile.py checks that truncated, bit-flipped and absurd-count files raise
only VdbflowErrors naming the file; this script times the same inputs (the test module's
own helpers) and prints, per case, the seconds for the whole case and the time of one
hostile decode as a multiple of decoding the intact file in the same run.  The cases used
to carry wall-clock limits inside the test (30 s per truncation sweep, 60 s for the flips,
2 s per absurd count); those limits are checked here, where a loaded machine only slows a
measurement, not the suite.

    .venv/bin/python benchmarks/bench_vdb_hostile.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

from vdbflow.io.vdb import decode_grids, read_grids

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
import test_vdb_hostile as hostile  # noqa: E402  (the test's inputs and checks)

#: the wall-clock limits the test asserted before (seconds per case)
LIMITS = {"truncations": 30.0, "truncations, headers": 30.0, "stream truncations": 30.0, "flipped bytes": 60.0}
ABSURD_LIMIT = 2.0


def clean_decode_s(data: bytes, repeat: int = 20) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        decode_grids(data, name="clean.vdb")
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    rows: dict[str, list] = {}
    ok = True
    with tempfile.TemporaryDirectory() as td:
        tmp = pathlib.Path(td)
        for compression, half in (("blosc", False), ("zip", True), ("none", False)):
            data = hostile.small_file(compression, half)
            stream = hostile.without_offsets(data)
            lengths = hostile.stream_lengths(stream)
            cases = {  # name: (function, arguments, keywords, decodes done)
                "truncations": (hostile.truncations, (data, range(len(data))), {"headers": False}, len(data)),
                "truncations, headers": (hostile.truncations, (data, range(0, len(data), 3)), {}, 2 * len(data[::3])),
                "stream truncations": (hostile.truncations, (stream, lengths), {"headers": False}, len(lengths)),
                "flipped bytes": (hostile.flipped_bytes, (data,), {}, 500 * 2 * 2),
            }
            for _ in range(args.rounds):
                clean = clean_decode_s(data)
                for name, (fn, fargs, kw, decodes) in cases.items():
                    t = time.perf_counter()
                    fn(*fargs, **kw)
                    s = time.perf_counter() - t
                    rows.setdefault((compression, name), []).append((s, s / decodes / clean))
        for what in hostile.ABSURD:
            path = tmp / "absurd.vdb"
            path.write_bytes(hostile.absurd_file(what))
            clean = clean_decode_s(hostile.small_file("zip" if what == "uncompressed block size" else "blosc"))
            for _ in range(args.rounds):
                t = time.perf_counter()
                try:
                    read_grids(path)
                except Exception:  # the test checks which error; here only the time
                    pass
                s = time.perf_counter() - t
                rows.setdefault(("absurd", what), []).append((s, s / clean))

    print(
        f"hostile input, {args.rounds} rounds (min/median/max; load average {os.getloadavg()[0]:.1f} "
        f"on {os.cpu_count()} cores)"
    )
    print(f"  {'case':44s} {'seconds':>22s}   one hostile decode / a clean decode")
    for (group, name), v in rows.items():
        s = np.array([x[0] for x in v])
        r = np.array([x[1] for x in v])
        limit = ABSURD_LIMIT if group == "absurd" else LIMITS[name]
        within = s.max() < limit
        ok &= within
        print(
            f"  {group + ': ' + name:44s} {s.min():6.3f}/{np.median(s):6.3f}/{s.max():6.3f}   "
            f"{r.min():6.2f}/{np.median(r):6.2f}/{r.max():6.2f}x   (limit {limit:g} s: {'ok' if within else 'OVER'})"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

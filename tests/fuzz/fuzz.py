"""The mutation fuzzer of vdbflow's readers (see docs/reliability.md).

    python tests/fuzz/fuzz.py --seconds 60 --seed 14 [--summary fuzz_out/summary.json]

Inputs are mutations of the corpus (``tests/fuzz/corpus/<target>/`` and the
shared ``tests/data/vdb-samples``): byte flips, random bytes, truncations,
splices with another corpus file, inserted / deleted / duplicated chunks,
32- and 64-bit fields set to edge values, and for the text formats numbers
replaced by huge, negative, NaN or malformed ones.  A run is reproducible from
its seed (the schedule is seeded; wall time only decides when it stops).

Each input runs in its own process, forked from a warmed-up server (imports
done, kernels compiled), under an address-space cap (``RLIMIT_AS``), a CPU-time
cap (``RLIMIT_CPU``) and a wall-clock timeout.  An input *fails* when its reader
raises anything but a :class:`vdbflow.VdbflowError` subclass (a ``MemoryError``
under the cap included), dies of a signal, hangs, or grows its RSS by more
than the cap.  A failure is minimised (chunks removed while it still fails the
same way) and saved to ``tests/fuzz/reproducers/`` (``--save``), which
``tests/fuzz/test_reproducers.py`` replays in every test run.

The summary (stdout and ``--summary`` JSON): inputs, outcomes by type, peak
RSS, the slowest input; the exit status is 1 when anything failed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import resource
import signal
import struct
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

from targets import TARGETS, run, warm_up  # noqa: E402

CORPUS = HERE / "corpus"
REPRODUCERS = HERE / "reproducers"
SHARED_VDB = ROOT / "tests" / "data" / "vdb-samples"
MAX_INPUT = 4 << 20


# -- the corpus ------------------------------------------------------------------------------------


def load_corpus(targets) -> dict[str, list[tuple[str, bytes]]]:
    out = {}
    for t in targets:
        files = sorted((CORPUS / t).glob("*"))
        if t == "vdb":
            files += sorted(SHARED_VDB.glob("*.vdb"))
        files = [f for f in files if f.is_file() and f.stat().st_size <= MAX_INPUT]
        if not files:
            raise SystemExit(f"fuzz: no corpus for target {t!r} in {CORPUS / t}")
        out[t] = [(f.name, f.read_bytes()) for f in files]
    return out


# -- mutations -------------------------------------------------------------------------------------

_EDGE32 = [0, 1, 2, 7, 8, 255, 256, 511, 512, 4095, 4096, 0x7FFF, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF]
_EDGE64 = [0, 1, 0x7FFFFFFF, 0xFFFFFFFF, 1 << 32, 1 << 40, 0x7FFFFFFFFFFFFFFF, 0xFFFFFFFFFFFFFFFF]
_NUM = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_NUM_SUBST = [
    b"1e30",
    b"-1e30",
    b"1e308",
    b"1e999",
    b"nan",
    b"NaN",
    b"inf",
    b"-inf",
    b"-1",
    b"0",
    b"-0",
    b"4294967296",
    b"9223372036854775808",
    b"1e-320",
    b".",
    b"--1",
    b"1..2",
    b"",
    b"0x10",
    b"1e",
]


def _flip(d: bytearray, r: random.Random) -> str:
    for _ in range(r.randint(1, 8)):
        i = r.randrange(len(d))
        d[i] ^= 1 << r.randrange(8)
    return "flip"


def _randbytes(d: bytearray, r: random.Random) -> str:
    i = r.randrange(len(d))
    n = r.randint(1, 16)
    d[i : i + n] = bytes(r.randrange(256) for _ in range(n))
    return "bytes"


def _truncate(d: bytearray, r: random.Random) -> str:
    del d[r.randrange(len(d)) :]
    return "truncate"


def _delete(d: bytearray, r: random.Random) -> str:
    i = r.randrange(len(d))
    del d[i : i + r.choice([1, 4, 8, 16, 64, 512])]
    return "delete"


def _insert(d: bytearray, r: random.Random) -> str:
    i = r.randrange(len(d) + 1)
    n = r.choice([1, 4, 8, 64, 1024])
    d[i:i] = bytes(r.randrange(256) for _ in range(n)) if r.random() < 0.5 else bytes([r.randrange(256)]) * n
    return "insert"


def _duplicate(d: bytearray, r: random.Random) -> str:
    i = r.randrange(len(d))
    n = r.randint(1, min(4096, len(d) - i))
    j = r.randrange(len(d) + 1)
    d[j:j] = d[i : i + n]
    return "duplicate"


def _int_field(d: bytearray, r: random.Random) -> str:
    if len(d) < 8:
        return _flip(d, r)
    i = r.randrange(len(d) - 7)
    if r.random() < 0.6:
        v = r.choice(_EDGE32)
        if r.random() < 0.3:  # nudge the value already there
            v = (struct.unpack_from("<I", d, i)[0] + r.choice([-1, 1, -8, 8, 512])) & 0xFFFFFFFF
        struct.pack_into("<I", d, i, v)
        return "int32"
    struct.pack_into("<Q", d, i, r.choice(_EDGE64))
    return "int64"


def _splice(d: bytearray, r: random.Random, other: bytes) -> str:
    if not other:
        return _flip(d, r)
    i = r.randrange(len(d) + 1)
    j = r.randrange(len(other))
    d[i:] = other[j : j + r.randint(1, len(other) - j)]
    return "splice"


def _number(d: bytearray, r: random.Random) -> str:
    found = list(_NUM.finditer(bytes(d)))
    if not found:
        return _flip(d, r)
    for _ in range(r.randint(1, 3)):
        m = r.choice(found)
        d[m.start() : m.end()] = r.choice(_NUM_SUBST)
        found = list(_NUM.finditer(bytes(d)))
        if not found:
            break
    return "number"


def _text_chunk(d: bytearray, r: random.Random) -> str:
    """Duplicate or drop a line / element / array item: structure-level text mutations."""
    text = bytes(d)
    cuts = [m.start() for m in re.finditer(rb"[<\n\[{,]", text)] or [0]
    a = r.choice(cuts)
    b = r.choice(cuts)
    a, b = min(a, b), max(a, b)
    if r.random() < 0.5:
        d[a:b] = b""
    else:
        d[a:a] = text[a:b] * r.randint(1, 50)
    return "chunk"


_BINARY = [_flip, _randbytes, _truncate, _delete, _insert, _duplicate, _int_field, _int_field, _int_field]
_TEXT = [_flip, _truncate, _delete, _insert, _number, _number, _number, _text_chunk, _text_chunk]


def _npz_arrays(data: bytes, r: random.Random) -> bytes | None:
    """A structured .npz mutation: reshape, retype, poison or drop one array."""
    import io

    import numpy as np

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = dict(z)
    except Exception:
        return None
    if not arrays:
        return None
    k = r.choice(sorted(arrays))
    a = arrays[k]
    op = r.randrange(6)
    if op == 0:
        del arrays[k]
    elif op == 1 and a.size:
        arrays[k] = a.reshape(-1)[: max(0, a.size - r.randint(1, a.size))]
    elif op == 2 and a.dtype.kind in "fc" and a.size:
        b = a.copy()
        b.reshape(-1)[r.randrange(b.size)] = r.choice([np.nan, np.inf, -np.inf, 1e300])
        arrays[k] = b
    elif op == 3:
        arrays[k] = np.array("text") if a.dtype.kind != "U" else np.arange(3)
    elif op == 4 and a.size:
        arrays[k] = np.repeat(a.reshape(-1), r.randint(2, 5))
    else:
        arrays[k] = a.astype(r.choice([np.int8, np.float16, np.int64, np.bool_])) if a.dtype.kind in "biuf" else a
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def mutate(target: str, seed_data: bytes, corpus: list[tuple[str, bytes]], r: random.Random) -> tuple[bytes, str]:
    """One mutant of ``seed_data`` and a description of what was done."""
    if target == "npz" and r.random() < 0.5:
        m = _npz_arrays(seed_data, r)
        if m is not None:
            return m, "npz-array"
    d = bytearray(seed_data)
    ops = _TEXT if target in ("svg", "json") else _BINARY
    done = []
    for _ in range(r.choice([1, 1, 1, 2, 3, 5])):
        if not d:
            d = bytearray(seed_data)
        if r.random() < 0.08:
            done.append(_splice(d, r, r.choice(corpus)[1]))
        else:
            done.append(r.choice(ops)(d, r))
    return bytes(d[:MAX_INPUT]), "+".join(done)


# -- running one input in a capped child process ----------------------------------------------------


def _status_kib(key: str) -> int:
    """A size from /proc/self/status, e.g. ``VmRSS`` or ``VmSize``, in KiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


class Runner:
    """Forks one child per input from this (warmed-up) process."""

    def __init__(self, *, timeout: float, as_headroom_mb: int, rss_cap_mb: int):
        self.timeout = timeout
        self.as_cap = (_status_kib("VmSize") << 10) + (as_headroom_mb << 20)
        self.rss_cap_kib = rss_cap_mb << 10

    def run(self, target: str, data: bytes) -> tuple[str, str, float, int]:
        """(outcome, detail, seconds, peak RSS growth KiB); :attr:`last_peak_kib` is the child's peak RSS.

        Outcomes: ``ok``, the name of a VdbflowError subclass, or a failure:
        ``exception:<Type>``, ``crash:<signal>``, ``hang``, ``rss``.  The child measures its
        own growth (``VmHWM`` at the end minus ``VmRSS`` at the start, both from /proc)."""
        rfd, wfd = os.pipe()
        base_rss = _status_kib("VmRSS")
        t0 = time.perf_counter()
        pid = os.fork()
        if pid == 0:  # the child: caps, run, report, exit without cleanup
            os.close(rfd)
            code = 3
            try:
                start = _status_kib("VmRSS")
                resource.setrlimit(resource.RLIMIT_AS, (self.as_cap, self.as_cap))
                cpu = int(self.timeout) + 1
                resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
                from vdbflow import VdbflowError

                try:
                    run(target, data)
                    msg, code = "ok\n", 0
                except VdbflowError as exc:
                    msg, code = f"{type(exc).__name__}\n{str(exc)[:300]}", 0
                except BaseException as exc:  # noqa: BLE001 - everything else is the finding
                    msg = f"exception:{type(exc).__name__}\n{''.join(traceback.format_exc())[-3000:]}"
                    code = 2
                hwm = _status_kib("VmHWM")
                msg = f"{max(0, hwm - start)} {hwm}\n" + msg
                os.write(wfd, msg.encode("utf-8", "replace"))
            finally:
                os._exit(code)
        os.close(wfd)
        deadline = t0 + self.timeout
        status = None
        while True:
            got, st, ru = os.wait4(pid, os.WNOHANG)
            if got:
                status = st
                break
            if time.perf_counter() > deadline:
                os.kill(pid, signal.SIGKILL)
                _, st, ru = os.wait4(pid, 0)
                status = None
                break
            time.sleep(0.002)
        dt = time.perf_counter() - t0
        with os.fdopen(rfd, "rb") as f:
            report = f.read().decode("utf-8", "replace")
        self.last_peak_kib = ru.ru_maxrss
        growth = max(0, ru.ru_maxrss - base_rss)
        sizes, _, rest = report.partition("\n")
        try:
            growth, self.last_peak_kib = (int(x) for x in sizes.split())
            report = rest
        except ValueError:  # the child died before reporting: keep what wait4 saw
            pass
        if status is None:
            return "hang", f"no answer in {self.timeout:g} s", dt, growth
        if os.WIFSIGNALED(status):
            sig = signal.Signals(os.WTERMSIG(status)).name
            return ("hang" if sig == "SIGXCPU" else f"crash:{sig}"), report, dt, growth
        outcome, _, detail = report.partition("\n")
        if not outcome:
            return f"crash:exit{os.WEXITSTATUS(status)}", report, dt, growth
        if growth > self.rss_cap_kib:
            return "rss", f"RSS grew by {growth >> 10} MiB (cap {self.rss_cap_kib >> 10} MiB); {outcome}", dt, growth
        return outcome, detail, dt, growth


def is_failure(outcome: str) -> bool:
    return outcome in ("hang", "rss") or outcome.startswith(("exception:", "crash:"))


def minimise(runner: Runner, target: str, data: bytes, outcome: str, budget: float = 60.0) -> bytes:
    """Remove chunks of ``data`` while it still fails with ``outcome`` (bounded by ``budget`` seconds)."""
    end = time.perf_counter() + budget
    chunk = max(1, len(data) // 2)
    while chunk >= 1 and time.perf_counter() < end:
        i, shrunk = 0, False
        while i < len(data) and time.perf_counter() < end:
            cand = data[:i] + data[i + chunk :]
            if cand and runner.run(target, cand)[0] == outcome:
                data, shrunk = cand, True
            else:
                i += chunk
        if not shrunk:
            chunk //= 2
    return data


# -- the campaign ----------------------------------------------------------------------------------


def campaign(args) -> dict:
    targets = args.targets.split(",")
    bad = [t for t in targets if t not in TARGETS]
    if bad:
        raise SystemExit(f"fuzz: unknown targets {bad}; known: {sorted(TARGETS)}")
    os.environ.setdefault("VDBFLOW_MEMORY_CAP", f"{args.memory_cap_mb}M")
    corpus = load_corpus(targets)
    warm_up()
    for t in targets:  # compile kernels in the server, so children do not each compile them
        for _name, data in corpus[t]:
            try:
                run(t, data)
            except Exception:  # noqa: BLE001 - corpus files may be refused; only warming up
                pass
    runner = Runner(timeout=args.timeout, as_headroom_mb=args.as_headroom_mb, rss_cap_mb=args.rss_cap_mb)
    r = random.Random(args.seed)
    outcomes: dict[str, dict[str, int]] = {t: {} for t in targets}
    failures = []
    slowest = (0.0, "", "")
    peak = peak_abs = 0
    n = 0
    t_end = time.monotonic() + args.seconds
    while time.monotonic() < t_end and (args.max_inputs is None or n < args.max_inputs):
        t = targets[n % len(targets)]
        name, seed_data = r.choice(corpus[t])
        data, how = mutate(t, seed_data, corpus[t], r)
        outcome, detail, dt, growth = runner.run(t, data)
        n += 1
        outcomes[t][outcome] = outcomes[t].get(outcome, 0) + 1
        peak = max(peak, growth)
        peak_abs = max(peak_abs, runner.last_peak_kib)
        if dt > slowest[0]:
            slowest = (dt, f"{t}: {how} of {name} ({len(data)} bytes)", outcome)
        if is_failure(outcome):
            small = minimise(runner, t, data, outcome, budget=args.minimise_seconds)
            digest = hashlib.sha1(small).hexdigest()[:10]
            record = {
                "target": t,
                "outcome": outcome,
                "from": name,
                "mutation": how,
                "bytes": len(small),
                "detail": detail.strip()[-2000:],
                "file": f"{t}-{digest}{TARGETS[t]}",
            }
            failures.append(record)
            print(f"FAIL {outcome} {record['file']}: {how} of {name}\n{detail.strip()[-600:]}", file=sys.stderr)
            if args.save:
                REPRODUCERS.mkdir(exist_ok=True)
                (REPRODUCERS / record["file"]).write_bytes(small)
                (REPRODUCERS / (record["file"] + ".txt")).write_text(json.dumps(record, indent=1) + "\n")
    total: dict[str, int] = {}
    for per in outcomes.values():
        for k, v in per.items():
            total[k] = total.get(k, 0) + v
    return {
        "seed": args.seed,
        "seconds": args.seconds,
        "inputs": n,
        "targets": targets,
        "corpus": {t: len(c) for t, c in corpus.items()},
        "outcomes": dict(sorted(total.items())),
        "outcomes_by_target": outcomes,
        "failures": len(failures),
        "failure_records": failures,
        "peak_rss_mib": round(peak_abs / 1024, 1),
        "peak_rss_growth_mib": round(peak / 1024, 1),
        "slowest": {"seconds": round(slowest[0], 3), "input": slowest[1], "outcome": slowest[2]},
        "caps": {
            "timeout_s": args.timeout,
            "address_space_bytes": runner.as_cap,
            "rss_growth_mib": args.rss_cap_mb,
            "VDBFLOW_MEMORY_CAP": os.environ["VDBFLOW_MEMORY_CAP"],
        },
    }


def format_summary(s: dict) -> str:
    lines = [
        f"fuzz: {s['inputs']} inputs in {s['seconds']:g} s (seed {s['seed']}), targets {', '.join(s['targets'])}",
        f"  failures: {s['failures']}",
    ]
    for k, v in s["outcomes"].items():
        lines.append(f"  {v:8d}  {k}")
    lines.append(
        f"  peak RSS of one input's process: {s['peak_rss_mib']} MiB "
        f"(at most {s['peak_rss_growth_mib']} MiB over the fork server's)"
    )
    sl = s["slowest"]
    lines.append(f"  slowest input: {sl['seconds']} s, {sl['input']} -> {sl['outcome']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="run this long (default 60)")
    ap.add_argument("--seed", type=int, default=14, help="schedule seed (default 14)")
    ap.add_argument("--targets", default=",".join(TARGETS), help=f"comma-separated, of {sorted(TARGETS)}")
    ap.add_argument("--max-inputs", type=int, help="stop after this many inputs")
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds per input before it counts as a hang")
    ap.add_argument(
        "--as-headroom-mb",
        type=int,
        default=1024,
        help="address space a child may add to the server's (RLIMIT_AS; default 1024)",
    )
    ap.add_argument("--rss-cap-mb", type=int, default=512, help="RSS growth per input that is a failure")
    ap.add_argument("--memory-cap-mb", type=int, default=256, help="VDBFLOW_MEMORY_CAP in the children")
    ap.add_argument("--minimise-seconds", type=float, default=60.0, help="time to shrink each failure")
    ap.add_argument("--save", action="store_true", help="save failures to tests/fuzz/reproducers/")
    ap.add_argument("--summary", metavar="JSON", help="also write the summary here")
    args = ap.parse_args(argv)
    s = campaign(args)
    print(format_summary(s))
    if args.summary:
        Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
        Path(args.summary).write_text(json.dumps(s, indent=1) + "\n")
    return 1 if s["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())

"""The artist's loop, as an artist waits for it: a changed drawing advected again, cold and in ``--watch``.

    .venv/bin/python benchmarks/bench_iterate.py [--work DIR] [--rounds 2] [--part all|watch|store]
    (a few minutes)
    .venv/bin/python benchmarks/bench_iterate.py --case demo [--work DIR] [--demo DIR]
    (the demo's cache: made once in --work by ``vdbflow demo``, half an hour; a few minutes after)

On the wasp of docs/drawing.md (``import-gltf --camera side``, ``plate`` at frame 8, ``export`` at
voxel 0.1, 13 frames, 2 substeps; made once in ``--work``), with a contrail drawn along the left wing
tip: ``vdbflow advect ... --window on`` as a new process (start-up included), ``--rounds`` times; then
one ``vdbflow advect ... --watch`` process in which the drawing is changed and saved ``--rounds``
times, each re-run's wall time as the process prints it (advect *and* the PNG frames' render).
Checks that a re-run's result (every array of its ``.npz``: trajectories, curves, strokes, trails) is
bit for bit that of a cold run of the same drawing, and prints the load average (absolute times on a shared machine are the load's too).

A ``--watch`` process keeps the fields each substep is sampled in (read, made frame-relative, merged
into the history window; where it is merged at the points' leaves, those leaves: ``field.atlasmemo``)
between its runs (``advect_sequence(fields_memo=)``): a re-run merges only what no earlier run reached.

The second-process case (issue 22, part 2): the cold runs above use ``--no-window-cache
--no-camera-cache``; then a
first ``vdbflow advect`` process (the stores emptied) merges the fields and stores them in
``cache/.vdbflow-windows/`` (and the stage's camera, with its frame's states, in
``cache/.vdbflow-cameras/``), and ``--rounds``
new processes with a changed drawing reuse them, start-up included.  Their result is checked bit for
bit against a ``--no-window-cache`` run of the same drawing.  Printed beside them: each process's CPU
seconds (user + system, what a loaded machine changes least), the goal (a second process <= 2 s wall
and <= 10 % of the first) met or not, and two floors no store can save: a new process that only
starts up and exits (``--version``, with ``import vdbflow.cli``), and one that imports numpy and
numba and loads one cached kernel (numba's own set-up, which every advection pays).

``--case demo`` (issue 22, part 2, on the demo's cache: the flap shot's 1560 substeps at voxel 0.5,
made once by ``vdbflow demo --out WORK/demo``, or taken from ``--demo DIR``, a demo's output folder),
with the demo's key frame and its advect settings (``--window max_age=240 --window-from -11 --inset 2``,
the camera's frame): a cold ``--no-window-cache --no-camera-cache`` process (the window merged whole
from the files, the camera read and its frame's states computed), then, the stores emptied, a first
process (it builds the cache's history index, ``cache/.vdbflow-history/``, samples the window lazily
and keeps the camera frame's states) with a changed drawing, then a second
process with the key frame drawing again: its wall and CPU seconds against the first's, the load,
and whether its result is the cold run's bit for bit; then a third process with every stroke moved
``FAR_PX`` (30 px: past the stored atlases' one-voxel margin, so most intervals are merged again and
stored), printed with its ratio to a process of the same drawing with the history index but no atlas
store (the lazy window as before the store: the cost of storing what a far-moved drawing merged), and
the two results compared bit for bit.  ``--case demo --part watch``: one ``--watch``
process on it instead, its drawing saved ``--rounds`` times (rounded up to even: the moved drawing and
the key frame's by turns), each run's wall time (advect and the PNG render) and the process's peak
RSS, and the last re-run against the cold process of the key frame's drawing, bit for bit.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parents[1]
CLIP = "WaspArmature|Wasp_Flying"
KEY_FRAME = 8.0
STYLE = "fill:none;stroke:#ffffff;stroke-width:{w};stroke-opacity:0.9"


def _env() -> dict:
    """The children's environment: this checkout first, and Python's bytecode cache on, as an installed
    vdbflow has it (with PYTHONDONTWRITEBYTECODE set, every new process compiled vdbflow's ~50 modules
    from source: 0.25 s of CPU, a sixth of a second process)."""
    env = dict(os.environ, PYTHONPATH=str(HERE))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def _vdbflow(*args, cwd, check=True, **kw):
    return subprocess.run([sys.executable, "-m", "vdbflow.cli", *args], cwd=cwd, env=_env(), check=check, **kw)


def _timed(fn):
    """``(fn(), wall seconds, CPU seconds of the processes it ran)``."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    out = fn()
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return out, wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


#: numba's own set-up, as every advection pays it: numpy, numba, one cached kernel loaded
_NUMBA_FLOOR = "import numpy as np; from vdbflow.field._kernels import first_non_finite; first_non_finite(np.zeros(3))"


def _setup(work: pathlib.Path) -> None:
    if (work / "cache" / "motion.json").is_file():
        return
    glb = HERE / "data" / "wasp" / "Wasp.glb"
    _vdbflow("import-gltf", str(glb), "--out", "wasp.usdc", "--clip", CLIP, "--frames", "1:13", "--substeps", "2",
             "--repair-weights", "--camera", "side", cwd=work)  # fmt: skip
    _vdbflow("export", "wasp.usdc", "--out", "cache", "--voxel-size", "0.1", "--substeps", "2", "--quiet", cwd=work)


def _tip_path_px(work: pathlib.Path) -> np.ndarray:
    sys.path.insert(0, str(HERE))
    from vdbflow.adapters.gltf import GltfScene
    from vdbflow.adapters.usd.camera import read_usd_camera

    cam = read_usd_camera(work / "wasp.usdc", "/camera").at(KEY_FRAME / 24.0)
    scene = GltfScene(HERE / "data" / "wasp" / "Wasp.glb", repair_weights=True)
    scene.use_clip(CLIP)
    path = np.stack([scene.node_position("Wing.L_end", (f - 1) / 24.0) for f in np.linspace(8, 6, 7)])
    return cam.world_to_pixel(path, 960, 540)[0]


def _draw(work: pathlib.Path, px: np.ndarray, shift: float) -> None:
    """A fresh template with the contrail drawn ``shift`` pixels to the right (a changed drawing)."""
    from vdbflow.app.plate import draw_in_template

    _vdbflow("plate", "wasp.usdc", "--camera", "/camera", "--frame", f"{KEY_FRAME:g}", "--out", "key",
             cwd=work, capture_output=True)  # fmt: skip
    draw_in_template(work / "key" / "key.svg", [("contrail", px + (shift, 0), STYLE.format(w=3))])


ADVECT = ["advect", "cache", "--keyframe", "key/key.svg", "--depth", "key/depth.exr", "--stage", "wasp.usdc"]
ADVECT += ["--camera", "/camera", "--window", "on", "--progress", "none"]
#: a cold process: neither the window's fields nor the camera kept in the cache
COLD = ("--no-window-cache", "--no-camera-cache")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=pathlib.Path, help="folder kept for the next run (default: a temporary one)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument(
        "--part",
        choices=("all", "watch", "store"),
        default="all",
        help="the --watch loop, the second process (the stored fields), or both (default)",
    )
    ap.add_argument("--case", choices=("wasp", "demo"), default="wasp", help="the wasp (default) or the demo's cache")
    ap.add_argument("--demo", type=pathlib.Path, help="--case demo: a demo's output folder to take the cache from")
    a = ap.parse_args()
    if a.case == "demo":
        if a.work is None:
            raise SystemExit("--case demo needs --work DIR (the demo's cache is made there once)")
        _demo_case(a)
        return
    if a.work is None:
        with tempfile.TemporaryDirectory(prefix="bench_iterate.") as td:
            a.work = pathlib.Path(td)
            _bench(a)
    else:
        _bench(a)


def _bench(a) -> None:
    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    _setup(work)
    px = _tip_path_px(work)
    _draw(work, px, 0.0)
    _vdbflow(*ADVECT, "--out", "warm.npz", cwd=work, capture_output=True)  # numba's cache warm
    cold = []
    for r in range(a.rounds):
        _draw(work, px, 2.0 * (r + 1))
        _, wall, cpu = _timed(
            lambda r=r: _vdbflow(*ADVECT, *COLD, "--out", f"cold{r}.npz", cwd=work, capture_output=True)
        )
        cold.append(wall)
        print(f"cold process {r + 1}: {wall:.2f} s, CPU {cpu:.2f} s (start-up, advect, result)")
    if a.part in ("all", "store"):
        _second_process(a, work, px, cold)
    if a.part == "store":
        return
    _draw(work, px, 0.0)  # each save moves it 2 px: the last re-run draws the last cold run's drawing
    env = _env()
    cmd = [sys.executable, "-m", "vdbflow.cli", *ADVECT, "--out", "watch.npz", "--watch"]
    cmd += ["--watch-runs", str(a.rounds + 1)]
    proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=subprocess.PIPE, text=True)
    runs, advects, renders, saves, printed = [], [], [], [], []
    saved = None
    for line in proc.stdout:
        m = re.match(r"\[run (\d+)\] ([\d.]+) s(?: \(([\d.]+) s after the save\))?", line)
        if not m:
            continue
        if "error:" in line:
            raise SystemExit(f"a --watch run failed: {line.strip()}")
        if saved is not None:  # from the save (the file written) to the line (the frames written before it)
            saves.append(time.perf_counter() - saved)
            printed.append(float(m.group(3) or "nan"))
        runs.append(float(m.group(2)))
        advects.append(float(re.search(r"\(advect ([\d.]+) s", line).group(1)))
        renders.append(float(re.search(r"render ([\d.]+) s\)", line).group(1)))
        n = int(m.group(1))
        if n <= a.rounds:
            time.sleep(0.5)
            key = work / "key" / "key.svg"
            text = key.read_text()
            # the same layer, the contrail moved 2 px further (Inkscape saves in place)
            new = re.sub(r'd="M ([^"]*)"', lambda mm: 'd="M ' + _moved(mm.group(1), 2.0) + '"', text, count=1)
            key.write_text(new)
            saved = time.perf_counter()
    proc.wait(timeout=300)
    for i, (t, ta, tr) in enumerate(zip(runs, advects, renders)):
        after = (
            ""
            if i == 0
            else f"; {saves[i - 1]:.2f} s from the save to the frames ({printed[i - 1]:.2f} s by its own count)"
        )
        print(f"watch run {i + 1}: {t:.2f} s: advect {ta:.2f} s, the PNG frames' render {tr:.2f} s{after}")
    from vdbflow.io.result import load_result

    watched = load_result(work / "watch.npz")
    same = _same_result(work / "watch.npz", work / f"cold{a.rounds - 1}.npz")
    print(f"the last re-run's result (every saved array) equals the cold run's of the same drawing bit for bit: {same}")
    print(f"its PNG frames' pixels equal render_frames' at libpng's default level: {_same_frames(work, watched)}")
    print(
        f"median cold process {np.median(cold):.2f} s; median watch re-run {np.median(runs[1:]):.2f} s "
        f"({np.median(saves):.2f} s from the save to the frames, max {max(saves):.2f} s), "
        f"its advect {np.median(advects[1:]):.2f} s ({np.median(advects[1:]) / np.median(cold):.0%} of a cold process), "
        f"its render {np.median(renders[1:]):.2f} s"
    )
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


def _second_process(a, work: pathlib.Path, px: np.ndarray, cold: list) -> None:
    """A first process that stores the merged fields, then new processes with a changed drawing."""
    for d in (".vdbflow-windows", ".vdbflow-cameras", ".vdbflow-history"):
        shutil.rmtree(work / "cache" / d, ignore_errors=True)
    _draw(work, px, 1.0)
    out, first, first_cpu = _timed(
        lambda: _vdbflow(*ADVECT, "--out", "first.npz", cwd=work, capture_output=True, text=True)
    )
    print(
        f"first process (merges and stores the fields, or builds the history index): {first:.2f} s, CPU {first_cpu:.2f} s; {out.stdout.strip().splitlines()[-1]}"
    )
    _store_size_and_read(work)
    seconds, cpus, same = [], [], True
    for r in range(a.rounds):
        _draw(work, px, 2.0 * (r + 1))  # the drawing of cold run r
        out, wall, cpu = _timed(
            lambda r=r: _vdbflow(*ADVECT, "--out", f"second{r}.npz", cwd=work, capture_output=True, text=True)
        )
        seconds.append(wall)
        cpus.append(cpu)
        print(
            f"second process {r + 1} (a changed drawing): {wall:.2f} s, CPU {cpu:.2f} s; {out.stdout.strip().splitlines()[-1]}"
        )
        same = _same_result(work / f"second{r}.npz", work / f"cold{r}.npz") and same
    _, bare, bare_cpu = _timed(lambda: _vdbflow("--version", cwd=work, capture_output=True))
    env = _env()
    floor = [
        _timed(lambda: subprocess.run([sys.executable, "-c", _NUMBA_FLOOR], env=env, check=True))[1:] for _ in range(2)
    ]
    print(
        f"the second processes' results (every saved array) equal the --no-window-cache runs' of the same drawings: {same}"
    )
    med, ratio = float(np.median(seconds)), float(np.median(seconds)) / first
    print(
        f"median second process {med:.2f} s (CPU {np.median(cpus):.2f} s) = {ratio:.0%} of the first "
        f"({first:.2f} s, CPU {first_cpu:.2f} s) and {med / np.median(cold):.0%} of a --no-window-cache process; "
        f"a bare start-up (vdbflow --version) {bare:.2f} s (CPU {bare_cpu:.2f} s); numpy + numba + one cached kernel "
        f"{floor[-1][0]:.2f} s (CPU {floor[-1][1]:.2f} s); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(
        f"goal (issue 22.2): a second process <= 2 s wall: {'met' if med <= 2.0 else 'not met'} ({med:.2f} s); "
        f"<= 10 % of the first: {'met' if ratio <= 0.10 else 'not met'} ({ratio:.0%}); "
        f"bit for bit: {'met' if same else 'NOT MET'}"
    )


def _demo_case(a) -> None:
    """The demo's cache: cold, first and second processes (see the module docstring)."""
    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    src = (a.demo or work / "demo").resolve()
    if not (src / "cache" / "motion.json").is_file():
        print(f"making the demo's cache in {src} (once; the whole demo runs)", flush=True)
        _vdbflow("demo", "--out", str(src), "--quiet", cwd=work)
    cache = work / "cache"
    if not (cache / "motion.json").is_file():  # the demo's files, linked (read only), the stores beside them
        cache.mkdir(exist_ok=True)
        shutil.copytree(src / "cache" / "vel", cache / "vel", copy_function=os.link, dirs_exist_ok=True)
        for f in ("motion.json", "motion.usda"):
            shutil.copy2(src / "cache" / f, cache / f)
    stage = src / "scene" / "bird.usdc"
    key = HERE / "vdbflow" / "data" / "bird_contrails_flap.svg"
    moved = work / "key_moved.svg"
    moved.write_text(re.sub(r'd="M ([0-9.]+),', lambda m: f'd="M {float(m.group(1)) + 1.5:.1f},', key.read_text()))
    cmd = ["advect", "cache", "--stage", str(stage), "--camera", "/camera", "--window", "max_age=240"]
    cmd += ["--window-from", "-11", "--frames", "1:144", "--inset", "2", "--progress", "none"]

    def run(keyfile, out, *extra):
        return _timed(lambda: _vdbflow(*cmd, "--keyframe", str(keyfile), "--out", out, *extra, cwd=work,
                                       capture_output=True, text=True))  # fmt: skip

    if a.part == "watch":
        _demo_watch(a, work, cmd, key, moved)
        return
    _, cold, cold_cpu = run(key, "cold.npz", "--no-window-cache", "--no-camera-cache")
    print(
        f"cold process (--no-window-cache --no-camera-cache: the window merged whole from the files): {cold:.1f} s, "
        f"CPU {cold_cpu:.1f} s"
    )
    for d in (".vdbflow-windows", ".vdbflow-history", ".vdbflow-cameras"):
        shutil.rmtree(cache / d, ignore_errors=True)
    out, first, first_cpu = run(moved, "first.npz")
    print(f"first process (a changed drawing; builds the history index): {first:.1f} s, CPU {first_cpu:.1f} s; "
          f"{out.stdout.strip().splitlines()[-1]}")  # fmt: skip
    out, second, second_cpu = run(key, "second.npz")
    same = _same_result(work / "second.npz", work / "cold.npz")
    size = sum(f.stat().st_size for f in (cache / ".vdbflow-history").rglob("*") if f.is_file())
    print(f"second process (the key frame's drawing again): {second:.1f} s, CPU {second_cpu:.1f} s; "
          f"{out.stdout.strip().splitlines()[-1]}")  # fmt: skip
    print(
        f"the history index: {size / 1e6:.0f} MB; the second process's result equals the cold run's bit for bit: {same}"
    )
    ratio = second / first
    print(
        f"goal (issue 22.2): a second process <= 2 s wall: {'met' if second <= 2.0 else 'not met'} ({second:.1f} s); "
        f"<= 10 % of the first: {'met' if ratio <= 0.10 else 'not met'} ({ratio:.0%}; CPU {second_cpu / first_cpu:.0%}); "
        f"{second / cold:.0%} of the cold process; bit for bit: {'met' if same else 'NOT MET'}; "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    # a third process: every stroke moved FAR_PX, past the stored atlases' margin (most intervals merged
    # again and stored), against the same drawing without the store (the same history index)
    far = work / "key_far.svg"
    far.write_text(_shifted(key.read_text(), FAR_PX))
    out, third, third_cpu = run(far, "third.npz")
    line = out.stdout.strip().splitlines()[-1]
    _, bare, bare_cpu = _timed(
        lambda: subprocess.run(
            [sys.executable, "-c", _NO_ATLASES, *cmd, "--keyframe", str(far), "--out", "third_nostore.npz"],
            cwd=work,
            env=_env(),
            check=True,
            capture_output=True,
        )  # fmt: skip
    )
    same = _same_result(work / "third.npz", work / "third_nostore.npz")
    print(
        f"third process (every stroke moved {FAR_PX:g} px: past the margin): {third:.2f} s, CPU {third_cpu:.2f} s "
        f"= {third / bare:.0%} of the same drawing's process without the atlas store ({bare:.2f} s, CPU "
        f"{bare_cpu:.2f} s; CPU {third_cpu / bare_cpu:.0%}); bit for bit: {same}; {line}; "
        f"load average {os.getloadavg()[0]:.1f}"
    )


#: how far the third process's drawing moves (px): past the stored atlases' margin
FAR_PX = 30.0
#: ``vdbflow`` with the history index but no atlas store: the lazy window as before the store, the peer
#: of a process that stores what it merged
_NO_ATLASES = (
    "import sys; from vdbflow.field import windowstore as w; w.WindowStore.atlases = lambda self, seq, **kw: None; "
    "from vdbflow.cli import main; sys.exit(main(sys.argv[1:]))"
)


def _shifted(svg: str, dx: float) -> str:
    """``svg`` with every path's points moved ``dx`` pixels to the right (the demo's paths are absolute
    ``M``/``C`` commands of ``x,y`` pairs)."""

    def path(m):
        return re.sub(r"(-?[0-9.]+),", lambda p: f"{float(p.group(1)) + dx:.1f},", m.group(0))

    return re.sub(r'\bd="[^"]*"', path, svg)


def _demo_watch(a, work: pathlib.Path, cmd: list, key: pathlib.Path, moved: pathlib.Path) -> None:
    """``--case demo --part watch``: one ``--watch`` process on the demo's cache, its drawing saved
    ``--rounds`` times (the key frame's and the moved one by turns, the last the key frame's): each run's
    wall time (advect and render), the process's peak RSS after each, and the last result against a cold
    ``--no-window-cache`` process of the key frame's drawing (``cold.npz``, run first when not there)."""
    from vdbflow.io.result import load_result

    if not (work / "cold.npz").is_file():
        _, cold, cold_cpu = _timed(
            lambda: _vdbflow(
                *cmd,
                "--keyframe",
                str(key),
                "--out",
                "cold.npz",
                "--no-window-cache",
                "--no-camera-cache",
                cwd=work,
                capture_output=True,
                text=True,
            )  # fmt: skip
        )
        print(f"cold process (--no-window-cache): {cold:.1f} s, CPU {cold_cpu:.1f} s", flush=True)
    rounds = a.rounds + (a.rounds % 2)  # an even number of saves: the last one draws the key frame again
    drawn = work / "key_watch.svg"
    drawn.write_text(key.read_text())
    full = [sys.executable, "-m", "vdbflow.cli", *cmd, "--keyframe", str(drawn), "--out", "watch.npz", "--watch"]
    full += ["--watch-runs", str(rounds + 1)]
    t_start = time.perf_counter()
    proc = subprocess.Popen(full, cwd=work, env=_env(), stdout=subprocess.PIPE, text=True)
    rows = []
    for line in proc.stdout:
        m = re.match(r"\[run (\d+)\] ([\d.]+) s", line)
        if not m:
            continue
        if "error:" in line:
            proc.kill()
            raise SystemExit(f"a --watch run failed: {line.strip()}")
        with open(f"/proc/{proc.pid}/status") as f:
            hwm = int(re.search(r"VmHWM:\s+(\d+)", f.read()).group(1)) / 1e6
        ta = float(re.search(r"\(advect ([\d.]+) s", line).group(1))
        tr = float(re.search(r"render ([\d.]+) s\)", line).group(1))
        rows.append((float(m.group(2)), ta, tr, hwm))
        n = int(m.group(1))
        print(f"watch run {n}: {rows[-1][0]:.2f} s (advect {ta:.2f} s, render {tr:.2f} s), peak RSS {hwm:.2f} GB"
              + (f", {time.perf_counter() - t_start:.0f} s after the process started" if n == 1 else ""),
              flush=True)  # fmt: skip
        if n <= rounds:
            time.sleep(0.5)
            drawn.write_text((moved if n % 2 else key).read_text())  # a changed drawing, saved in place
    proc.wait(timeout=300)
    same = _same_result(work / "watch.npz", work / "cold.npz")
    re_runs = [r[0] for r in rows[1:]]
    renders = [r[2] for r in rows[1:]]
    print(
        f"the re-runs' PNG frames: median {np.median(renders):.2f} s (max {max(renders):.2f} s; their own target, <= 0.3 s of the re-run's "
        f"1 s: {'met' if max(renders) <= 0.3 else 'not met'}); the last one's pixels equal render_frames' at libpng's "
        f"default level: {_same_frames(work, load_result(work / 'watch.npz'))}"
    )
    print(
        f"median watch re-run {np.median(re_runs):.2f} s (max {max(re_runs):.2f} s; goal <= 1 s: "
        f"{'met' if max(re_runs) <= 1.0 else 'not met'}); the last re-run's result equals the cold run's bit for bit: "
        f"{same}; peak RSS {rows[-1][3]:.2f} GB; load average {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} cores"
    )


def _same_result(x: pathlib.Path, y: pathlib.Path) -> bool:
    """Whether two saved results are equal bit for bit: every array :func:`~vdbflow.io.result.save_result`
    wrote (the trajectories and ``inside``, the refit curves, the lifted strokes with their emission and
    resolved ``emission.trail``, ``emit_trail_seconds``, ``emit_notes``, the camera, the settings ...), the
    same names, dtypes, shapes and values (NaN equal to NaN); the members that differ are printed."""
    with np.load(x, allow_pickle=False) as zx, np.load(y, allow_pickle=False) as zy:
        differ = sorted(set(zx.files) ^ set(zy.files))
        for k in sorted(set(zx.files) & set(zy.files)):
            a, b = zx[k], zy[k]
            nan = a.dtype.kind in "fc" and b.dtype.kind in "fc"
            if a.dtype != b.dtype or not np.array_equal(a, b, equal_nan=nan):
                differ.append(k)
    if differ:
        print(f"{x.name} and {y.name} differ in {differ}")
    return not differ


def _same_frames(work: pathlib.Path, res) -> bool:
    """Whether the --watch frames (its fast PNG writer, ``vdbflow.io.png``) decode to the pixels of the
    same result's frames written by OpenImageIO at libpng's default level."""
    import imageio.v3 as iio

    from vdbflow.app.render import render_frames

    ref = render_frames(res, out_dir=work / "watch_ref", formats=["png"])["png"]
    return all(
        np.array_equal(iio.imread(p), iio.imread(work / "watch_frames" / os.path.basename(p))) for p in ref
    ) and len(ref) == len(list((work / "watch_frames").glob("*.png")))


def _store_size_and_read(work: pathlib.Path, rounds: int = 5) -> None:
    """The stores' bytes on disk beside the cache's, and the time to read every stored field back (its
    file read, its SHA-256 checked, its arrays decoded: what a second process does), best of ``rounds``."""
    import json

    from vdbflow.field.sequence import MotionSequence
    from vdbflow.field.windowstore import STORE_DIR, WindowStore, _Chain

    cache = work / "cache"
    root = cache / STORE_DIR
    if not root.is_dir():  # the window merged at the points' leaves: the cache's history index instead
        hist = cache / ".vdbflow-history"
        size = sum(f.stat().st_size for f in hist.rglob("*") if f.is_file())
        print(f"the history index: {size / 1e6:.1f} MB (the window store: none)")
        return
    size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    vdbs = sum(f.stat().st_size for f in cache.rglob("*.vdb"))
    tr = MotionSequence.open(cache).transform
    # the chains of whole merged fields (an atlas chain's folder holds segments, not an index)
    folders = [d for d in root.iterdir() if not d.name.startswith(".") and (d / "index.json").is_file()]
    times, n = [], 0
    for _ in range(rounds):
        t = time.perf_counter()
        n = 0
        for d in folders:
            chain = _Chain(WindowStore(cache), d.name, tr)
            for k in json.loads((d / "index.json").read_text())["entries"]:
                n += chain.get((None, int(k))) is not None
        times.append(time.perf_counter() - t)
    print(
        f"the stores: {size / 1e6:.1f} MB for {n} fields (the cache's .vdb files {vdbs / 1e6:.1f} MB); "
        f"reading them all back {min(times):.3f} s (best of {rounds}; median {np.median(times):.3f} s)"
    )


def _moved(d: str, dx: float) -> str:
    pts = [tuple(map(float, p.split(","))) for p in d.replace("L", " ").split()]
    return " L ".join(f"{x + dx:.3f},{y:.3f}" for x, y in pts)


if __name__ == "__main__":
    main()

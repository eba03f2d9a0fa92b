"""Issue 21's goals through the plain CLI, as a user with their own character runs it: plain keys, ``--emit auto``.

    .venv/bin/python benchmarks/bench_plain_cli.py [--shot flap|glide|banking|wasp|all] [--work DIR]

For each bird shot it writes the stage (:func:`vdbflow.app.scenes.write_bird_scene`, the demo's 144
frames with 12 frames of pre-roll, baked at 10 samples a frame, as a DCC bakes a character), a
**plain** key (the demo's key frame with every ``data-*`` attribute but the root's ``data-frame``
dropped: no ``data-emit``, no ``data-depth``), and then runs, as subprocesses of the installed
``vdbflow`` script, the commands issue 21 names for characters that are not in the repo::

    vdbflow export STAGE --out CACHE --voxel-size 0.5 --substeps 10
    vdbflow advect CACHE --keyframe KEY.svg --stage STAGE --camera /camera --window on --emit auto \\
        --out R.npz --window-from F          (F: the stage's first frame, as the key is later)

Each stroke of the result is measured with :mod:`vdbflow.app.metrics` against its emitter's true path
(the tip's vertex, :func:`vdbflow.app.scenes.emitter_paths`) over every frame of the result: the
symmetric trail distance (mean, and worst frame more than T from the key), both directed means, the
anchor's drift, frames with cusps against the emitter path's own, the arc length against the key's
and the key frame against the drawing, printed against :data:`vdbflow.app.metrics.GOALS` (the table
of ``bench_demo.py``).  Figures are % of the image width.  ``advect``'s own lines (which strokes
``--emit auto`` picked and why, the anchors' depth choice, each trail's duration) are printed too.

``--shot wasp`` runs the wasp the same way (not in the repo's bird scene: the Quaternius glTF):
``vdbflow import-gltf Wasp.glb --camera side --substeps 10``, a plain key at frame 13 with one path per
wing tip along its path over the two frames before (as the stage's camera sees it), the same export and
advect with ``--window-from 1``, measured against the tips' glTF nodes.

``--work DIR`` keeps the stage and the cache there and reuses them (the export resumes by itself), so a
second run only advects; times are wall seconds with the load average (the machine is shared).
The goals are reported, not enforced: exit status 0 unless a command fails.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_demo import print_goals  # noqa: E402

SHOTS = ("flap", "glide", "banking")
PREROLL = 12
VOXEL_SIZE = 0.5
SUBSTEPS = 10


def plain_key(src: pathlib.Path, dst: pathlib.Path) -> pathlib.Path:
    """``src`` with every ``data-*`` attribute dropped but the root's ``data-frame`` (as an artist's plain
    SVG paths)."""
    ET.register_namespace("", "http://www.w3.org/2000/svg")
    tree = ET.parse(src)
    for el in tree.getroot().iter():
        for k in [k for k in el.attrib if k.startswith("data-") and not (el is tree.getroot() and k == "data-frame")]:
            del el.attrib[k]
    tree.write(dst, encoding="unicode")
    return dst


def _run(args: list, what: str) -> tuple[str, float]:
    t = time.perf_counter()
    r = subprocess.run([str(a) for a in args], capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode:
        print(r.stdout[-4000:], r.stderr[-4000:], sep="\n")
        raise SystemExit(f"{what} failed (exit {r.returncode})")
    return r.stdout + r.stderr, wall


def _advect(advect: list, result: pathlib.Path, head: str, load0: float):
    """Run the ``vdbflow advect`` command ``advect``, print its time, itself and its lines on the emitted
    strokes (which ``--emit auto`` picked, the anchors' depths, the trails' durations); the result."""
    from vdbflow.io.result import load_result

    out, t_advect = _run(advect, "advect")
    print(
        f"{head}, advect {t_advect:.1f} s (load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after, "
        f"{os.cpu_count()} cores)"
    )
    print("  $ vdbflow " + " ".join(str(a) for a in advect[1:]))
    for line in out.splitlines():
        if re.search(r"emit|anchor|trail|depth", line):
            print(f"  | {line.strip()}")
    return load_result(result)


def run_shot(shot: str, work: pathlib.Path) -> dict:
    from vdbflow.app import scenes
    from vdbflow.app.demo import KEYFRAMES
    from vdbflow.app.metrics import result_metrics
    from vdbflow.draw.emit import TRAIL_RANGE
    from vdbflow.io.keyframes import read_keyframe

    exe = pathlib.Path(sys.executable).with_name("vdbflow")
    d = work / shot
    d.mkdir(parents=True, exist_ok=True)
    stage = d / "bird.usdc"
    first = scenes.FIRST_FRAME - PREROLL
    last = scenes.FIRST_FRAME + scenes.FRAMES - 1
    load0 = os.getloadavg()[0]
    t = time.perf_counter()
    if not stage.is_file():
        scenes.write_bird_scene(stage, frames=scenes.FRAMES, preroll=PREROLL, samples_per_frame=SUBSTEPS, shot=shot)
    t_stage = time.perf_counter() - t
    key = plain_key(KEYFRAMES[shot], d / "key.svg")
    kf = read_keyframe(key)
    assert all(s.emission is None and s.depth is None for s in kf.strokes), "the plain key has data-emit/-depth"
    cache, result = d / "cache", d / "result.npz"
    _, t_export = _run(
        [exe, "export", stage, "--out", cache, "--voxel-size", VOXEL_SIZE, "--substeps", SUBSTEPS, "--quiet"],
        "export",
    )
    advect = [exe, "advect", cache, "--keyframe", key, "--stage", stage, "--camera", scenes.CAMERA]
    advect += ["--window", "on", "--emit", "auto", "--out", result]
    if kf.frame is not None and kf.frame > first:
        advect += ["--window-from", first]
    res = _advect(advect, result, f"{shot}: stage {t_stage:.1f} s, export {t_export:.1f} s", load0)
    # the tips' true paths from the longest default trail before the first frame measured (the bird flew
    # before the stage's first frame too): the metrics' recent paths need T seconds of history
    back = TRAIL_RANGE[1] * scenes.FPS
    emitters = scenes.emitter_paths(first - back, last, shot, samples_per_frame=4)
    names = {s.name for s in res.strokes}
    drawing = {s.name: s.evaluate(s.sample_params(32)) for s in kf.strokes}
    m = result_metrics(res, emitters={k: v for k, v in emitters.items() if k in names}, drawing=drawing)
    return report(m, res)


def report(m, res) -> dict:
    """Print the goals table of metrics ``m`` (of result ``res``), then per stroke where its arc ratio is
    smallest and its worst trail distance more than T from the key, over all frames and over the frames
    at least T after the result's first (whose trails need what the emitter did before the cache began);
    T is each frame's own (a default duration follows the emitter)."""
    import numpy as np

    c = m.summary()
    print_goals(c)
    for j, n in enumerate(m.names):
        r, d = m.arc_ratio[:, j], m.trail_distance[:, j]
        tt = m.trail_seconds_t[:, j] if m.trail_seconds_t is not None else float(m.trail_seconds[j])
        if not np.isfinite(r).any():
            continue
        i = int(np.nanargmin(r))
        line = f"  {n:<16} arc minimum {r[i]:.2f}x at frame {m.frames[i]:g} (key {m.key_frame:g})"
        far = np.isfinite(d) & (np.abs(m.times - res.key_time) > tt + 1e-9)
        late = far & (m.times >= m.times[0] + tt - 1e-9)
        if far.any():
            k = int(np.flatnonzero(far)[np.argmax(d[far])])
            line += f"; worst > T from the key {100 * d[k]:.2f} % at frame {m.frames[k]:g}"
        if late.any():
            k = int(np.flatnonzero(late)[np.argmax(d[late])])
            line += f", {100 * d[k]:.2f} % at frame {m.frames[k]:g} from T after the first frame on"
            on = m.times >= m.times[0] + tt - 1e-9
            line += f" (arc {np.nanmin(r[on]):.2f}-{np.nanmax(r[on]):.2f}x there, trail mean {100 * np.nanmean(d[on]):.2f} %)"
        print(line)
    return c


WASP_KEY, WASP_FRAMES, WASP_VOXEL, WASP_TRAIL_FRAMES = 13, 37, 0.06, 2


def wasp_key(stage: pathlib.Path, dst: pathlib.Path, width: int = 960, height: int = 540) -> pathlib.Path:
    """A plain SVG key at frame 13 of the wasp's stage: one path per wing tip along the tip's path over the two
    frames before, as the stage's ``/camera`` sees it at the key (the wasp demo's contrails, without their
    ``data-depth`` and ``data-emit``), from the tip back."""
    import numpy as np

    from vdbflow.adapters.gltf import GltfScene
    from vdbflow.adapters.usd.camera import read_usd_camera
    from vdbflow.app.wasp import CLIP, FPS, TIPS, wasp_path

    g = GltfScene(wasp_path(), repair_weights=True)
    g.use_clip(CLIP)
    cam = read_usd_camera(stage, "/camera").at(WASP_KEY / FPS)
    frames = np.linspace(WASP_KEY, WASP_KEY - WASP_TRAIL_FRAMES, 9)
    paths = []
    for name, node in TIPS.items():
        xyz = np.stack([g.node_position(node, (f - 1) / FPS) for f in frames])
        px = cam.world_to_pixel(xyz, width, height)[0]
        d = "M " + " L ".join(f"{x:.2f},{y:.2f}" for x, y in px)
        paths.append(f'  <path id="{name}" d="{d}" fill="none" stroke="#ffb040" stroke-width="4"/>')
    dst.write_text(
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" data-frame="{WASP_KEY}">\n' + "\n".join(paths) + "\n</svg>\n"
    )
    return dst


def wasp_emitters() -> dict:
    """The wing tips' true paths (the glTF nodes), 10 samples a frame, on the cache's clock (frame f at f / fps)."""
    import numpy as np

    from vdbflow.adapters.gltf import GltfScene
    from vdbflow.app.wasp import CLIP, FPS, TIPS, wasp_path

    g = GltfScene(wasp_path(), repair_weights=True)
    g.use_clip(CLIP)
    frames = np.linspace(1, WASP_FRAMES, (WASP_FRAMES - 1) * 10 + 1)
    return {
        n: (frames / FPS, np.stack([g.node_position(node, (f - 1) / FPS) for f in frames])) for n, node in TIPS.items()
    }


def run_wasp(work: pathlib.Path) -> dict:
    """The wasp through the plain CLI: ``import-gltf --camera side``, then export and advect as for the bird."""
    from vdbflow.app.metrics import result_metrics
    from vdbflow.app.wasp import CLIP, wasp_path
    from vdbflow.io.keyframes import read_keyframe

    exe = pathlib.Path(sys.executable).with_name("vdbflow")
    d = work / "wasp"
    d.mkdir(parents=True, exist_ok=True)
    stage, cache, result = d / "wasp.usdc", d / "cache", d / "result.npz"
    load0 = os.getloadavg()[0]
    if not stage.is_file():
        _run(
            [exe, "import-gltf", wasp_path(), "--out", stage, "--clip", CLIP, "--frames", f"1:{WASP_FRAMES}"]
            + ["--substeps", SUBSTEPS, "--repair-weights", "--camera", "side"],
            "import-gltf",
        )
    key = wasp_key(stage, d / "key.svg")
    _, t_export = _run(
        [exe, "export", stage, "--out", cache, "--voxel-size", WASP_VOXEL, "--substeps", SUBSTEPS, "--quiet"], "export"
    )
    advect = [exe, "advect", cache, "--keyframe", key, "--stage", stage, "--camera", "/camera", "--window", "on"]
    advect += ["--emit", "auto", "--out", result, "--window-from", 1]
    res = _advect(advect, result, f"wasp: export {t_export:.1f} s", load0)
    kf = read_keyframe(key)
    drawing = {s.name: s.evaluate(s.sample_params(32)) for s in kf.strokes}
    return report(result_metrics(res, emitters=wasp_emitters(), drawing=drawing), res)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--shot", default="flap", choices=(*SHOTS, "wasp", "all"), help="default flap; all: the three and the wasp"
    )
    ap.add_argument("--work", type=pathlib.Path, help="keep the stages and caches here and reuse them")
    args = ap.parse_args(argv)
    shots = (*SHOTS, "wasp") if args.shot == "all" else (args.shot,)
    if args.work is not None:
        for s in shots:
            run_wasp(args.work) if s == "wasp" else run_shot(s, args.work)
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_plain_cli.") as td:
        for s in shots:
            run_wasp(pathlib.Path(td)) if s == "wasp" else run_shot(s, pathlib.Path(td))
    return 0


if __name__ == "__main__":
    sys.exit(main())

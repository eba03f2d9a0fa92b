"""Issue 21's goals through the plain CLI, as a user with their own character runs it: plain keys, ``--emit auto``.

    .venv/bin/python benchmarks/bench_plain_cli.py [--shot flap|glide|banking|wasp|all] [--work DIR] [--perturb]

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

``--perturb`` advects, instead of the plain key, a key of every drawn path varied as an artist's hand
varies it (:data:`VARIANTS`: the end 4 or 8 px short of the emitter or past it, the path 6 px to one
side, drawn from the air toward the emitter, its middle bowed toward the body, cut where it first comes
back onto the body on screen), a stroke across the body and an arc over it, and tabulates what ``--emit
auto`` picked against what it should and each emitted trail's distance to its emitter's true path.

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


#: ``--perturb``: how each drawn path of the plain key is varied (an artist's hand), and what ``auto``
#: should make of it: ends a few pixels short of the emitter or past it, off to one side, the path drawn
#: from the air toward the emitter, a middle that dips toward the body, and a trail cut where it crosses
#: the body on screen (both ends on the field)
VARIANTS = {
    "": "start",
    "short4": "start",
    "short8": "start",
    "past4": "start",
    "past8": "start",
    "side6": "start",
    "rev": "end",
    "revshort6": "end",
    "dip": "start",
    "tobody": "start",
}


def _polyline(px) -> str:
    import numpy as np

    px = np.asarray(px, dtype=np.float64)
    return "M " + " L ".join(f"{x:.2f},{y:.2f}" for x, y in px)


def _cut_front(px, length: float):
    """The polyline ``px`` (N, 2) without its first ``length`` pixels of arc."""
    import numpy as np

    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(px, axis=0), axis=1))])
    keep = s > length
    first = np.array([np.interp(length, s, px[:, 0]), np.interp(length, s, px[:, 1])])
    return np.vstack([first, px[keep]])


def footprint(cache: pathlib.Path, stage: pathlib.Path, key_frame: float, size=(960, 540)):
    """The character's footprint on screen at the key: (H, W) bool, a pixel any active voxel of the key's
    grid projects into (the field ``auto`` asks), dilated by one pixel."""
    import numpy as np
    from scipy import ndimage

    from vdbflow.adapters.usd.camera import read_usd_camera
    from vdbflow.app.advect import open_cache
    from vdbflow.io.vdb import read_grid

    seq = open_cache(cache)
    man = seq.manifest
    t_key = key_frame / man.fps
    grid = read_grid(man.nearest(t_key).path, man.grid)
    cam = read_usd_camera(stage, "/camera").at(t_key)
    w, h = size
    xyz = grid.transform.index_to_world(grid.coords().astype(np.float64))
    px = np.round(cam.world_to_pixel(xyz, w, h)[0]).astype(np.int64)
    ok = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    img = np.zeros((h, w), bool)
    img[px[ok, 1], px[ok, 0]] = True
    return ndimage.binary_dilation(ndimage.binary_closing(img, iterations=2), iterations=1)


def perturbed_key(key: pathlib.Path, dst: pathlib.Path, foot) -> tuple[pathlib.Path, dict]:
    """A plain key with every drawn path of ``key`` in each of :data:`VARIANTS` (id ``name~variant``), a
    stroke drawn wholly on the body (``on_body``, carried) and an arc over the body, its ends on it
    (``arc_over_body``, carried; a stroke wholly in the air has no depth in a plain key: the lift refuses it):
    ``(path, {id: (base name or None, the end auto should emit from or "carried")})``."""
    import numpy as np
    from scipy import ndimage

    from vdbflow.io.keyframes import read_keyframe

    kf = read_keyframe(key)
    h, w = foot.shape
    inside = ndimage.distance_transform_edt(foot)
    body_c = np.array(np.unravel_index(np.argmax(inside), foot.shape))[::-1].astype(float)
    paths, truth = [], {}
    for s in kf.strokes:
        px = s.evaluate(s.sample_params(32))
        px = px[np.r_[True, np.linalg.norm(np.diff(px, axis=0), axis=1) > 1e-6]]
        t0 = px[min(3, len(px) - 1)] - px[0]
        t0 /= np.linalg.norm(t0)
        n0 = np.array([-t0[1], t0[0]])
        for v, want in VARIANTS.items():
            q = px
            if v.startswith("short"):
                q = _cut_front(px, float(v[5:]))
            elif v.startswith("past"):
                q = np.vstack([px[0] - float(v[4:]) * t0, px])
            elif v == "side6":
                q = px + 6.0 * n0
            elif v == "rev":
                q = px[::-1]
            elif v == "revshort6":
                q = _cut_front(px, 6.0)[::-1]
            elif v == "dip":  # the middle third bowed a third of the way toward the body's centre
                f = np.linspace(0, 1, len(px))
                bump = np.clip(np.sin(np.pi * (f - 1 / 3) * 3), 0, None) * ((f > 1 / 3) & (f < 2 / 3))
                q = px + (body_c - px) * (bump / 3)[:, None]
            elif v == "tobody":  # cut where it first comes back onto the body on screen
                ij = np.clip(np.round(px).astype(int), 0, [w - 1, h - 1])
                on = foot[ij[:, 1], ij[:, 0]]
                off = np.flatnonzero(~on)
                back = np.flatnonzero(on[off[0] :]) + off[0] if len(off) else []
                if not len(back) or back[0] < 6:
                    continue
                q = px[: back[0] + 3]
            name = s.name if not v else f"{s.name}~{v}"
            paths.append((name, q, s))
            truth[name] = (s.name, want)
    width = kf.strokes[0]
    # a short stroke across the widest part of the body, and one in the air far from it
    r = float(inside.max())
    paths.append(("on_body", np.array([body_c - [0.7 * r, 0], body_c, body_c + [0.7 * r, 0]]), width))
    truth["on_body"] = (None, "carried")
    # an arc over the body's top, its ends on the body and its middle in the air (carried: no end's path)
    cols = np.flatnonzero(foot.any(axis=0))
    xs = cols[np.linspace(0, len(cols) - 1, 9).astype(int)][2:-2]
    top = np.array([[x, np.flatnonzero(foot[:, x])[0] + 2.0] for x in xs], dtype=np.float64)
    top[1:-1, 1] -= 60 * np.sin(np.linspace(0, np.pi, len(top)))[1:-1]
    paths.append(("arc_over_body", top, width))
    truth["arc_over_body"] = (None, "carried")
    body = "\n".join(
        f'  <path id="{n}" d="{_polyline(q)}" fill="none" stroke="#ffffff" stroke-width="{s.style.width:g}"/>'
        for n, q, s in paths
    )
    dst.write_text(
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{kf.width:g}" height="{kf.height:g}" '
        f'viewBox="0 0 {kf.width:g} {kf.height:g}" data-frame="{kf.frame:g}">\n{body}\n</svg>\n'
    )
    return dst, truth


def run_shot(shot: str, work: pathlib.Path, *, perturb: bool = False) -> dict:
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
    cache, result = d / "cache", d / ("result_perturbed.npz" if perturb else "result.npz")
    _, t_export = _run(
        [exe, "export", stage, "--out", cache, "--voxel-size", VOXEL_SIZE, "--substeps", SUBSTEPS, "--quiet"],
        "export",
    )
    truth = None
    if perturb:
        key, truth = perturbed_key(key, d / "key_perturbed.svg", footprint(cache, stage, kf.frame))
        kf = read_keyframe(key)
    advect = [exe, "advect", cache, "--keyframe", key, "--stage", stage, "--camera", scenes.CAMERA]
    advect += ["--window", "on", "--emit", "auto", "--out", result]
    if kf.frame is not None and kf.frame > first:
        advect += ["--window-from", first]
    res = _advect(advect, result, f"{shot}: stage {t_stage:.1f} s, export {t_export:.1f} s", load0)
    # the tips' true paths from the longest default trail before the first frame measured (the bird flew
    # before the stage's first frame too): the metrics' recent paths need T seconds of history
    back = TRAIL_RANGE[1] * scenes.FPS
    emitters = scenes.emitter_paths(first - back, last, shot, samples_per_frame=4)
    drawing = {s.name: s.evaluate(s.sample_params(32)) for s in kf.strokes}
    if truth is not None:
        return perturb_report(res, emitters, truth, drawing)
    names = {s.name for s in res.strokes}
    m = result_metrics(res, emitters={k: v for k, v in emitters.items() if k in names}, drawing=drawing)
    return report(m, res)


def perturb_report(res, emitters: dict, truth: dict, drawing: dict) -> dict:
    """Print, per stroke of a perturbed key (:func:`perturbed_key`), what ``auto`` should pick, what it picked,
    and for an emitted stroke its trail distance to its emitter's true path (mean over the clip, worst frame
    from ``T`` after the first on, % of the width) and its verdicts; ``{stroke: (want, got, mean %)}``."""
    import numpy as np

    from vdbflow.app.metrics import result_metrics

    em = {n: emitters[b] for n, (b, _) in truth.items() if b is not None and b in emitters}
    m = result_metrics(res, emitters=em, drawing=drawing)
    print(f"  {'stroke':<28} {'want':<8} {'got':<8} {'mean %':>7} {'late max %':>10}  reason")
    out = {}
    for j, s in enumerate(res.strokes):
        want = truth.get(s.name, (None, "?"))[1]
        got = s.emission.end if s.emission is not None else "carried"
        d = m.trail_distance[:, j]
        tt = m.trail_seconds_t[:, j] if m.trail_seconds_t is not None else float(m.trail_seconds[j])
        late = np.isfinite(d) & (m.times >= m.times[0] + tt - 1e-9) & (np.abs(m.times - res.key_time) > tt + 1e-9)
        mean = 100 * float(np.nanmean(d)) if np.isfinite(d).any() else float("nan")
        worst = 100 * float(d[late].max()) if late.any() else float("nan")
        why = res.emit_notes[j].split(";")[0] if res.emit_notes else ""
        flag = "" if got == want else "  <-- WRONG"
        print(f"  {s.name:<28} {want:<8} {got:<8} {mean:7.2f} {worst:10.2f}  {why[:150]}{flag}")
        out[s.name] = (want, got, mean)
    ok = sum(w == g for w, g, _ in out.values())
    print(f"  auto picked as wanted: {ok} of {len(out)}")
    return out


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


def run_wasp(work: pathlib.Path, *, perturb: bool = False) -> dict:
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
    truth = None
    if perturb:
        key, truth = perturbed_key(key, d / "key_perturbed.svg", footprint(cache, stage, WASP_KEY))
        result = d / "result_perturbed.npz"
    advect = [exe, "advect", cache, "--keyframe", key, "--stage", stage, "--camera", "/camera", "--window", "on"]
    advect += ["--emit", "auto", "--out", result, "--window-from", 1]
    res = _advect(advect, result, f"wasp: export {t_export:.1f} s", load0)
    kf = read_keyframe(key)
    drawing = {s.name: s.evaluate(s.sample_params(32)) for s in kf.strokes}
    if truth is not None:
        return perturb_report(res, wasp_emitters(), truth, drawing)
    return report(result_metrics(res, emitters=wasp_emitters(), drawing=drawing), res)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--shot", default="flap", choices=(*SHOTS, "wasp", "all"), help="default flap; all: the three and the wasp"
    )
    ap.add_argument("--work", type=pathlib.Path, help="keep the stages and caches here and reuse them")
    ap.add_argument(
        "--perturb",
        action="store_true",
        help="advect a key of each path varied as an artist's hand varies it (VARIANTS), and a stroke on the body "
        "and one in the air, and tabulate what auto picks against what it should",
    )
    args = ap.parse_args(argv)
    shots = (*SHOTS, "wasp") if args.shot == "all" else (args.shot,)

    def run(work):
        for s in shots:
            run_wasp(work, perturb=args.perturb) if s == "wasp" else run_shot(s, work, perturb=args.perturb)

    if args.work is not None:
        run(args.work)
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_plain_cli.") as td:
        run(pathlib.Path(td))
    return 0


if __name__ == "__main__":
    sys.exit(main())

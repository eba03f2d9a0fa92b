"""The PNG frames of a ``vdbflow advect --watch`` re-run: OpenImageIO's writer against the fast one,
in one process and with the pool of processes ``--watch`` keeps, same run.

    .venv/bin/python benchmarks/bench_watch_frames.py [RESULT.npz] [--rounds 5] [--work DIR]

On an advect result (default: the demo's, ``/tmp/lead_flap/result.npz`` when there, else one made
by ``vdbflow demo --quick`` in ``--work``), each round renders its PNG frames three ways, interleaved:
``render_frames(png_level=1)`` (OpenImageIO at zlib's level 1, what ``--watch`` wrote before
``vdbflow.io.png``), ``render_frames(png_writer="fast")`` and the same with ``pool=``
(:class:`vdbflow.app.framepool.FramePool`, its workers started and warmed before the rounds, as
``--watch`` starts them before its first run).  Prints each way's median wall and CPU seconds (this
process and the pool's workers), their ratios to the first way's, whether the three give the same
pixels, and the load average (a shared machine's wall times are its load's too).

Then the PNG writers alone, on the same frames' rasters (drawn once, whole frames given, this
process's CPU per frame, interleaved rounds): ``vdbflow.io.png`` with ISA-L, the same with zlib's
level 1 (its fallback), OpenImageIO's ``write_image(png_level=1)`` and Pillow's
``save(compress_level=1)`` after the same straightening in numpy, and alone on the straight 8-bit
pixels (its lower bound; imageio writes PNG through Pillow),
each with its files' mean size: the measurement docs/rendering.md cites for hand-writing the encoder.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

import numpy as np


def _cpu(kids) -> float:
    import psutil

    own = psutil.Process().cpu_times()
    return own.user + own.system + sum(sum(k.cpu_times()[:2]) for k in kids)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result", nargs="?", type=pathlib.Path)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--work", type=pathlib.Path, help="where the frames go (default: a temporary folder)")
    a = ap.parse_args(argv)
    import imageio.v3 as iio
    import psutil

    from vdbflow.app.framepool import FramePool
    from vdbflow.app.render import render_frames
    from vdbflow.io.result import load_result

    work = a.work or pathlib.Path(tempfile.mkdtemp(prefix="bench_watch_frames."))
    path = a.result or pathlib.Path("/tmp/lead_flap/result.npz")
    if not path.is_file():
        import subprocess

        subprocess.run([sys.executable, "-m", "vdbflow.cli", "demo", "--quick", "--out", str(work / "demo"), "--quiet"],
                       check=True)  # fmt: skip
        path = work / "demo" / "result.npz"
    res = load_result(path)
    with FramePool() as pool:
        ways = {
            "OpenImageIO, zlib level 1": dict(png_level=1),
            "fast writer": dict(png_writer="fast"),
            f"fast writer + {pool.workers} pool worker(s)": dict(png_writer="fast", pool=pool),
        }
        for i, kw in enumerate(ways.values()):  # warm: imports, kernels, the pool's workers
            render_frames(res, out_dir=work / f"way{i}", formats=["png"], **kw)
        kids = psutil.Process().children(recursive=True)
        times: dict = {k: [] for k in ways}
        for _ in range(a.rounds):
            for i, (name, kw) in enumerate(ways.items()):
                c, t = _cpu(kids), time.perf_counter()
                written = render_frames(res, out_dir=work / f"way{i}", formats=["png"], **kw)["png"]
                times[name].append((time.perf_counter() - t, _cpu(kids) - c))
    n = len(written)
    base = np.median(np.array(times[next(iter(ways))]), axis=0)
    for name, rows in times.items():
        wall, cpu = np.median(np.array(rows), axis=0)
        print(
            f"{name}: {n} frames in {wall:.3f} s wall ({wall / base[0]:.2f}x), {cpu:.3f} s CPU ({cpu / base[1]:.2f}x)"
        )
    same = all(
        np.array_equal(iio.imread(work / "way0" / f.name), iio.imread(work / f"way{i}" / f.name))
        for f in (work / "way0").glob("*.png")
        for i in (1, 2)
    )
    print(f"the same pixels all three ways: {same}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    _writers(res, work / "writers", a.rounds)
    return 0


def _straight_u8(rgba: np.ndarray) -> np.ndarray:
    """Premultiplied float RGBA -> straight 8-bit, as vdbflow.io.png converts (for Pillow)."""
    a = rgba[..., 3:]
    rgb = np.divide(rgba[..., :3], a, out=rgba[..., :3].copy(), where=a > 0)
    px = np.concatenate([rgb, a], axis=-1) * np.float32(255.0)
    return np.clip(np.floor(px.astype(np.float64) + 0.5), 0, 255).astype(np.uint8)


def _writers(res, out: pathlib.Path, rounds: int) -> None:
    import zlib

    from PIL import Image

    from vdbflow.adapters.oiio import write_image
    from vdbflow.draw.render import display_list, rasterize
    from vdbflow.io import png

    out.mkdir(parents=True, exist_ok=True)
    w, h = int(round(res.image_size[0])), int(round(res.image_size[1]))
    rasters = [rasterize(display_list(s, res.camera.at(t), w, h), w, h) for _, t, s in res.frame_list()]
    straight = {id(x): _straight_u8(x) for x in rasters}
    isal = png._compressor()

    def fast(p, rgba, compress):
        png._COMPRESS[:] = [compress]
        png.write_png_frame(p, rgba, (0, 0, w, h))

    ways = {
        "io.png, ISA-L level 1": lambda p, x: fast(p, x, isal),
        "io.png, zlib level 1 (the fallback)": lambda p, x: fast(p, x, lambda d: zlib.compress(d, 1)),
        "OpenImageIO write_image, level 1": lambda p, x: write_image(p, x, colorspace="sRGB", png_level=1),
        "Pillow save(compress_level=1), straightened in numpy": lambda p, x: Image.fromarray(
            _straight_u8(x), "RGBA"
        ).save(p, compress_level=1),
        "Pillow save(compress_level=1) alone (given straight 8-bit)": lambda p, x: Image.fromarray(
            straight[id(x)], "RGBA"
        ).save(p, compress_level=1),
    }
    times: dict = {k: [] for k in ways}
    for r in range(rounds + 1):  # the first round warms (imports, kernels)
        for k, (name, write) in enumerate(ways.items()):
            c = time.process_time()
            for i, x in enumerate(rasters):
                write(out / f"w{k}.{i:04d}.png", x)
            if r:
                times[name].append((time.process_time() - c) / len(rasters))
    png._COMPRESS[:] = [isal]
    base = np.median(times[next(iter(ways))])
    for k, (name, rows) in enumerate(times.items()):
        kb = np.mean([f.stat().st_size for f in out.glob(f"w{k}.*.png")]) / 1e3
        ms = 1e3 * np.median(rows)
        print(f"{name}: {ms:.2f} ms CPU a {w}x{h} frame ({ms / 1e3 / base:.1f}x), {kb:.1f} kB")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    raise SystemExit(main())

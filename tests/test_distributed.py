"""Export, advection and rendering on a real Dask LocalCluster (2 worker processes, loopback): identical outputs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vdbflow.app import distributed as dd
from vdbflow.app.advect import advect_keyframe
from vdbflow.draw.lift import Lift
from vdbflow.field.options import Integration, Window
from vdbflow.io.result import save_result
from vdbflow.cli import main
from vdbflow.core.camera import Camera
from vdbflow.core.framespec import parse_frames
from vdbflow.io.vdb import read_grids

from test_cmd_advect_render import synthetic_result

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom, Vt  # noqa: E402

N = 12  # grid mesh vertices per side
#: this process's own setting, before a cluster started here (dask's nanny writes its worker environment
#: into the environment of the process that spawns the workers too)
TRIM_BEFORE = os.environ.get("MALLOC_TRIM_THRESHOLD_")


def _scene(path, frames=range(1, 9)):
    """A wavy sheet that drifts and swells: a velocity that changes in space and time."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(24.0)
    stage.SetStartTimeCode(min(frames))
    stage.SetEndTimeCode(max(frames))
    m = UsdGeom.Mesh.Define(stage, "/sheet")
    g = np.stack(np.meshgrid(np.linspace(-3, 3, N), np.linspace(-2, 2, N)), -1).reshape(-1, 2)
    idx = np.arange(N * N).reshape(N, N)
    quads = np.c_[idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()]
    m.CreateFaceVertexCountsAttr().Set(Vt.IntArray([4] * len(quads)))
    m.CreateFaceVertexIndicesAttr().Set(Vt.IntArray(quads.ravel().tolist()))
    attr = m.CreatePointsAttr()
    for f in frames:
        s = 1 + 0.05 * f
        z = 0.4 * np.sin(g[:, 0] + 0.3 * f)
        p = np.c_[g * s + [0.2 * f, 0], z]
        attr.Set(Vt.Vec3fArray.FromNumpy(p.astype(np.float32)), f)
    stage.Save()
    return path


@pytest.fixture(scope="module")
def client():
    with dd.dask_client(workers=2) as c:
        c.wait_for_workers(2, timeout=120)
        info = c.scheduler_info()
        assert len(info["workers"]) == 2
        assert all(a.startswith("tcp://127.0.0.1:") for a in info["workers"])  # loopback only
        yield c


def test_local_workers_keep_adaptive_malloc_and_one_blas_thread(client):
    # dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 by default: a fixed threshold switches off glibc's
    # adaptive mmap threshold and a worker rendered frames at half the speed of one process
    trim = client.run(os.getenv, "MALLOC_TRIM_THRESHOLD_")
    blas = client.run(os.getenv, "OPENBLAS_NUM_THREADS")
    assert len(trim) == len(blas) == 2
    assert set(trim.values()) == {TRIM_BEFORE}
    assert set(blas.values()) == {"1"}  # the other limits of dask's worker environment stay


def _worker_callbacks(dask_worker):
    return {k: pc.callback_time for k, pc in dask_worker.periodic_callbacks.items()}


def test_local_workers_run_without_dask_s_profiler_and_tick_each_second(client):
    # the statistical profiler walks every thread's stack each 10 ms, for the dashboard only
    cbs = client.run(_worker_callbacks)
    assert len(cbs) == 2
    for names in cbs.values():
        assert "heartbeat" in names  # a worker's own callbacks are there ...
        assert "profile" not in names  # ... and the profiler's is not
        assert names["tick"] == 1000  # ms: the event loop's health check each second, not each 20 ms
    import dask

    # this process's configuration is as it was
    assert dask.config.get("distributed.worker.profile.enabled")
    assert dask.config.get("distributed.admin.tick.interval") == "20ms"


def _oiio_threads():
    import OpenImageIO as oiio

    return oiio.get_int_attribute("threads"), oiio.get_int_attribute("exr_threads")


def test_local_workers_run_openimageio_on_one_thread(client):
    # its pools (and OpenEXR's) default to a thread per core, which only contend with the other workers
    assert set(client.run(_oiio_threads).values()) == {(1, 1)}
    assert _oiio_threads() == (os.cpu_count(), os.cpu_count()) or os.environ.get("OPENIMAGEIO_THREADS")  # not here


def _same_grids(a, b):
    ga, gb = read_grids(a), read_grids(b)
    assert len(ga) == len(gb)
    for x, y in zip(ga, gb):
        assert x.transform == y.transform and x.name == y.name
        np.testing.assert_array_equal(x.leaf_origins, y.leaf_origins)
        np.testing.assert_array_equal(x.leaf_masks, y.leaf_masks)
        assert x.leaf_values.tobytes() == y.leaf_values.tobytes()
        assert x.metadata.keys() == y.metadata.keys()
        for k in x.metadata:
            assert np.array_equal(np.asarray(x.metadata[k]), np.asarray(y.metadata[k])), k


def test_export_on_two_workers_equals_one_process(tmp_path, client):
    scene = _scene(tmp_path / "s.usda")
    opts = dict(voxel_size=0.25, substeps=3)
    one = dd.export_stage(scene, tmp_path / "one", progress=False, **opts)  # in process, no cluster
    tr = dd.Transfer()
    many = dd.export_stage(scene, tmp_path / "many", client=client, progress=False, transfer=tr, tasks=5, **opts)
    assert many.files == one.files == 24 and many.written == 24 and tr.tasks == 5
    for s in one.manifest.samples:
        _same_grids(s.path, tmp_path / "many" / s.file)
    for name in ("motion.json", "motion.usda"):
        a = (tmp_path / "one" / name).read_text().replace(str(tmp_path / "one"), "CACHE")
        b = (tmp_path / "many" / name).read_text().replace(str(tmp_path / "many"), "CACHE")
        assert a == b, name
    # only paths, options and small arrays went through the scheduler: far less than the grids
    grids = sum(s.path.stat().st_size for s in one.manifest.samples)
    assert 0 < tr.total < 64 * 1024 and tr.total < grids / 4
    # a second run resumes: every file is kept
    again = dd.export_stage(scene, tmp_path / "many", client=client, progress=False, **opts)
    assert again.kept == 24 and again.written == 0


def test_export_frame_specs_and_merge_on_the_cluster(tmp_path, client):
    scene = _scene(tmp_path / "s.usda")
    opts = dict(voxel_size=0.5, substeps=2)
    dd.export_stage(scene, tmp_path / "c", client=client, frames=parse_frames("5-8"), progress=False, **opts)
    s = dd.export_stage(scene, tmp_path / "c", client=client, frames=parse_frames("1-4"), progress=False, **opts)
    assert s.manifest.frames == (1, 8) and not s.pending


def test_advect_on_two_workers_equals_one_process(tmp_path, client):
    scene = _scene(tmp_path / "s.usda")
    dd.export_stage(scene, tmp_path / "c", voxel_size=0.25, substeps=3, progress=False)
    key = tmp_path / "key.json"
    pts = [[x, round(float(30 + 8 * np.sin(x / 9)), 6)] for x in range(20, 80, 4)]  # JSON numbers
    key.write_text(
        '{"schema": "vdbflow.strokes", "version": 1, "width": 96, "height": 64, "frame": 4, '
        '"strokes": ['
        + ",".join(
            f'{{"name": "s{i}", "points": {pts[i : i + 4]}, "style": {{"width": 2}}}}'
            for i in range(0, len(pts) - 3, 3)
        )
        + "]}"
    )
    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)
    import vdbflow

    kw = dict(window=Window(vdbflow.HistoryWindow()), lift=Lift(fallback_depth=20.0), frames=(1.0, 8.0))
    one = advect_keyframe(tmp_path / "c", key, cam, **kw)
    tr = dd.Transfer()
    many = dd.advect_keyframe(tmp_path / "c", key, cam, client=client, tasks=3, transfer=tr, **kw)
    assert one.xyz_ws.shape == many.xyz_ws.shape and one.xyz_ws.shape[1] >= 6
    np.testing.assert_allclose(many.xyz_ws, one.xyz_ws, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(many.inside, one.inside)
    np.testing.assert_array_equal(many.times, one.times)
    assert not np.allclose(one.xyz_ws[0], one.xyz_ws[-1])  # the points did move
    assert tr.tasks == 6 and tr.total < 256 * 1024  # two passes of three chunks


def test_emitted_strokes_on_two_workers_equal_one_process(tmp_path, client):
    """An emitted stroke's anchor is a point like any other: chunked across workers, the same trail."""
    from _emit_scene import CAM, bobbing_cache, contrail, keyframe

    bobbing_cache(tmp_path / "c", frames=(1, 9))
    key = keyframe(tmp_path / "key.json", [contrail("tip"), contrail("free", end=None)], frame=5)
    one = advect_keyframe(tmp_path / "c", key, CAM)
    many = dd.advect_keyframe(tmp_path / "c", key, CAM, client=client, tasks=2)
    assert one.emit_anchors.tolist() == many.emit_anchors.tolist() == [one.xyz_ws.shape[1] - 1, -1]
    np.testing.assert_allclose(many.xyz_ws, one.xyz_ws, rtol=0, atol=1e-12)
    for i in range(len(one.times)):
        np.testing.assert_allclose(many.curves.curve(i, 0)[0], one.curves.curve(i, 0)[0], rtol=0, atol=1e-9)
    assert many.strokes[0].emission == one.strokes[0].emission


def test_two_key_advect_relative_to_a_prim_on_two_workers_equals_one_process(tmp_path, client):
    """Both in-betweening passes run as tasks, in the frame of a moving prim read from a USD file."""
    import vdbflow
    from vdbflow.adapters.usd.camera import read_usd_frame

    scene = _scene(tmp_path / "s.usda")
    stage = Usd.Stage.Open(str(scene))
    rig = UsdGeom.Xform.Define(stage, "/rig")
    op = rig.AddTranslateOp()
    for f in range(1, 9):
        op.Set((0.15 * f, 0.02 * f * f, 0.0), f)
    stage.Save()
    dd.export_stage(scene, tmp_path / "c", voxel_size=0.25, substeps=3, progress=False)
    keys = []
    for name, frame, dy in (("a", 2, 0.0), ("b", 6, 3.0)):
        pts = [[x, round(float(30 + dy + 8 * np.sin(x / 9)), 6)] for x in range(20, 80, 5)]  # JSON numbers
        keys.append(tmp_path / f"{name}.json")
        keys[-1].write_text(
            '{"schema": "vdbflow.strokes", "version": 1, "width": 96, "height": 64, '
            f'"frame": {frame}, "strokes": [{{"name": "s", "points": {pts}, "style": {{"width": 2}}}}]}}'
        )
    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)
    frame = read_usd_frame(scene, "/rig")
    kw = dict(
        window=Window(vdbflow.HistoryWindow()),
        lift=Lift(fallback_depth=20.0),
        key_b=keys[1],
        integration=Integration(frame=frame),
    )
    one = advect_keyframe(tmp_path / "c", keys[0], cam, **kw)
    tr = dd.Transfer()
    many = dd.advect_keyframe(tmp_path / "c", keys[0], cam, client=client, tasks=2, transfer=tr, **kw)
    assert one.key_gap is not None and one.xyz_ws.shape == many.xyz_ws.shape
    np.testing.assert_allclose(many.xyz_ws, one.xyz_ws, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(many.inside, one.inside)
    assert tr.tasks == 4  # forward and backward, two chunks each
    # a frame of an in-memory stage cannot go to the workers: a clear error, not a pickling traceback
    mem = Usd.Stage.Open(str(scene))
    mem_stage = Usd.Stage.CreateInMemory()
    mem_stage.GetRootLayer().TransferContent(mem.GetRootLayer())
    with pytest.raises(dd.DistributedError, match="cannot be sent"):
        dd.advect_keyframe(
            tmp_path / "c",
            keys[0],
            cam,
            client=client,
            **dict(kw, integration=Integration(frame=read_usd_frame(mem_stage, "/rig"))),
        )


def test_render_on_two_workers_equals_one_process(tmp_path, client):
    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    fm = ("png", "exr", "svg", "usd", "preview")
    one = dd.render_result(p, tmp_path / "one", formats=fm, progress=False)
    tr = dd.Transfer()
    many = dd.render_result(p, tmp_path / "many", formats=fm, client=client, tasks=3, progress=False, transfer=tr)
    assert sorted(map(os.path.basename, one["png"])) == sorted(map(os.path.basename, many["png"]))
    assert len(one["png"]) == 4
    from vdbflow.adapters.oiio import read_image

    for f in fm:
        for a in one[f]:
            b = tmp_path / "many" / os.path.basename(a)
            if f in ("png", "exr"):  # the pixels and channels (an EXR header holds the writer's details)
                pa, ca = read_image(a)
                pb, cb = read_image(b)
                assert ca == cb and pa.tobytes() == pb.tobytes(), b
                assert pa.max() > 0
            else:
                assert Path(a).read_bytes() == b.read_bytes(), b
    assert len(one["preview"]) == len(many["preview"]) == 2  # the contact sheet and the animation
    assert tr.tasks == 3 and tr.total < 64 * 1024


def test_render_behind_a_stage_on_two_workers_equals_one_process(tmp_path, client):
    from test_render_stage import _result, _write_stage

    from vdbflow.adapters.oiio import read_image

    p = tmp_path / "r.npz"
    save_result(p, _result())
    stage = _write_stage(tmp_path / "wall.usda")
    kw = dict(formats=("png",), progress=False, occlude_stage=stage, depth_tolerance=0.5)
    one = dd.render_result(p, tmp_path / "one", **kw)
    many = dd.render_result(p, tmp_path / "many", client=client, tasks=2, **kw)
    assert sorted(map(os.path.basename, many["png"])) == sorted(map(os.path.basename, one["png"]))
    plain = dd.render_result(p, tmp_path / "plain", formats=("png",), progress=False)
    assert len(one["png"]) == 5
    hidden = 0
    for a, c in zip(one["png"], plain["png"]):
        pa, _ = read_image(a)
        pb, _ = read_image(tmp_path / "many" / os.path.basename(a))
        assert pa.tobytes() == pb.tobytes()
        hidden += int((read_image(c)[0][..., 3] > 0.5).sum() - (pa[..., 3] > 0.5).sum())
    assert hidden > 50  # the wall hid part of the line behind it in every frame


def test_a_worker_reads_a_stage_again_once_it_is_edited(tmp_path):
    """A long-lived worker keeps a stage's occluders per version of the stage file, not per path."""
    from test_render_stage import _result, _write_stage

    p = tmp_path / "r.npz"
    save_result(p, _result())
    stage = _write_stage(tmp_path / "wall.usda")
    mt = os.stat(p).st_mtime_ns
    first = dd._stage_occluders(str(p), mt, str(stage), 0.5, 96, 64)
    assert dd._stage_occluders(str(p), mt, str(stage), 0.5, 96, 64) is first  # read once
    _write_stage(stage, frames=(1, 4))  # edited: another animated range
    st = os.stat(stage)
    os.utime(stage, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert dd._stage_occluders(str(p), mt, str(stage), 0.5, 96, 64) is not first


def test_cli_workers_option_and_no_dask_by_default(tmp_path):
    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    code = (
        "import sys\nfrom vdbflow.cli import main\n"
        "rc = main(sys.argv[1:])\nassert 'distributed' not in sys.modules, 'dask imported'\nsys.exit(rc)"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, "render", str(p), "--out", str(tmp_path / "a"), "--formats", "svg", "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
        env={k: v for k, v in os.environ.items() if k != dd.SCHEDULER_ENV},
    )
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vdbflow.cli",
            "render",
            str(p),
            "--out",
            str(tmp_path / "b"),
            "--formats",
            "svg",
            "--workers",
            "2",
            "--progress",
            "deadline",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "Progress: 0%" and "Progress: 100%" in lines
    for f in sorted((tmp_path / "a").glob("*.svg")):
        assert (tmp_path / "b" / f.name).read_bytes() == f.read_bytes()


def test_unreachable_scheduler_is_a_clear_error(tmp_path, capsys):
    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    rc = main(["render", str(p), "--out", str(tmp_path / "o"), "--formats", "svg", "--scheduler", "tcp://127.0.0.1:9"])
    assert rc == 1
    assert "Dask scheduler at tcp://127.0.0.1:9" in capsys.readouterr().err


def test_demo_on_the_cluster_equals_one_process(tmp_path, client):
    from vdbflow.app.demo import DemoSettings, run_demo

    st = DemoSettings(
        frames=3,
        preroll=1,
        substeps=2,
        voxel_size=1.5,
        width=160,
        height=90,
        accuracy_substeps=2,
        accuracy_voxel_size=None,
        compare_2d=False,
    )
    run_demo(tmp_path / "one", settings=st, quiet=True)
    run_demo(tmp_path / "many", settings=st, quiet=True, scheduler=client.scheduler.address)
    svgs = sorted((tmp_path / "one" / "frames").glob("*.svg"))
    assert len(svgs) == 3
    for f in svgs:
        assert (tmp_path / "many" / "frames" / f.name).read_bytes() == f.read_bytes(), f.name
    for f in sorted((tmp_path / "one" / "cache" / "vel").glob("*.vdb")):
        _same_grids(f, tmp_path / "many" / "cache" / "vel" / f.name)


def test_a_killed_worker_s_chunk_is_redone(tmp_path, client):
    import signal
    import threading
    import time

    scene = _scene(tmp_path / "s.usda")
    opts = dict(voxel_size=0.2, substeps=4)
    one = dd.export_stage(scene, tmp_path / "one", progress=False, **opts)
    pids = list(client.run(os.getpid).values())
    killed = []

    def kill_one_when_writing():
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if len(list((tmp_path / "many" / "vel").glob("*.vdb"))) >= 2:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
                return
            time.sleep(0.02)

    t = threading.Thread(target=kill_one_when_writing)
    t.start()
    many = dd.export_stage(scene, tmp_path / "many", client=client, progress=False, tasks=8, **opts)
    t.join()
    assert killed, "no worker was killed"
    assert many.files == one.files
    for s in one.manifest.samples:
        _same_grids(s.path, tmp_path / "many" / s.file)
    client.wait_for_workers(2, timeout=120)  # the nanny restarted the killed worker


def test_advect_on_two_workers_through_an_external_index(tmp_path, client):
    """Dask tasks follow a manifest kept in another folder (``vdbflow index --out``, external_files) to the
    files: equal to advecting them in process through the manifest beside them."""
    from test_cmd_advect_render import KEY_JSON, uniform_cache

    uniform_cache(tmp_path / "sim", frames=(1, 4), substeps=2, step=(1, 0, 0))
    ext = tmp_path / "shot" / "motion"
    pattern = str(tmp_path / "sim" / "vel" / "vel.$FF.vdb")
    assert main(["index", pattern, "--fps", "24", "--substeps", "2", "--out", str(ext)]) == 0
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)
    one = advect_keyframe(tmp_path / "sim", key, cam)  # the cache's own motion.json, beside the files
    many = dd.advect_keyframe(ext, key, cam, client=client, tasks=2)
    np.testing.assert_allclose(many.xyz_ws, one.xyz_ws, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(many.times, one.times)
    assert not np.allclose(one.xyz_ws[0], one.xyz_ws[-1])

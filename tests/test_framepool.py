"""The processes kept across --watch's runs (vdbflow.app.framepool): the files one process writes."""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import pytest

from vdbflow import RenderError, render_frames
from vdbflow.app import framepool
from vdbflow.app.framepool import FramePool, FrameWorkerWarning, RemoteTraceback
from vdbflow.app.render import _render_share

from test_render_outputs import CAM, H, W, clip


@pytest.fixture(scope="module")
def pool():
    with FramePool(1) as p:
        yield p


def _files(folder: Path) -> dict:
    """Each file's bytes by name; an EXR's as its windows, channels, pixels as stored and every header
    attribute but ``DateTime`` (the second OpenImageIO wrote it: two renders either side of a second
    differ there alone)."""
    return {p.name: _exr(p) if p.suffix == ".exr" else p.read_bytes() for p in sorted(folder.iterdir())}


def _exr(path: Path) -> tuple:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    try:
        s = inp.spec()
        head = (s.x, s.y, s.width, s.height, s.full_width, s.full_height, str(s.format), s.channelnames)
        attrs = sorted((a.name, repr(a.value)) for a in s.extra_attribs if a.name != "DateTime")
        return head, attrs, inp.read_image(s.format).tobytes()
    finally:
        inp.close()


@pytest.mark.parametrize("formats", [["png"], ["png", "exr", "svg"]])
def test_a_pool_writes_the_files_of_one_process(tmp_path, pool, formats):
    kw = dict(formats=formats, width=W, height=H, png_writer="fast")
    one = render_frames(clip(5), CAM, tmp_path / "one", **kw)
    counting = _Counting(pool)
    two = render_frames(clip(5), CAM, tmp_path / "two", pool=counting, **kw)
    assert pool and pool.workers == 1
    assert pool.pids[0] in counting.pids and len(counting.pids) == 5  # the worker drew its share
    assert {k: [Path(p).name for p in v] for k, v in one.items()} == {
        k: [Path(p).name for p in v] for k, v in two.items()
    }
    a, b = _files(tmp_path / "one"), _files(tmp_path / "two")
    assert len(a) == 5 * len(formats) and a == b  # byte for byte (an EXR's stamp aside), in frame order


def _pid_of_share(share) -> int:
    return os.getpid()


def _share_and_pid(share, **one):
    return os.getpid(), _render_share(share, **one)


class _Counting:
    """A pool that records which process drew each share render_frames gives it."""

    def __init__(self, pool):
        self.pool, self.pids = pool, []
        self.workers, self.job_bytes = pool.workers, pool.job_bytes

    def __bool__(self):
        return bool(self.pool)

    def map(self, fn, shares, kwargs, *, done=None):
        assert fn is _render_share
        got = self.pool.map(_share_and_pid, shares, kwargs, done=done)
        self.pids += [pid for pid, _ in got]
        return [files for _, files in got]


def _echo(share, fail=None):
    if share == fail:
        raise RenderError(f"share {share} failed")
    return share, os.getpid()


def _echo_slow_there(share, *, main):
    """``_echo``, napping 50 ms in a worker: it can draw only a few of many shares while this process
    draws the rest, however the machine's load schedules the two."""
    if os.getpid() != main:
        time.sleep(0.05)
    return share, os.getpid()


def test_shares_go_to_who_is_free_and_come_back_in_order(pool):
    got = pool.map(_echo_slow_there, list(range(40)), dict(main=os.getpid()))
    assert [g[0] for g in got] == list(range(40))
    assert got[0][1] == got[1][1] == pool.pids[0]  # the worker takes from the front, two at once
    assert got[-1][1] == os.getpid()  # this process from the back
    # a worker's error is raised here once every share is answered; the pool goes on
    with pytest.raises(RenderError, match="share 1 failed"):
        pool.map(_echo, list(range(12)), {"fail": 1})
    assert [g[0] for g in pool.map(_echo, list(range(5)), {})] == list(range(5))  # no stale answers


def test_an_error_in_a_worker_s_frame_is_raised_here(tmp_path, pool):
    one = dict(
        fm=["png"],
        out=str(tmp_path / "missing"),  # no such folder
        prefix="strokes",
        width=W,
        height=H,
        fps=24.0,
        plate=None,
        png_writer="fast",
        png_level=None,
        drawing=dict(per_span=16, tolerance=None, segment_samples=8, margin_voxels=2.0),
    )
    f, t, s = clip(1)[0]
    with pytest.raises(RenderError, match="cannot write"):
        pool.map(_render_share, [[], [(f, t, s, CAM)]], one)  # nothing here, the frame in the worker
    assert pool  # the pool is still there


def test_a_worker_that_dies_leaves_its_frames_to_this_process(tmp_path):
    with FramePool(1) as p:
        (pid,) = p.pids
        os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
        with pytest.warns(
            FrameWorkerWarning, match=rf"a frame worker \(pid {pid}\) died \(signal 9\); .*every frame drawn in this"
        ):
            out = render_frames(
                clip(4), CAM, tmp_path / "f", formats=["png"], width=W, height=H, png_writer="fast", pool=p
            )
        assert len(out["png"]) == 4 and all(Path(x).is_file() for x in out["png"])
        assert not p and p.workers == 0  # not used again
    render_frames(clip(4), CAM, tmp_path / "ref", formats=["png"], width=W, height=H, png_writer="fast")
    assert _files(tmp_path / "f") == _files(tmp_path / "ref")


def test_the_number_of_workers(monkeypatch):
    monkeypatch.setenv(framepool.ENV, "0")
    assert framepool.default_workers() == 0 and not FramePool()
    monkeypatch.setenv(framepool.ENV, "2")
    assert framepool.default_workers() == 2
    monkeypatch.delenv(framepool.ENV)
    monkeypatch.setattr(os, "sched_getaffinity", lambda _: set(range(16)))
    assert framepool.default_workers() == 3
    monkeypatch.setattr(os, "sched_getaffinity", lambda _: {0})
    assert framepool.default_workers() == 0
    # an empty pool is not used: render_frames draws every frame here
    assert FramePool(0).map(_pid_of_share, [[], []], {}) == [os.getpid()] * 2


def test_frames_that_pickle_large_go_one_at_a_time(tmp_path, pool, monkeypatch):
    assert pool.map(_echo, [0, 1], {})  # the worker ready (a large share waits for its "ready")
    monkeypatch.setattr(framepool, "PIPE_BYTES", 1)  # every frame over it: shares of one frame
    kw = dict(formats=["png"], width=W, height=H, png_writer="fast")
    render_frames(clip(5), CAM, tmp_path / "one", **kw)
    counting = _Counting(pool)
    render_frames(clip(5), CAM, tmp_path / "two", pool=counting, **kw)
    assert len(counting.pids) == 5 and pool.pids[0] in counting.pids  # shares of one frame, some in the worker
    assert _files(tmp_path / "one") == _files(tmp_path / "two")


def _in_a_worker(share, *, bad, main, how="die", main_nap=0.0):
    """A share's (share, pid); share ``bad`` in a worker process dies, hangs, raises a bug, or
    raises an exception that pickles and does not unpickle.  ``main_nap``: seconds this process
    sleeps over each share it draws (this process slow beside its workers, as on a loaded machine)."""
    if os.getpid() == main:
        time.sleep(main_nap)
    elif share == bad:
        if how == "die":
            os._exit(1)
        if how == "hang":
            time.sleep(60.0)  # hung (stopped at the 0.8 s timeout; a short nap could answer late)
        if how == "bug":
            raise ValueError("a bug in the frame code")
        if how == "unreadable":
            raise _NeedsKeyword(what="no unpickle")
    return share, os.getpid()


class _NeedsKeyword(Exception):
    def __init__(self, *, what):
        super().__init__(what)


@pytest.fixture
def two():
    with FramePool(2) as p:
        assert len(p.map(_in_a_worker, list(range(8)), dict(bad=None, main=os.getpid()))) == 8  # started
        yield p


@pytest.mark.parametrize("how, why", [("die", r"died \(exit status 1\);"), ("hang", r"did not answer in \d+\.\d s")])
def test_a_worker_that_dies_or_hangs_with_shares_sent_is_dropped_and_its_shares_drawn_here(two, how, why):
    a, b = two.pids
    if how == "hang":
        two.timeout = 0.8  # (only here: on a loaded machine a healthy worker may be slow to answer)
    with pytest.warns(FrameWorkerWarning) as seen:
        got = two.map(_in_a_worker, list(range(10)), dict(bad=0, main=os.getpid(), how=how))  # a had 0 and 1
    two.timeout = framepool.TIMEOUT
    assert [g[0] for g in got] == list(range(10))  # every share, in order
    (w,) = seen  # one line
    assert str(w.message).startswith(f"a frame worker (pid {a}) ") and "1 left" in str(w.message)
    assert re.search(why, str(w.message))
    assert got[0][1] != a and two.pids == [b]  # share 0 redrawn; the healthy worker kept
    assert [g[0] for g in two.map(_in_a_worker, list(range(6)), dict(bad=None, main=os.getpid()))] == list(range(6))


def test_a_worker_s_bug_is_raised_here_with_its_traceback(two):
    with pytest.raises(ValueError, match="a bug in the frame code") as err:
        two.map(_in_a_worker, list(range(8)), dict(bad=0, main=os.getpid(), how="bug"))
    assert isinstance(err.value.__cause__, RemoteTraceback)
    assert "_in_a_worker" in err.value.__cause__.tb and "a bug in the frame code" in str(err.value.__cause__)
    assert two.workers == 2  # a frame's error is no worker's fault


def test_an_answer_that_does_not_unpickle_drops_the_worker_and_is_drawn_here(two):
    a, b = two.pids
    with pytest.warns(FrameWorkerWarning, match=rf"pid {a}\) sent an answer that cannot be read"):
        got = two.map(_in_a_worker, list(range(8)), dict(bad=0, main=os.getpid(), how="unreadable"))
    assert [g[0] for g in got] == list(range(8)) and two.pids == [b]  # drawn here (it raises only there)


@pytest.mark.parametrize("how", ["die", "unreadable"])
def test_a_dropped_worker_s_shares_are_drawn_here_and_given_to_no_other_worker(two, how):
    """This process slow beside its workers: by the time it reads the bad answer, the other worker has
    used up the front of the shares, so a dropped worker's share given back to them would go to it
    next, and it would be dropped in turn (one bad share taking down every worker)."""
    a, b = two.pids
    with pytest.warns(FrameWorkerWarning) as seen:
        got = two.map(_in_a_worker, list(range(8)), dict(bad=0, main=os.getpid(), how=how, main_nap=0.05))
    assert [str(w.message)[: len(f"a frame worker (pid {a}) ")] for w in seen] == [f"a frame worker (pid {a}) "]
    assert [g[0] for g in got] == list(range(8)) and got[0][1] == os.getpid()  # share 0 drawn here
    assert two.pids == [b]  # the healthy worker kept


def _blas_threads(share) -> tuple:
    from threadpoolctl import threadpool_info

    return os.getpid(), {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}


def test_a_worker_s_blas_runs_on_one_thread(pool):
    """As render_frames in this process (core.threads.one_blas_thread): OpenBLAS's idle threads spin."""
    got = pool.map(_blas_threads, list(range(6)), {})
    theirs = [t for pid, t in got if pid in pool.pids]
    assert theirs and all(t == {1} for t in theirs)


def test_the_warm_up_loads_the_png_kernel_a_frame_uses(tmp_path, monkeypatch):
    """framepool.warm compiles (or loads) io.png's kernel for the argument types of a real frame's
    part: a slice of the kept canvas (numba's layout 'A'), not a C-contiguous array."""
    import numba

    from vdbflow.io import png

    real, seen = png._fill, {"warm": set(), "frame": set()}
    key = ["warm"]

    def spy(*args):
        seen[key[0]].add(tuple(str(numba.typeof(a)) for a in args))
        return real(*args)

    monkeypatch.setattr(png, "_fill", spy)
    framepool.warm()
    key[0] = "frame"
    render_frames(clip(1), CAM, tmp_path, formats=["png"], width=W, height=H, png_writer="fast")
    assert seen["frame"] and seen["warm"] == seen["frame"]


def test_the_progress_moves_as_each_share_comes_in(tmp_path, pool, monkeypatch):
    from vdbflow.app import render

    steps = []
    monkeypatch.setattr(render.Progress, "update", lambda self, n=1: steps.append(n))
    render_frames(clip(5), CAM, tmp_path, formats=["png"], width=W, height=H, png_writer="fast", pool=pool)
    assert sum(steps) == 5 and len(steps) > 1  # not 0 then 100 %
    seen = []
    assert pool.map(_echo, list(range(9)), {}, done=seen.append)[-1][0] == 8
    assert sorted(seen) == list(range(9))  # each share once


def _ignores_sigint(pid: int) -> bool:
    with open(f"/proc/{pid}/status") as f:
        ign = next(int(line.split()[1], 16) for line in f if line.startswith("SigIgn:"))
    return bool(ign & (1 << (signal.SIGINT - 1)))


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads /proc")
def test_a_worker_ignores_ctrl_c_from_its_start():
    """Before its first line of vdbflow runs (its imports): the disposition is inherited at its exec."""
    before = signal.getsignal(signal.SIGINT)
    with FramePool(1) as p:
        assert _ignores_sigint(p.pids[0])  # at once, not only once it has imported the renderer
        assert signal.getsignal(signal.SIGINT) is before  # this process's own handler is back


def _big(share, *, main):
    i, _ = share
    if i == 0 and os.getpid() != main:
        time.sleep(60.0)  # hung (stopped at the 0.8 s timeout; a short nap could answer late)
    return i, os.getpid()


def test_a_large_share_waits_for_its_worker_s_answer_and_a_hung_worker_is_still_dropped(two):
    """A share that does not fit in a pipe's buffer is not sent to a worker busy with another (the send
    would wait for the worker, here forever had it hung, and no deadline would be looked at)."""
    a, b = two.pids
    shares = [(i, bytes(4 << 20)) for i in range(6)]  # 4 MB each
    two.timeout = 0.8
    with pytest.warns(FrameWorkerWarning, match=rf"pid {a}\) did not answer in \d+\.\d s"):
        got = two.map(_big, shares, dict(main=os.getpid()))
    two.timeout = framepool.TIMEOUT
    assert [g[0] for g in got] == list(range(6)) and two.pids == [b]


def _whose(share, *, main):
    return share[0], os.getpid()


def test_a_large_share_is_not_sent_to_a_worker_still_starting():
    """A share that does not fit in a pipe's buffer waits for its worker's "ready": sent to a worker
    that hangs while it starts, the send would wait for it with no deadline looked at.  The worker is
    stopped (SIGSTOP) before it can have started (a spawned worker takes a good part of a second to
    import), so every share is drawn here, and ``map`` returns."""
    import threading

    with FramePool(1) as p:
        (pid,) = p.pids
        os.kill(pid, signal.SIGSTOP)
        try:
            got: list = []
            t = threading.Thread(
                target=lambda: got.extend(p.map(_whose, [(i, bytes(4 << 20)) for i in range(3)], dict(main=0))),
                daemon=True,
            )
            t.start()
            t.join(60.0)
            assert not t.is_alive(), "map waited for a worker that had not started"
            assert got == [(i, os.getpid()) for i in range(3)]  # every share drawn here, in order
        finally:
            os.kill(pid, signal.SIGCONT)


def test_a_ctrl_c_in_map_stops_every_worker_at_once_and_reads_no_more_answers():
    """A KeyboardInterrupt may cut a pipe's read between a message's length and its bytes: nothing is
    read from any worker after it (the next read could take bytes for a length and wait forever)."""
    with FramePool(2) as p:
        procs = list(p._procs)
        assert len(p.map(_echo, list(range(4)), {})) == 4  # started

        def done(i):
            raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            p.map(_echo_slow_there, list(range(40)), dict(main=os.getpid()), done=done)
        assert not p and p.workers == 0  # the pool is empty, no worker warned of (a warning is an error)
        assert not any(proc.is_alive() for proc in procs)


_INTERRUPTED = """
import faulthandler, time
from vdbflow.app.framepool import FramePool

if __name__ == "__main__":
    faulthandler.dump_traceback_later(180.0, exit=True)  # hung: its stacks printed, and it ends
    pool = FramePool(2)
    procs = list(pool._procs)
    print("pids", *pool.pids, flush=True)
    def done(i):
        print("ready", len(pool._ready), flush=True)
    try:
        with pool:
            pool.map(time.sleep, [0.05] * 4000, {}, done=done)
    except KeyboardInterrupt:
        print("interrupted", *[p.is_alive() for p in procs], flush=True)
    else:
        print("not interrupted", flush=True)
"""


def test_ctrl_c_during_map_stops_the_workers_and_raises_keyboard_interrupt_here(tmp_path):
    """A Ctrl-C at the terminal (SIGINT to the whole process group) while ``map`` runs: the workers
    ignore it and go when the pool closes, the parent raises KeyboardInterrupt, nothing hangs."""
    import subprocess
    import sys

    script = tmp_path / "interrupted.py"
    script.write_text(_INTERRUPTED)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen(
        [sys.executable, str(script)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group, as a shell's job: the signal reaches it alone
    )
    try:
        pids = [int(x) for x in proc.stdout.readline().split()[1:]]
        assert len(pids) == 2
        deadline, line = time.monotonic() + 120.0, ""
        for line in proc.stdout:  # a share's answer each, with how many workers have started
            if line.split() == ["ready", "2"] or time.monotonic() > deadline:
                break
        assert line.split() == ["ready", "2"], "the workers did not start"
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, err
    assert out.splitlines()[-1] == "interrupted False False", out[-500:]  # both workers gone
    assert "Traceback" not in err and "KeyboardInterrupt" not in err  # none printed by a worker
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)

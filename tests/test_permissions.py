"""Outputs are created with the user's umask, so another account (a farm node) can open them (issue 12).

CI runs as root, so the second-user half runs there: a forked child drops to uid/gid 65534 (nobody)
and reads every file back. Run as an ordinary user, the mode bits are still checked and the
second-user half is skipped with that reason.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

import numpy as np
import pytest

from vdbflow.cli import main

NOBODY = 65534


@pytest.fixture
def shared_dir():
    """A world-traversable folder (pytest's own tmp_path lives under a 0700 folder)."""
    old = os.umask(0o022)
    d = Path(tempfile.mkdtemp(prefix="vdbflow-perm-", dir="/tmp"))
    os.chmod(d, 0o755)
    try:
        yield d
    finally:
        os.umask(old)
        import shutil

        shutil.rmtree(d, ignore_errors=True)


def _read_as(uid: int, files: list[Path]) -> list[str]:
    """Fork, drop to ``uid``, read every file; returns the files the child could not read."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never returns into pytest
        try:
            os.close(r)
            os.setgroups([])
            os.setgid(uid)
            os.setuid(uid)
            bad = []
            for f in files:
                try:
                    with open(f, "rb") as fh:
                        fh.read(1)
                except OSError as exc:
                    bad.append(f"{f}: {exc.strerror}")
            os.write(w, "\n".join(bad).encode() or b"ok")
        except BaseException as exc:  # noqa: BLE001  (report anything, e.g. no permission to setuid)
            os.write(w, f"child failed: {exc}".encode())
        finally:
            os._exit(0)
    os.close(w)
    chunks = []
    while chunk := os.read(r, 65536):
        chunks.append(chunk)
    os.close(r)
    os.waitpid(pid, 0)
    text = b"".join(chunks).decode()
    return [] if text == "ok" else text.splitlines()


def test_every_output_is_readable_by_another_user(shared_dir, capsys):
    from tests.test_cmd_advect_render import synthetic_result
    from vdbflow.io.result import save_result
    from vdbflow.app.scenes import write_bird_scene

    scene = write_bird_scene(shared_dir / "bird.usda", frames=3)
    rc = main(
        [
            "export",
            str(scene),
            "--out",
            str(shared_dir / "cache"),
            "--voxel-size",
            "0.5",
            "--substeps",
            "2",
            "--frames",
            "1:2",
            "--quiet",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    res = shared_dir / "r.npz"
    save_result(res, synthetic_result())
    rc = main(
        ["render", str(res), "--out", str(shared_dir / "frames"), "--quiet", "--formats", "png,exr,svg,usd,preview"]
    )
    assert rc == 0, capsys.readouterr().err

    files = sorted(p for p in shared_dir.rglob("*") if p.is_file())
    names = {p.name for p in files}
    assert {"bird.usda", "motion.json", "motion.usda", "strokes.usda", "strokes.0001.exr"} <= names
    assert any(n.endswith(".vdb") for n in names)
    wrong = {
        str(p.relative_to(shared_dir)): oct(stat.S_IMODE(p.stat().st_mode))
        for p in files
        if stat.S_IMODE(p.stat().st_mode) != 0o644
    }
    assert not wrong, f"not created with umask 022 (expected 0o644): {wrong}"

    if os.geteuid() != 0:
        pytest.skip("the mode bits are right; reading them as a second user needs root (CI runs as root)")
    assert _read_as(NOBODY, files) == []


def test_mode_follows_a_stricter_umask(shared_dir):
    from vdbflow.core.files import publish

    os.umask(0o027)
    fd, tmp = tempfile.mkstemp(dir=shared_dir)
    os.close(fd)
    publish(tmp, shared_dir / "x.json")
    assert stat.S_IMODE((shared_dir / "x.json").stat().st_mode) == 0o640
    assert not Path(tmp).exists()


def test_write_text_is_whole_and_has_the_umask_mode(shared_dir):
    from vdbflow.core.files import write_text

    p = shared_dir / "page.html"
    write_text(p, "<p>état</p>", suffix=".html")
    assert p.read_text(encoding="utf-8") == "<p>état</p>" and stat.S_IMODE(p.stat().st_mode) == 0o644
    write_text(p, "second")
    assert p.read_text() == "second" and os.listdir(shared_dir) == ["page.html"]  # no temporary left


def test_second_user_check_can_fail(shared_dir):
    """The child really is another user: a 0600 file is refused to it."""
    p = shared_dir / "private"
    p.write_bytes(np.zeros(4).tobytes())
    os.chmod(p, 0o600)
    if os.geteuid() != 0:
        pytest.skip("switching to a second user needs root (CI runs as root)")
    bad = _read_as(NOBODY, [p])
    assert len(bad) == 1 and "Permission denied" in bad[0]

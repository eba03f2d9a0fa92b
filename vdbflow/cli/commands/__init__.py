"""One module per ``vdbflow`` subcommand (see :mod:`vdbflow.cli`), and their shared argument types."""

from __future__ import annotations

import argparse


def frames(text: str):
    """A ``--frames`` value: ``A:B`` or a farm spec (``1-10``, ``1-3,5,7-20x2``, ``-11-144``) -> FrameSpec."""
    from ...core.framespec import parse_frames
    from ...core.errors import VdbflowError

    try:
        return parse_frames(text)
    except VdbflowError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


FRAMES_HELP = "A:B, or a farm frame spec: 1-144, 1-3,5,7-20x2, -11-144"


CAMERA_HELP = (
    "a Camera prim path of {stage}, or 'eye=X,Y,Z;target=X,Y,Z[;focal=F;aperture=WxH;"
    "offset=X,Y;clip=N,F;up=X,Y,Z;ortho]' (default: the stage's first camera)"
)


def camera_of(spec: str | None, stage, times=None, *, memo_dir=None):
    """A ``--camera`` value: ``eye=..;target=..`` parameters -> Camera; a prim path of ``stage`` (None: its
    first camera) -> CameraTrack sampled at ``times`` seconds (None: every time code of the stage), kept in
    ``memo_dir`` for the next process when given (:func:`vdbflow.adapters.usd.camera.read_usd_camera`)."""
    from ...core.camera import Camera
    from ...core.errors import CameraError

    if spec and "=" in spec:
        return Camera.from_spec(spec)
    if not stage:
        raise CameraError("give --camera 'eye=..;target=..' or a camera prim with --stage SCENE.usd")
    from ...adapters.usd.camera import read_usd_camera

    return read_usd_camera(stage, spec, times=times, memo_dir=memo_dir)


def add_progress(p: argparse.ArgumentParser) -> None:
    """``--progress {auto,bar,deadline,tractor,openjd,none}`` (and ``--quiet``, the same as ``none``)."""
    from ...core.progress import MODES

    p.add_argument(
        "--progress",
        choices=MODES,
        default="auto",
        help="progress report: auto (a bar on a terminal, default), bar, none, or a farm's lines on "
        "stdout: deadline 'Progress: N%%', tractor 'ALF_PROGRESS N%%', openjd "
        "'openjd_progress: N' / 'openjd_status: ...'",
    )


def add_stage_metrics(p: argparse.ArgumentParser, *, default: str) -> None:
    """``--meters-per-unit M`` / ``--up-axis {Y,Z}``: the scene's USD stage metrics (``default`` says where
    they come from when not given)."""
    p.add_argument(
        "--meters-per-unit",
        type=float,
        metavar="M",
        help=f"the scene's linear unit in metres, USD metersPerUnit (default: {default})",
    )
    p.add_argument("--up-axis", choices=("Y", "Z"), help=f"the scene's up axis, USD upAxis (default: {default})")


def add_depth_tolerance(p: argparse.ArgumentParser, *, default: str = "2 voxel edges of the motion cache") -> None:
    """``--depth-tolerance WORLD``: how far behind the stage's meshes a line may lie and stay drawn
    (``default`` says what it is when not given)."""
    p.add_argument(
        "--depth-tolerance",
        type=float,
        metavar="WORLD",
        help="with --occlude and --stage: a line less than this (world units) behind the meshes' visible "
        f"surface is not hidden by them (default: {default})",
    )


def add_dask(p: argparse.ArgumentParser) -> None:
    """``--workers N`` / ``--scheduler ADDRESS``: run the work as Dask tasks (default: in this process)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="run the work as tasks on a local Dask cluster of N worker processes (loopback only)",
    )
    g.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the work as tasks on a running Dask cluster, e.g. tcp://host:8786 (default: "
        "$DASK_SCHEDULER_ADDRESS if set; workers read the files by path: a shared filesystem)",
    )


def progress_of(args) -> str:
    """The progress mode of parsed ``args`` (``--quiet`` wins)."""
    return "none" if getattr(args, "quiet", False) else getattr(args, "progress", "auto")


def frame_range(text: str) -> tuple[int, int]:
    """One continuous run of whole frames, ``A:B`` or ``A-B`` (also ``-11-144``) -> ``(A, B)`` (an argparse type)."""
    spec = frames(text)
    try:
        runs = spec.runs()
    except Exception as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if len(runs) != 1:
        raise argparse.ArgumentTypeError(f"expected one continuous range of frames, e.g. 1-144, got {text!r}")
    return runs[0]

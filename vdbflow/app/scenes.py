"""The demo scene: a procedural, deterministic flapping "bird" and its tracking camera.

Owns the analytic motion (:func:`bird_points`, :func:`camera_matrix`, defined
at *any* time code, so tests can compare against the exact motion), the fixed
topology (:func:`bird_mesh`) and :func:`write_bird_scene`, which writes it to
USD.  No ``pxr`` import at module level: the USD writing imports it lazily.

The bird (world units; Y up):

* a body (a spindle of revolution along the local +X forward axis, 2 498
  vertices), two wings (thin surfaces, 12 units of span each, that flap 34°
  about the body axis at 3 Hz with a spanwise bend) and a tail that bobs;
  3 025 vertices in all, in four prims ``/bird/body``, ``/bird/wing_l``,
  ``/bird/wing_r``, ``/bird/tail`` whose points are baked in world space at
  every frame;
* flying a curved horizontal arc (about 178 units across, 61 deep) that climbs,
  then dives about 90 units in the last half, banking into the turn: fast
  motion on all three axes, about 200 units of bounding box on the longest side;
* 6 s at 24 fps, frames 1..144 (time code ``tc`` is ``(tc - 1) / 24`` s into the flight).

The camera ``/camera`` tracks the bird from its left side, 60 units away on the
line of the (banked) left wing, so both wings' planes stay edge-on and the far
(right) wing is hidden behind the body for much of the clip.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..core.files import publish

FPS = 24.0
FRAMES = 144
FIRST_FRAME = 1
DURATION = 6.0  # seconds of flight the path is laid out over
PRIMS = ("/bird/body", "/bird/wing_l", "/bird/wing_r", "/bird/tail")
CAMERA = "/camera"
#: the stage's linear unit: a decimetre, so each 12-unit wing is 1.2 m, a large bird's
METERS_PER_UNIT = 0.1
#: the demo's export settings (``benchmarks/bench_export.py`` measures them)
DEMO_VOXEL_SIZE = 0.5
DEMO_SUBSTEPS = 10

_BODY_LEN = 14.0
_BODY_R = 3.2
_WING_ROOT = 2.0
_WING_SPAN = 12.0
_WING_CHORD = 6.0
_FLAP_AMP = math.radians(34.0)
_FLAP_HZ = 3.0
_CAM_DIST = 60.0
_G = 60.0  # "gravity" of the banking rule, in world units / s^2


@dataclass(frozen=True)
class BirdMesh:
    """The bird's fixed topology.

    Attributes
    ----------
    triangles : ndarray of shape (T, 3)
        Indices into the concatenated points of all prims.
    face_counts, face_indices : tuple of ndarray
        Per prim, USD ``faceVertexCounts`` / ``faceVertexIndices`` (quads and triangles, local indices).
    offsets : ndarray of shape (5,)
        Prim ``p`` owns points ``offsets[p]:offsets[p + 1]`` (order of :data:`PRIMS`).
    tail_vertex : int
        A vertex at the tip of the tail (global index), for accuracy tests.
    """

    triangles: np.ndarray
    face_counts: tuple
    face_indices: tuple
    offsets: np.ndarray
    tail_vertex: int

    @property
    def point_count(self) -> int:
        return int(self.offsets[-1])


def _grid_faces(nu: int, nv: int, *, wrap_u: bool = False) -> np.ndarray:
    """Quads (F, 4) of an nu x nv vertex grid (index = v * nu + u)."""
    us = nu if wrap_u else nu - 1
    out = []
    for v in range(nv - 1):
        for u in range(us):
            a = v * nu + u
            b = v * nu + (u + 1) % nu
            out.append((a, b, b + nu, a + nu))
    return np.array(out, np.int64)


# -- local (rest) geometry ---------------------------------------------------------------
_BODY_NU, _BODY_NV = 64, 39   # around x along (poles separate)
_WING_NS, _WING_NC = 25, 9    # span x chord
_TAIL_NS, _TAIL_NC = 11, 7


def _body_rest() -> np.ndarray:
    xs = np.linspace(-1.0, 1.0, _BODY_NV + 2)[1:-1]
    x = xs * _BODY_LEN / 2
    # fuller at the front (the head end), tapering to the tail
    r = _BODY_R * np.sqrt(1 - xs ** 2) * (1 + 0.18 * xs)
    a = np.linspace(0, 2 * np.pi, _BODY_NU, endpoint=False)
    ring = np.stack([np.zeros_like(a), np.cos(a), np.sin(a)], axis=1)
    pts = (x[:, None, None] * np.array([1.0, 0, 0]) + r[:, None, None] * ring[None]).reshape(-1, 3)
    poles = np.array([[-_BODY_LEN / 2, 0, 0], [_BODY_LEN / 2, 0, 0]])
    return np.concatenate([pts, poles])


def _body_faces() -> tuple[np.ndarray, np.ndarray]:
    quads = _grid_faces(_BODY_NU, _BODY_NV, wrap_u=True)
    n = _BODY_NU * _BODY_NV
    back, front = n, n + 1
    tris = [(back, (u + 1) % _BODY_NU, u) for u in range(_BODY_NU)]
    last = (_BODY_NV - 1) * _BODY_NU
    tris += [(front, last + u, last + (u + 1) % _BODY_NU) for u in range(_BODY_NU)]
    counts = np.concatenate([np.full(len(quads), 4), np.full(len(tris), 3)])
    return counts, np.concatenate([quads.reshape(-1), np.array(tris, np.int64).reshape(-1)])


def _wing_rest() -> np.ndarray:
    """Right wing in local space, (NS*NC, 3): span along +Z, chord along X."""
    s = np.linspace(0, 1, _WING_NS)
    c = np.linspace(0, 1, _WING_NC)
    S, C = np.meshgrid(s, c, indexing="xy")  # (NC, NS): index = chord * NS + span
    chord = _WING_CHORD * (1 - 0.55 * S)
    lead = 2.5 - 1.5 * S ** 2
    x = lead - C * chord
    y = 0.35 * np.sin(np.pi * C) * (1 - S)    # a little camber
    z = _WING_ROOT + _WING_SPAN * S
    return np.stack([x, y, z], axis=-1).reshape(-1, 3)


def _tail_rest() -> np.ndarray:
    s = np.linspace(0, 1, _TAIL_NS)   # along -X
    c = np.linspace(-1, 1, _TAIL_NC)  # across
    S, C = np.meshgrid(s, c, indexing="xy")
    x = -_BODY_LEN / 2 + 1.0 - 7.0 * S
    z = C * (0.8 + 3.2 * S)
    y = 0.3 + 0.6 * S
    return np.stack([x, y, z], axis=-1).reshape(-1, 3)


@lru_cache(maxsize=1)
def bird_mesh() -> BirdMesh:
    """The bird's topology (cached; arrays are read-only)."""
    bc, bi = _body_faces()
    wq = _grid_faces(_WING_NS, _WING_NC)
    tq = _grid_faces(_TAIL_NS, _TAIL_NC)
    counts = (bc, np.full(len(wq), 4), np.full(len(wq), 4), np.full(len(tq), 4))
    # the left wing is mirrored: reverse the quads to keep the winding consistent
    indices = (bi, wq.reshape(-1), wq[:, ::-1].reshape(-1), tq.reshape(-1))
    sizes = [len(_body_rest()), _WING_NS * _WING_NC, _WING_NS * _WING_NC, _TAIL_NS * _TAIL_NC]
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    from ..export.motion import triangulate

    tris = np.concatenate([triangulate(c, i) + o for c, i, o in zip(counts, indices, offsets[:-1])])
    tail_tip = offsets[3] + (_TAIL_NC // 2) * _TAIL_NS + (_TAIL_NS - 1)
    for a in (tris, offsets, *counts, *indices):
        a.setflags(write=False)
    return BirdMesh(triangles=tris, face_counts=counts, face_indices=indices, offsets=offsets,
                    tail_vertex=int(tail_tip))


@lru_cache(maxsize=1)
def _rest():
    return _body_rest(), _wing_rest(), _tail_rest()


# -- motion ------------------------------------------------------------------------------
def _seconds(time_code: float) -> float:
    return (float(time_code) - FIRST_FRAME) / FPS


def _path(u: float) -> np.ndarray:
    """Flight path position at normalised time u (0..1 over DURATION)."""
    phi = -1.2 + 2.4 * u + 0.3 * math.sin(2 * math.pi * u)
    r = 95.0
    x = r * math.sin(phi)
    z = r * (1 - math.cos(phi)) - 30.0
    d = min(max((u - 0.45) / 0.55, 0.0), 1.0)
    y = 40.0 + 12.0 * math.sin(2 * math.pi * u) - 90.0 * d * d * (3 - 2 * d)
    return np.array([x, y, z])


def _frame(s: float):
    """(position, rotation 3x3 with columns forward/up/right) at s seconds."""
    u = s / DURATION
    e = 1e-4
    p = _path(u)
    v = (_path(u + e) - _path(u - e)) / (2 * e * DURATION)
    acc = (_path(u + e) - 2 * p + _path(u - e)) / (e * DURATION) ** 2
    f = v / np.linalg.norm(v)
    up_ref = np.array([0.0, 1.0, 0.0])
    r0 = np.cross(f, up_ref)
    r0 /= np.linalg.norm(r0)
    u0 = np.cross(r0, f)
    # bank into the turn: tilt the up vector toward the horizontal acceleration
    lateral = float(np.dot(acc, r0))
    bank = math.atan2(lateral, _G)
    bank = max(min(bank, math.radians(40)), math.radians(-40))
    up = math.cos(bank) * u0 + math.sin(bank) * r0
    right = np.cross(f, up)
    return p, np.stack([f, up, right], axis=1)


def _rot_x(angle: np.ndarray) -> np.ndarray:
    """Rotations about local X, angle of shape (K,) -> (K, 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros((len(angle), 3, 3))
    m[:, 0, 0] = 1
    m[:, 1, 1] = c
    m[:, 1, 2] = -s
    m[:, 2, 1] = s
    m[:, 2, 2] = c
    return m


def _local_points(s: float) -> np.ndarray:
    body, wing, tail = _rest()
    phase = 2 * math.pi * _FLAP_HZ * s
    bob = np.array([0.0, 0.35 * math.sin(phase + math.pi), 0.0])
    out = [body + bob]
    span = (wing[:, 2] - _WING_ROOT) / _WING_SPAN
    hinge = np.array([0.0, 0.8, _WING_ROOT])
    for side in (-1.0, 1.0):
        w = wing.copy()
        w[:, 2] *= side  # -1: left wing (local -Z), +1: right
        # the angle grows along the span (a bend) and lags toward the tip
        ang = _FLAP_AMP * (0.7 + 0.5 * span) * np.sin(phase - 0.6 * span)
        # rotation about X at the hinge; positive angle lifts the right wing, mirrored for the left
        rel = w - hinge * np.array([1, 1, side])
        rot = _rot_x(ang * side)
        w = np.einsum("kij,kj->ki", rot, rel) + hinge * np.array([1, 1, side]) + bob
        out.insert(1 if side < 0 else 2, w)
    out_sorted = [out[0], out[1], out[2]]
    t = tail.copy()
    ts = np.clip((-t[:, 0] - (_BODY_LEN / 2 - 1.0)) / 7.0, 0, 1)
    t[:, 1] += 1.4 * ts ** 2 * math.sin(phase + math.pi / 2)
    return np.concatenate(out_sorted + [t + bob])


def bird_points(time_code: float) -> np.ndarray:
    """World positions of every bird vertex at ``time_code`` (frames; fractional allowed), (N, 3) float64.

    The order is that of :data:`PRIMS` (see :attr:`BirdMesh.offsets`).
    """
    s = _seconds(time_code)
    p, rot = _frame(s)
    return _local_points(s) @ rot.T + p


def bird_velocities(time_code: float, *, h: float = 1e-4) -> np.ndarray:
    """World velocities (N, 3) in units per second at ``time_code`` (symmetric difference, step h frames)."""
    return (bird_points(time_code + h) - bird_points(time_code - h)) / (2 * h / FPS)


def camera_matrix(time_code: float) -> np.ndarray:
    """The camera's 4x4 column-vector local-to-world matrix at ``time_code`` (looks down its local -Z)."""
    s = _seconds(time_code)
    p, rot = _frame(s)
    centre = p
    right = rot[:, 2]
    eye = centre - _CAM_DIST * right
    back = eye - centre
    back /= np.linalg.norm(back)          # camera +Z points away from the subject
    x = np.cross(np.array([0.0, 1.0, 0.0]), back)
    x /= np.linalg.norm(x)
    y = np.cross(back, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, back, eye
    return m


#: camera lens (mm), as authored on /camera
CAMERA_LENS = {"focalLength": 35.0, "horizontalAperture": 36.0, "verticalAperture": 20.25,
               "clippingRange": (1.0, 2000.0)}


def write_bird_scene(path, *, frames: int = FRAMES, preroll: int = 0, samples_per_frame: int = 1) -> Path:
    """Write the bird scene to a USD file (``.usda``/``.usdc``/``.usd``) atomically; returns its path.

    Points of the four prims are time-sampled at frames ``1 - preroll..frames``
    (world space, no xform animation), the camera's ``xformOp:transform``
    likewise.  ``preroll`` frames of flight before frame 1 let a history
    window start with the bird's wake already in it; the stage's start time
    code is then ``1 - preroll``.  ``samples_per_frame`` > 1 writes that many
    time samples per frame (time codes ``f + s / samples_per_frame``, the last
    frame whole), as a DCC baking geometry at substeps does, so an export at
    those substeps needs no interpolation between frames.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    frames = int(frames)
    preroll = int(preroll)
    if frames < 2:
        raise ValueError("the bird scene needs at least 2 frames")
    if preroll < 0:
        raise ValueError("the bird scene's preroll must be >= 0 frames")
    spf = int(samples_per_frame)
    if spf < 1:
        raise ValueError("the bird scene needs at least 1 sample per frame")
    mesh = bird_mesh()
    layer_fmt = path.suffix
    stage = Usd.Stage.CreateInMemory("bird" + (layer_fmt if layer_fmt in (".usda", ".usdc") else ".usda"))
    stage.SetTimeCodesPerSecond(FPS)
    stage.SetFramesPerSecond(FPS)
    stage.SetStartTimeCode(FIRST_FRAME - preroll)
    stage.SetEndTimeCode(FIRST_FRAME + frames - 1)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, METERS_PER_UNIT)
    root = UsdGeom.Xform.Define(stage, "/bird")
    stage.SetDefaultPrim(root.GetPrim())
    meshes = []
    for p, counts, idx in zip(PRIMS, mesh.face_counts, mesh.face_indices):
        m = UsdGeom.Mesh.Define(stage, p)
        m.CreateFaceVertexCountsAttr().Set(Vt.IntArray([int(c) for c in counts]))
        m.CreateFaceVertexIndicesAttr().Set(Vt.IntArray([int(i) for i in idx]))
        m.CreateSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
        m.CreateDoubleSidedAttr().Set(True)
        meshes.append((m, m.CreatePointsAttr(), m.CreateExtentAttr()))
    cam = UsdGeom.Camera.Define(stage, CAMERA)
    cam.CreateFocalLengthAttr().Set(CAMERA_LENS["focalLength"])
    cam.CreateHorizontalApertureAttr().Set(CAMERA_LENS["horizontalAperture"])
    cam.CreateVerticalApertureAttr().Set(CAMERA_LENS["verticalAperture"])
    cam.CreateClippingRangeAttr().Set(Gf.Vec2f(*CAMERA_LENS["clippingRange"]))
    cam_op = cam.AddTransformOp()
    n_codes = (frames + preroll - 1) * spf + 1
    for f in (FIRST_FRAME - preroll) + np.arange(n_codes) / spf:
        f = float(f)
        pts = bird_points(f)
        for (m, attr, ext), a, b in zip(meshes, mesh.offsets[:-1], mesh.offsets[1:]):
            sub = pts[a:b]
            attr.Set(Vt.Vec3fArray.FromNumpy(sub.astype(np.float32)), f)
            lo, hi = sub.min(axis=0), sub.max(axis=0)
            ext.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]), f)
        cam_op.Set(Gf.Matrix4d(camera_matrix(f).T.tolist()), f)
    text_or_layer = stage.GetRootLayer()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix or ".usda", dir=path.parent)
    os.close(fd)
    try:
        if not text_or_layer.Export(tmp):
            raise OSError(f"USD could not write {tmp}")
        publish(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path

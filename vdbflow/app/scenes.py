"""The demo scenes: a procedural, deterministic flapping bird and its tracking camera, in two shots.

Owns the analytic motion (:func:`bird_points`, :func:`camera_matrix`,
:func:`emitter_paths`, :func:`bird_motion` for an export without USD, defined at *any* time code, so tests can compare
against the exact motion), the fixed topology (:func:`bird_mesh`) and
:func:`write_bird_scene`, which writes a shot to USD.  No ``pxr`` import at
module level: the USD writing imports it lazily.

The bird (world units; Y up; local +X forward, +Y up, +Z right): a body (a
spindle of revolution) with a head and a beak, two wings (thin surfaces, 12
units of span each, with a slight dihedral, that flap about the body axis
with a spanwise bend) and a fanned tail that bobs; 3 367 vertices in four
prims ``/bird/body`` (body, head and beak), ``/bird/wing_l``, ``/bird/wing_r``,
``/bird/tail``, baked in world space.  6 s at 24 fps, frames 1..144 (time
code ``tc`` is ``(tc - 1) / 24`` s into the flight).

Three shots (:data:`SHOTS`):

* ``"flap"`` (the default, the thesis's subject as artists animate it): the
  glide shot's flight and tracking camera (translation only, here looking up
  by 4 degrees), but the bird flaps hard, 2.5 times a second with 44 degrees
  of amplitude, so each wing tip's screen path spans 44-79 % of the
  image height in every flap: a trail that is its emitter's path is a steep
  wave, which no stroke carried with the camera can hold.
* ``"glide"`` (the thesis's setting): the bird flies a gentle
  path along +X at 56 units/s, flapping at 1.25 Hz, so each wing tip draws a
  gentle wave 45 units long in the air.  The camera, 60 units to the bird's
  right and 14 degrees below it looking up, is orthogonal to the flight and
  tracks it by translation only (its orientation never changes).  Relative to
  the camera the bird keeps moving on all three axes: a weave of 3 units
  along the flight, a bob of 1.5 units and a drift in depth of 6 units; the
  far (left) wing passes behind the body twice in each flap.
* ``"banking"`` (the harder shot): a curved arc about 178 units across and 61
  deep that climbs, then dives about 90 units in the last half, banking into
  the turn, flapping at 3 Hz; the camera, 60 units away on the line of the
  banked left wing, rotates to track it, so both wings' planes stay edge-on
  and the far (right) wing is hidden behind the body for much of the clip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..core.errors import VdbflowError
from ..core.files import replacing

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

#: the key frame's contrails and the part of the bird that emits each (see :attr:`BirdMesh.tips`)
CONTRAILS = {"contrail_wing_l": "wing_l", "contrail_wing_r": "wing_r", "contrail_tail": "tail"}


class SceneError(VdbflowError):
    """The demo scene was asked for a shot or a setting it does not have."""


@dataclass(frozen=True)
class Shot:
    """One shot of the demo: how the bird flaps and how the camera follows it."""

    name: str
    flap_hz: float
    flap_amp: float  # radians at mid-span
    dihedral: float  # radians, the wings' rest angle above the horizontal
    title: str


SHOTS = {
    "flap": Shot(
        "flap",
        2.5,
        math.radians(44.0),
        math.radians(6.0),
        "a hard-flapping flight along +X, the camera orthogonal to it, tracking by translation",
    ),
    "glide": Shot(
        "glide",
        1.25,
        math.radians(32.0),
        math.radians(6.0),
        "a gentle flight along +X, the camera orthogonal to it, tracking by translation",
    ),
    "banking": Shot(
        "banking",
        3.0,
        math.radians(34.0),
        0.0,
        "a banked, diving arc, the camera rotating to track it from the bird's left",
    ),
}
DEFAULT_SHOT = "flap"


def get_shot(name: str | Shot = DEFAULT_SHOT) -> Shot:
    """The :class:`Shot` named ``name`` (a Shot passes through); :class:`SceneError` for unknown names."""
    if isinstance(name, Shot):
        return name
    try:
        return SHOTS[str(name)]
    except KeyError:
        raise SceneError(f"the demo has no shot {name!r}; it has {', '.join(SHOTS)}") from None


_BODY_LEN = 14.0
_BODY_R = 3.0
_HEAD_R = 2.3
_HEAD_AT = np.array([7.4, 1.5, 0.0])
_BEAK_LEN = 3.6
_WING_ROOT = 2.0
_WING_SPAN = 12.0
_WING_CHORD = 6.0
_CAM_DIST = 60.0
_G = 60.0  # "gravity" of the banking rule, in world units / s^2
# the glide shot
_GLIDE_SPEED = 56.0
_GLIDE_PITCH = math.radians(14.0)  # the camera looks up at the bird by this much
_GLIDE_LEAD = np.array([-8.0, 2.5, 0.0])  # the camera aims behind and above the bird: room for the wake
#: the shots whose camera tracks the glide path by translation only: (pitch up, aim relative to the track);
#: the flap shot's looks up less and aims lower (its wing tips sweep about 20 units up and down)
_TRACKING = {"glide": (_GLIDE_PITCH, _GLIDE_LEAD), "flap": (math.radians(4.0), np.array([-8.0, 1.0, 0.0]))}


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
    tips : dict
        ``{"wing_l", "wing_r", "tail"}`` -> the vertex (global index) that emits
        each contrail: the trailing corner of each wing tip, the tail's tip.
    """

    triangles: np.ndarray
    face_counts: tuple
    face_indices: tuple
    offsets: np.ndarray
    tail_vertex: int
    tips: dict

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
_BODY_NU, _BODY_NV = 64, 39  # around x along (poles separate)
_HEAD_NU, _HEAD_NV = 24, 11
_BEAK_NU, _BEAK_NV = 16, 4
_WING_NS, _WING_NC = 25, 9  # span x chord
_TAIL_NS, _TAIL_NC = 11, 7


def _revolved(
    x: np.ndarray, r: np.ndarray, nu: int, poles, *, centre=(0.0, 0.0, 0.0), squash: float = 1.0
) -> np.ndarray:
    """Rings of radius ``r`` at positions ``x`` along local X (nu points each, y scaled by ``squash``),
    then the two poles (back, front), all moved by ``centre``: (len(x) * nu + 2, 3)."""
    a = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    ring = np.stack([np.zeros_like(a), np.cos(a) * squash, np.sin(a)], axis=1)
    pts = (x[:, None, None] * np.array([1.0, 0, 0]) + r[:, None, None] * ring[None]).reshape(-1, 3)
    return np.concatenate([pts, np.asarray(poles, dtype=np.float64)]) + centre


def _revolved_faces(nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    quads = _grid_faces(nu, nv, wrap_u=True)
    n = nu * nv
    back, front = n, n + 1
    tris = [(back, (u + 1) % nu, u) for u in range(nu)]
    last = (nv - 1) * nu
    tris += [(front, last + u, last + (u + 1) % nu) for u in range(nu)]
    counts = np.concatenate([np.full(len(quads), 4), np.full(len(tris), 3)])
    return counts, np.concatenate([quads.reshape(-1), np.array(tris, np.int64).reshape(-1)])


def _body_rest() -> np.ndarray:
    """Body (a spindle, fuller at the chest), head (a sphere) and beak (a cone), one prim."""
    xs = np.linspace(-1.0, 1.0, _BODY_NV + 2)[1:-1]
    r = _BODY_R * np.sqrt(1 - xs**2) * (1 + 0.22 * xs)
    body = _revolved(xs * _BODY_LEN / 2, r, _BODY_NU, [[-_BODY_LEN / 2, 0, 0], [_BODY_LEN / 2, 0, 0]])
    hs = np.linspace(-1.0, 1.0, _HEAD_NV + 2)[1:-1]
    head = _revolved(
        hs * _HEAD_R, _HEAD_R * np.sqrt(1 - hs**2), _HEAD_NU, [[-_HEAD_R, 0, 0], [_HEAD_R, 0, 0]], centre=_HEAD_AT
    )
    bx = np.linspace(0.0, _BEAK_LEN, _BEAK_NV)
    beak = _revolved(
        bx,
        0.85 * (1 - bx / _BEAK_LEN) + 0.05,
        _BEAK_NU,
        [[0.0, 0, 0], [_BEAK_LEN + 0.4, -0.3, 0]],
        squash=0.7,
        centre=_HEAD_AT + [_HEAD_R * 0.8, -0.35, 0.0],
    )
    return np.concatenate([body, head, beak])


def _body_faces() -> tuple[np.ndarray, np.ndarray]:
    counts, idx, o = [], [], 0
    for nu, nv in ((_BODY_NU, _BODY_NV), (_HEAD_NU, _HEAD_NV), (_BEAK_NU, _BEAK_NV)):
        c, i = _revolved_faces(nu, nv)
        counts.append(c)
        idx.append(i + o)
        o += nu * nv + 2
    return np.concatenate(counts), np.concatenate(idx)


def _wing_rest() -> np.ndarray:
    """Right wing in local space, (NS*NC, 3): span along +Z, chord along X."""
    s = np.linspace(0, 1, _WING_NS)
    c = np.linspace(0, 1, _WING_NC)
    S, C = np.meshgrid(s, c, indexing="xy")  # (NC, NS): index = chord * NS + span
    chord = _WING_CHORD * (1 - 0.55 * S)
    lead = 2.5 - 1.5 * S**2
    x = lead - C * chord
    y = 0.35 * np.sin(np.pi * C) * (1 - S)  # a little camber
    z = _WING_ROOT + _WING_SPAN * S
    return np.stack([x, y, z], axis=-1).reshape(-1, 3)


def _tail_rest() -> np.ndarray:
    s = np.linspace(0, 1, _TAIL_NS)  # along -X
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
    wing_tip = (_WING_NC - 1) * _WING_NS + (_WING_NS - 1)  # trailing edge, outermost span station
    tips = {"wing_l": int(offsets[1] + wing_tip), "wing_r": int(offsets[2] + wing_tip), "tail": int(tail_tip)}
    for a in (tris, offsets, *counts, *indices):
        a.setflags(write=False)
    return BirdMesh(
        triangles=tris, face_counts=counts, face_indices=indices, offsets=offsets, tail_vertex=int(tail_tip), tips=tips
    )


@lru_cache(maxsize=1)
def _rest():
    return _body_rest(), _wing_rest(), _tail_rest()


# -- motion ------------------------------------------------------------------------------
def _seconds(time_code: float) -> float:
    return (float(time_code) - FIRST_FRAME) / FPS


def _banking_path(u: float) -> np.ndarray:
    """The banking shot's flight path position at normalised time u (0..1 over DURATION)."""
    phi = -1.2 + 2.4 * u + 0.3 * math.sin(2 * math.pi * u)
    r = 95.0
    x = r * math.sin(phi)
    z = r * (1 - math.cos(phi)) - 30.0
    d = min(max((u - 0.45) / 0.55, 0.0), 1.0)
    y = 40.0 + 12.0 * math.sin(2 * math.pi * u) - 90.0 * d * d * (3 - 2 * d)
    return np.array([x, y, z])


def _glide_track(s: float) -> np.ndarray:
    """The glide shot's gentle path, which the camera follows (seconds -> position)."""
    w = math.pi * s / DURATION
    return np.array([_GLIDE_SPEED * (s - DURATION / 2), 40.0 + 8.0 * math.sin(w), -6.0 * math.sin(w)])


def _glide_path(u: float) -> np.ndarray:
    """The bird in the glide shot: the camera's track plus its own motion relative to the camera."""
    s = u * DURATION
    rel = np.array(
        [
            3.0 * math.sin(2 * math.pi * s / 4.0 + 0.4),  # weave along the flight
            1.5 * math.sin(2 * math.pi * s / 2.4 + 0.5),  # bob
            6.0 * math.sin(2 * math.pi * s / 6.0 + 0.7),
        ]
    )  # drift in depth
    return _glide_track(s) + rel


def _frame(s: float, sh: Shot):
    """(position, rotation 3x3 with columns forward/up/right) at s seconds."""
    tracked = sh.name in _TRACKING
    path = _glide_path if tracked else _banking_path
    max_bank = math.radians(12.0 if tracked else 40.0)
    u = s / DURATION
    e = 1e-4
    p = path(u)
    v = (path(u + e) - path(u - e)) / (2 * e * DURATION)
    acc = (path(u + e) - 2 * p + path(u - e)) / (e * DURATION) ** 2
    f = v / np.linalg.norm(v)
    up_ref = np.array([0.0, 1.0, 0.0])
    r0 = np.cross(f, up_ref)
    r0 /= np.linalg.norm(r0)
    u0 = np.cross(r0, f)
    # bank into the turn: tilt the up vector toward the horizontal acceleration
    lateral = float(np.dot(acc, r0))
    bank = math.atan2(lateral, _G)
    bank = max(min(bank, max_bank), -max_bank)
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


def _local_points(s: float, sh: Shot) -> np.ndarray:
    body, wing, tail = _rest()
    phase = 2 * math.pi * sh.flap_hz * s
    bob = np.array([0.0, 0.35 * math.sin(phase + math.pi), 0.0])
    out = [body + bob]
    span = (wing[:, 2] - _WING_ROOT) / _WING_SPAN
    hinge = np.array([0.0, 0.8, _WING_ROOT])
    for side in (-1.0, 1.0):
        w = wing.copy()
        w[:, 2] *= side  # -1: left wing (local -Z), +1: right
        # the angle grows along the span (a bend) and lags toward the tip
        ang = sh.dihedral + sh.flap_amp * (0.7 + 0.5 * span) * np.sin(phase - 0.6 * span)
        # rotation about X at the hinge; positive angle lifts the right wing, mirrored for the left
        rel = w - hinge * np.array([1, 1, side])
        rot = _rot_x(ang * side)
        out.append(np.einsum("kij,kj->ki", rot, rel) + hinge * np.array([1, 1, side]) + bob)
    t = tail.copy()
    ts = np.clip((-t[:, 0] - (_BODY_LEN / 2 - 1.0)) / 7.0, 0, 1)
    t[:, 1] += 1.4 * ts**2 * math.sin(phase + math.pi / 2)
    return np.concatenate(out + [t + bob])


def bird_points(time_code: float, shot: str | Shot = DEFAULT_SHOT) -> np.ndarray:
    """World positions of every bird vertex at ``time_code`` (frames; fractional allowed), (N, 3) float64.

    The order is that of :data:`PRIMS` (see :attr:`BirdMesh.offsets`); ``shot`` names the shot (:data:`SHOTS`).
    """
    sh = get_shot(shot)
    s = _seconds(time_code)
    p, rot = _frame(s, sh)
    return _local_points(s, sh) @ rot.T + p


def bird_velocities(time_code: float, shot: str | Shot = DEFAULT_SHOT, *, h: float = 1e-4) -> np.ndarray:
    """World velocities (N, 3) in units per second at ``time_code`` (symmetric difference, step h frames)."""
    return (bird_points(time_code + h, shot) - bird_points(time_code - h, shot)) / (2 * h / FPS)


def bird_motion(first: float, last: float, substeps: int, shot: str | Shot = DEFAULT_SHOT):
    """The bird's analytic vertex positions at every substep of frames ``first`` .. ``last``
    (:func:`vdbflow.export.velocity.substep_time_codes`) as a :class:`~vdbflow.export.motion.MeshMotion`
    with the bird's prims, for :func:`vdbflow.export_motion` without USD.

    Returns
    -------
    (MeshMotion, ndarray of shape (S, N, 3))
        The motion and the positions it holds, one row a substep time code.
    """
    from ..export.motion import array_motion
    from ..export.velocity import substep_time_codes

    mesh = bird_mesh()
    tcs = substep_time_codes(first, last, substeps)
    pts = np.stack([bird_points(tc, shot) for tc in tcs])
    owner = np.searchsorted(mesh.offsets, mesh.triangles[:, 0], side="right") - 1
    motion = array_motion(
        tcs,
        pts,
        mesh.triangles,
        fps=FPS,
        prim_names=PRIMS,
        prim_point_counts=np.diff(mesh.offsets),
        prim_triangle_counts=np.bincount(owner, minlength=len(PRIMS)),
    )
    return motion, pts


def emitter_paths(first: float, last: float, shot: str | Shot = DEFAULT_SHOT, *, samples_per_frame: int = 10) -> dict:
    """Where each contrail's emitter was from frame ``first`` to ``last``, for :mod:`vdbflow.app.metrics`.

    Returns ``{contrail name: (times in seconds (T,), world positions (T, 3))}``
    for the strokes of :data:`CONTRAILS`, sampled ``samples_per_frame`` times a frame.  The times are
    on a result's clock, ``frame / FPS`` (an :class:`~vdbflow.io.result.AdvectResult`'s ``times``, which
    the metrics compare them with), not the scene's own seconds from :data:`FIRST_FRAME`.
    """
    n = int(round((float(last) - float(first)) * samples_per_frame)) + 1
    if n < 2:
        raise SceneError(f"emitter paths need last > first, got {first:g}..{last:g}")
    tcs = np.linspace(float(first), float(last), n)
    tips = bird_mesh().tips
    idx = [tips[part] for part in CONTRAILS.values()]
    pts = np.stack([bird_points(t, shot)[idx] for t in tcs])
    secs = tcs / FPS
    return {name: (secs, pts[:, k]) for k, name in enumerate(CONTRAILS)}


def camera_matrix(time_code: float, shot: str | Shot = DEFAULT_SHOT) -> np.ndarray:
    """The camera's 4x4 column-vector local-to-world matrix at ``time_code`` (looks down its local -Z)."""
    sh = get_shot(shot)
    s = _seconds(time_code)
    m = np.eye(4)
    if sh.name in _TRACKING:
        # fixed orientation: looking along -Z, tilted up by the pitch; only the position moves
        pitch, lead = _TRACKING[sh.name]
        c, si = math.cos(pitch), math.sin(pitch)
        back = np.array([0.0, -si, c])
        m[:3, 0], m[:3, 1], m[:3, 2] = [1.0, 0.0, 0.0], [0.0, c, si], back
        m[:3, 3] = _glide_track(s) + lead + _CAM_DIST * back
        return m
    p, rot = _frame(s, sh)
    centre = p
    right = rot[:, 2]
    eye = centre - _CAM_DIST * right
    back = eye - centre
    back /= np.linalg.norm(back)  # camera +Z points away from the subject
    x = np.cross(np.array([0.0, 1.0, 0.0]), back)
    x /= np.linalg.norm(x)
    y = np.cross(back, x)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, back, eye
    return m


#: camera lens (mm), as authored on /camera
CAMERA_LENS = {
    "focalLength": 35.0,
    "horizontalAperture": 36.0,
    "verticalAperture": 20.25,
    "clippingRange": (1.0, 2000.0),
}


def scene_camera(time_code: float, shot: str | Shot = DEFAULT_SHOT):
    """The shot's camera at ``time_code`` from its analytic track (defined at any time code): the
    :class:`~vdbflow.core.camera.Camera` the scene authors on :data:`CAMERA`."""
    from ..core.camera import Camera

    lens = CAMERA_LENS
    return Camera(
        camera_matrix(time_code, shot),
        focal_length=lens["focalLength"],
        horizontal_aperture=lens["horizontalAperture"],
        vertical_aperture=lens["verticalAperture"],
        clipping_range=lens["clippingRange"],
    )


def write_bird_scene(
    path, *, frames: int = FRAMES, preroll: int = 0, samples_per_frame: int = 1, shot: str | Shot = DEFAULT_SHOT
) -> Path:
    """Write a shot of the bird scene to a USD file (``.usda``/``.usdc``/``.usd``) atomically; returns its path.

    Points of the four prims are time-sampled at frames ``1 - preroll..frames``
    (world space, no xform animation), the camera's ``xformOp:transform``
    likewise.  ``preroll`` frames of flight before frame 1 let a history
    window start with the bird's wake already in it; the stage's start time
    code is then ``1 - preroll``.  ``samples_per_frame`` > 1 writes that many
    time samples per frame (time codes ``f + s / samples_per_frame``, the last
    frame whole), as a DCC baking geometry at substeps does, so an export at
    those substeps needs no interpolation between frames.
    """
    from pxr import Gf, Usd, UsdGeom, Vt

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
    sh = get_shot(shot)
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
        pts = bird_points(f, sh)
        for (_m, attr, ext), a, b in zip(meshes, mesh.offsets[:-1], mesh.offsets[1:]):
            sub = pts[a:b]
            attr.Set(Vt.Vec3fArray.FromNumpy(sub.astype(np.float32)), f)
            lo, hi = sub.min(axis=0), sub.max(axis=0)
            ext.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]), f)
        cam_op.Set(Gf.Matrix4d(camera_matrix(f, sh).T.tolist()), f)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path, suffix=path.suffix or ".usda") as tmp:  # USD picks the format by the suffix
        if not stage.GetRootLayer().Export(tmp):
            raise OSError(f"USD could not write {tmp}")
    return path

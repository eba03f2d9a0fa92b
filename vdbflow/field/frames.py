"""Reference frames for advection: the world, a camera, or any moving xform.

This module owns

* :class:`Frame` -- a moving frame given by its local-to-world matrix ``F(t)``
  (4x4, column vectors, as :class:`~vdbflow.CameraTrack` stores it), with its
  inverse and its rigid velocity field ``v_F(x, t) = dF/dt F^-1 x``;
* :func:`as_frame` -- what ``frame=`` arguments accept: ``None`` or
  ``"world"`` (the fixed world, returned as None), a :class:`Frame`, a
  :class:`~vdbflow.CameraTrack`, or a callable ``time -> 4x4``;
* :func:`frame_relative` -- a world-velocity grid made relative to a frame
  (``v - v_F`` at each active voxel centre, at the grid's time).

Derivatives.  For a :class:`~vdbflow.CameraTrack` the derivative is analytic
for its interpolation (rotation by slerp, scale and position linear between
samples): exact up to rounding inside each interval; at a sample time it is
one-sided (``side=+1`` or ``-1``, the interval the integration step lies in)
or the mean of both sides (``side=0``).  For a callable the derivative is a
finite difference with step ``step`` (default 1e-5 s): central
(``side=0``, error ``step**2 / 6 |F'''|``) or the second-order one-sided
formula toward the side asked for (error ``step**2 / 3 |F'''|``), plus a
rounding error of about ``1e-16 |F| / step`` -- about 1e-11 world units per
second per world unit of position for the default step.

Equations (DESIGN.md, "Reference frames"): a point's frame coordinates
``x_f`` follow ``dx_f/dt = L(t)^-1 (v(F x_f, t) - v_F(F x_f, t))`` where ``L``
is the linear part of ``F`` (its rotation for a rigid frame).
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.camera import CameraTrack, polar_decomposition
from ..core.errors import FrameError
from ..core.grid import SparseGrid
from ..core.arrays import frozen
from ..core.limits import check_allocation

__all__ = ["Frame", "as_frame", "frame_relative", "FrameError"]


#: how many (time, side) states of a camera track a Frame memoises
_STATES = 65536
#: the format of the states a Frame keeps between processes (:meth:`Frame.save_states`)
_KEPT_FORMAT = 1
#: the stage maps of at most this many (transform, reference time) pairs are kept, the newest
_KEPT_CONTEXTS = 8
#: the most track frames' states a folder keeps (the least recently used go first; the folder's
#: other files, ``vdbflow advect``'s kept cameras, are the camera memo's own and not counted)
_KEPT_FILES = 32
#: the names of the states files (:meth:`Frame.states_file`)
_KEPT_NAME = r"frame-[0-9a-f]{32}\.npz"


def _checked(m, what: str, t: float) -> np.ndarray:
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise FrameError(f"{what}: the matrix at t={t:.9g} s must be a finite 4x4, got shape {a.shape}")
    if not np.allclose(a[3], (0.0, 0.0, 0.0, 1.0)):
        raise FrameError(f"{what}: the matrix at t={t:.9g} s is not affine (last row must be 0 0 0 1)")
    if not abs(np.linalg.det(a[:3, :3])) > 1e-300:
        raise FrameError(f"{what}: the matrix at t={t:.9g} s is singular")
    return a


def _inv3(m: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 matrix by its adjugate (no LAPACK call: cheap, and no thread contention).

    The rows' cross products are written out on Python floats, each component the two products and
    the difference ``np.cross`` computes (bit for bit its values, at a tenth of its cost)."""
    (a, b, c), (d, e, f), (g, h, i) = m[:3, :3].tolist()
    adj = np.array(
        [
            [e * i - f * h, h * c - i * b, b * f - c * e],
            [f * g - d * i, i * a - g * c, c * d - a * f],
            [d * h - e * g, g * b - h * a, a * e - b * d],
        ]
    )
    return adj / float(np.dot(m[0], adj[:, 0]))


def affine_inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of an affine 4x4 (last row 0 0 0 1)."""
    out = np.eye(4)
    li = _inv3(m[:3, :3])
    out[:3, :3] = li
    out[:3, 3] = -li @ m[:3, 3]
    return out


def _rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """The rotation by the rotation vector ``v`` (Rodrigues)."""
    a = float(np.sqrt(v @ v))
    K = _skew(v)
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + (np.sin(a) / a) * K + ((1 - np.cos(a)) / (a * a)) * (K @ K)


def _matrix_rotvec(r: np.ndarray) -> np.ndarray:
    """The rotation vector of the rotation matrix ``r`` (the inverse of :func:`_rotvec_matrix`):
    its unit quaternion by Shepperd's choice of the largest component, then ``2 atan2(|xyz|, w)``
    along ``xyz``.  Agrees with ``scipy.spatial.transform.Rotation.from_matrix(r).as_rotvec()`` to
    1e-14 (``tests/test_frames.py``), without importing it (0.15-0.2 s of a new process's CPU)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    i = int(np.argmax([r[0, 0], r[1, 1], r[2, 2], tr]))
    q = np.empty(4)  # x, y, z, w
    if i == 3:
        q[:3] = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
        q[3] = 1.0 + tr
    else:
        j, k = (i + 1) % 3, (i + 2) % 3
        q[i] = 1.0 - tr + 2.0 * r[i, i]
        q[j] = r[j, i] + r[i, j]
        q[k] = r[k, i] + r[i, k]
        q[3] = r[k, j] - r[j, k]
    q /= np.sqrt(q @ q)
    if q[3] < 0:
        q = -q
    s = float(np.sqrt(q[:3] @ q[:3]))
    a = 2.0 * math.atan2(s, q[3])
    scale = 2.0 + a * a / 12.0 + 7.0 * a**4 / 2880.0 if a <= 1e-3 else a / math.sin(a / 2.0)
    return scale * q[:3]


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@functools.lru_cache(maxsize=4)
def _code_digest(frames_file: str, camera_file: str, versions: str) -> bytes | None:
    """The digest of the code that makes a track frame's kept states (this module's and the camera's
    sources, read once per process) and of the versions given; None when a source cannot be read."""
    import hashlib

    h = hashlib.sha256(versions.encode())
    try:  # this module's code and the camera's (its polar decomposition makes the states)
        h.update(Path(frames_file).read_bytes())
        h.update(Path(camera_file).read_bytes())
    except OSError:
        return None
    return h.digest()


#: a camera track's digest (:func:`_track_digest`) while the track lives: --watch keeps its track
#: and makes a new Frame of it each run
_TRACK_DIGESTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _fill(memo: dict, items) -> None:
    """``memo.setdefault(k, v)`` for each ``(k, v)`` of ``items`` (keys unique: a kept file's, written
    from dicts): into an empty memo at once (``dict.update``), else one by one, so that a key ``memo``
    holds already keeps its value."""
    if not memo:
        memo.update(items)
        return
    for k, v in items:
        memo.setdefault(k, v)


def _track_digest(track: CameraTrack) -> bytes:
    """The sha256 of a camera track's times and camera-to-world matrices, once per track (frozen)."""
    d = _TRACK_DIGESTS.get(track)
    if d is None:
        import hashlib

        h = hashlib.sha256(np.ascontiguousarray(track.times).tobytes())
        h.update(track.stacked()["matrices"].tobytes())  # (C-contiguous: the stack of the matrices)
        d = _TRACK_DIGESTS[track] = h.digest()
    return d


@dataclass(frozen=True, eq=False)
class Frame:
    """A moving reference frame (frozen).

    Build with :meth:`from_track` or :meth:`from_callable` (or :func:`as_frame`).

    Attributes
    ----------
    name : str
        What the frame is (a prim path, ``"camera"``); used in messages and to
        check a camera-relative cache against the frame it is relative to.
    step : float
        Finite-difference step in seconds (callable frames only).
    span : (float, float) or None
        The times the callable's motion is sampled over (None: unbounded); at its
        ends ``side=0`` takes the inner side, as for a track.
    """

    name: str
    _matrix: object = field(repr=False)
    _track: CameraTrack | None = field(default=None, repr=False)
    step: float = 1e-5
    span: tuple | None = None
    _intervals: dict = field(default_factory=dict, repr=False, compare=False)
    _means: dict = field(default_factory=dict, repr=False, compare=False)
    _states: dict = field(default_factory=dict, repr=False, compare=False)
    _maps: dict = field(default_factory=dict, repr=False, compare=False)
    _kept: dict = field(default_factory=dict, repr=False, compare=False)

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_track(cls, track: CameraTrack, *, name: str = "camera") -> "Frame":
        """The frame of an animated camera (its camera-to-world matrices)."""
        if not isinstance(track, CameraTrack):
            raise FrameError(f"from_track needs a CameraTrack, got {type(track).__name__}")
        return cls(name=str(name), _matrix=None, _track=track)

    @classmethod
    def from_callable(cls, matrix, *, name: str = "frame", step: float = 1e-5, span=None) -> "Frame":
        """A frame from ``matrix(time_seconds) -> (4, 4)`` local-to-world (column vectors);
        ``span = (first, last)``: the times its motion is defined over (it holds outside)."""
        if not callable(matrix):
            raise FrameError(f"a frame needs a callable time -> 4x4, got {type(matrix).__name__}")
        step = float(step)
        if not (np.isfinite(step) and step > 0):
            raise FrameError(f"the finite-difference step must be a positive number of seconds, got {step!r}")
        if span is not None:
            span = tuple(float(x) for x in span)
            if len(span) != 2 or not all(np.isfinite(span)) or span[1] < span[0]:
                raise FrameError(f"span must be (first, last) times in seconds, got {span!r}")
        return cls(name=str(name), _matrix=matrix, step=step, span=span)

    def __getstate__(self) -> dict:
        # the memos are rebuilt where the frame is used (a Dask worker need not receive them)
        return {**self.__dict__, "_intervals": {}, "_means": {}, "_states": {}, "_maps": {}, "_kept": {}}

    # -- states kept between processes ------------------------------------------------------
    def states_file(self, folder) -> Path | None:
        """Where :meth:`save_states` keeps a camera track's states in ``folder``: named by a digest of
        the track's times and matrices, this module's and :mod:`vdbflow.core.camera`'s code, numpy's and
        scipy's versions and vdbflow's version (None: not a track, or the source cannot be read)."""
        if self._track is None:
            return None
        import hashlib

        import scipy

        from .. import __version__
        from ..core import camera as _camera_module

        versions = f"{_KEPT_FORMAT} {__version__} numpy {np.__version__} scipy {scipy.__version__}"
        code = _code_digest(__file__, _camera_module.__file__, versions)
        if code is None:  # no source to key on (a frozen install): nothing is kept
            return None
        h = hashlib.sha256(code)
        h.update(_track_digest(self._track))
        return Path(folder) / f"frame-{h.hexdigest()[:32]}.npz"

    def load_states(self, folder) -> bool:
        """Take the states a process kept in ``folder`` (:meth:`save_states`): the track's ``(F, D)``
        per time and side and the kernel's stage maps, the values computed there, so bit for bit
        what this process would compute.  False when there are none (or the file is unreadable)."""
        import io
        import zipfile

        path = self.states_file(folder)
        if path is None:
            return False
        if self._kept.get("loaded") == path:  # a --watch run again: this object holds them already
            return True
        try:
            with np.load(io.BytesIO(path.read_bytes()), allow_pickle=False) as z:
                a = {k: z[k] for k in z.files}
            wt, wi, F, D = a["at_t"], a["at_i"].astype(np.int64), a["at_F"], a["at_D"]
            kt, ks, kw = a["key_t"], a["key_side"].astype(np.int64), a["key_at"].astype(np.int64)
            ct, cw = a["ctx_t_ref"], a["ctx_W"]
            mt, ms, mc, rows = a["map_t"], a["map_side"].astype(np.int64), a["map_ctx"].astype(np.int64), a["map_rows"]
            if F.shape != (len(wt), 4, 4) or D.shape != F.shape or rows.shape != (len(mt), STAGE_FLOATS):
                return False
            if (
                len(kw)
                and not 0 <= kw.min() <= kw.max() < len(wt)
                or len(mc)
                and not 0 <= mc.min() <= mc.max() < len(ct)
            ):
                return False
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return False
        F.setflags(write=False)
        D.setflags(write=False)
        rows.setflags(write=False)
        vals = list(zip(F, D))  # (each a read-only view of its row)
        # a state or map this object holds already is kept (_fill)
        at = zip(zip(itertools.repeat("at"), wt.tolist(), wi.tolist()), vals)
        keyed = zip(zip(kt.tolist(), ks.tolist()), map(vals.__getitem__, kw.tolist()))
        _fill(self._states, itertools.chain(at, keyed))
        ctxs = [(np.ascontiguousarray(w).tobytes(), float(t)) for w, t in zip(cw, ct)]
        by_ctx = [[] for _ in ctxs]
        for c, item in zip(mc.tolist(), zip(zip(mt.tolist(), ms.tolist()), rows)):
            by_ctx[c].append(item)
        for c, items in zip(ctxs, by_ctx):
            if items:
                _fill(self._maps.setdefault(c, {}), items)
        self._kept["count"] = self._kept_count()
        self._kept["loaded"] = path
        try:
            os.utime(path)  # recently used (save_states prunes the least recently used)
        except OSError:
            pass
        return True

    def _kept_count(self) -> int:
        return len(self._states) + sum(len(m) for m in self._maps.values())

    def save_states(self, folder) -> bool:
        """Keep this track frame's states and stage maps in ``folder`` for a later process
        (:meth:`load_states`), written whole or not at all; nothing when none were added since they
        were loaded.  False when nothing was written (also on a read-only or full disk).  The folder
        keeps the states of the :data:`_KEPT_FILES` tracks last used (saved or loaded)."""
        from ..core.arrays import write_npz
        from ..core.files import prune_files, replacing

        if self._kept_count() == self._kept.get("count", 0):  # nothing added since they were loaded
            return False
        path = self.states_file(folder)
        if path is None:
            return False
        at = [(k, v) for k, v in self._states.items() if k[0] == "at"]
        index = {id(v): j for j, (_, v) in enumerate(at)}
        keys = [(k, index[id(v)]) for k, v in self._states.items() if k[0] != "at" and id(v) in index]
        ctxs = list(self._maps)[-_KEPT_CONTEXTS:]  # the newest (a run makes its own after those it loaded)
        maps = [(c, k, row) for c, m in enumerate(ctxs) for k, row in self._maps[m].items()]
        arrays = {
            "at_t": np.array([k[1] for k, _ in at], dtype=np.float64),
            "at_i": np.array([k[2] for k, _ in at], dtype=np.int64),
            "at_F": np.array([v[0] for _, v in at], dtype=np.float64).reshape(-1, 4, 4),
            "at_D": np.array([v[1] for _, v in at], dtype=np.float64).reshape(-1, 4, 4),
            "key_t": np.array([k[0] for k, _ in keys], dtype=np.float64),
            "key_side": np.array([k[1] for k, _ in keys], dtype=np.int64),
            "key_at": np.array([j for _, j in keys], dtype=np.int64),
            "ctx_W": np.array([np.frombuffer(c[0], dtype=np.float64) for c in ctxs]).reshape(-1, 16),
            "ctx_t_ref": np.array([c[1] for c in ctxs], dtype=np.float64),
            "map_t": np.array([k[0] for _, k, _ in maps], dtype=np.float64),
            "map_side": np.array([k[1] for _, k, _ in maps], dtype=np.int64),
            "map_ctx": np.array([c for c, _, _ in maps], dtype=np.int64),
            "map_rows": np.array([r for _, _, r in maps], dtype=np.float64).reshape(-1, STAGE_FLOATS),
        }
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with replacing(path) as tmp:
                # stored, not deflated: every later process reads it (the demo's 1431-camera track:
                # 2.6 MB instead of 0.26 MB, its np.load 7.2 -> 4.6 ms)
                write_npz(tmp, arrays, deflate=False)
        except OSError:
            return False
        prune_files(path.parent, _KEPT_NAME, max_count=_KEPT_FILES, keep=path)
        self._kept["count"] = self._kept_count()
        return True

    # -- values ------------------------------------------------------------------------------
    def matrix(self, t: float) -> np.ndarray:
        """``F(t)``, the local-to-world 4x4 at ``t`` seconds."""
        t = float(t)
        if self._track is not None:
            return self._track_state(t, 0)[0]
        return _checked(self._matrix(t), f"frame {self.name!r}", t)

    def inverse(self, t: float) -> np.ndarray:
        """``F(t)^-1``, world-to-local."""
        return affine_inverse(self.matrix(t))

    def velocity_matrix(self, t: float, *, side: int = 0) -> np.ndarray:
        """``D(t) = dF/dt F(t)^-1`` (4x4, last row zero): ``v_F(x) = D[:3, :3] x + D[:3, 3]``.

        ``side`` picks the derivative at a kink (a camera sample time): +1 from the
        right, -1 from the left, 0 their mean (central difference for a callable;
        a track's first and last samples take their inner side).  Before the first
        and after the last sample of a track the camera holds: zero.
        """
        t = float(t)
        if side not in (-1, 0, 1):
            raise FrameError(f"side must be -1, 0 or +1, got {side!r}")
        if self._track is not None:
            if side == 0:
                ts = self._track.times
                tol = 1e-9 * max(1.0, ts[-1] - ts[0])
                if abs(t - ts[0]) <= tol:  # the first / last sample: the inner side
                    return self._track_velocity(t, 1)
                if abs(t - ts[-1]) <= tol:
                    return self._track_velocity(t, -1)
                # the mean of the two sides, made once per time (read-only, as the sides' own are: the
                # lazy window asks for every substep of its chains again)
                got = self._means.get(t)
                if got is None:
                    if len(self._means) >= _STATES:
                        self._means.clear()
                    got = self._means[t] = frozen(0.5 * (self._track_velocity(t, -1) + self._track_velocity(t, 1)))
                return got
            return self._track_velocity(t, side)
        h = self.step
        if side == 0 and self.span is not None:
            lo, hi = self.span
            tol = 1e-9 * max(1.0, hi - lo)
            if abs(t - lo) <= tol:
                side = 1
            elif abs(t - hi) <= tol:
                side = -1
        if side == 0:
            dF = (self.matrix(t + h) - self.matrix(t - h)) / (2 * h)
        else:
            s = float(side)
            dF = s * (-3.0 * self.matrix(t) + 4.0 * self.matrix(t + s * h) - self.matrix(t + 2 * s * h)) / (2 * h)
        D = dF @ self.inverse(t)
        D[3] = 0.0
        return D

    def _track_velocity(self, t: float, side: int) -> np.ndarray:
        return self._track_state(t, side)[1]

    def _track_interval(self, i: int):
        """The pieces of interval ``[ts[i-1], ts[i]]`` of the track's interpolation (memoised)."""
        got = self._intervals.get(i)
        if got is None:
            ts, cams = self._track.times, self._track.cameras
            ma, mb = cams[i - 1].camera_to_world, cams[i].camera_to_world
            ra, sa = self._polar(i - 1)
            rb, sb = self._polar(i)
            w = _matrix_rotvec(ra.T @ rb)  # body-frame rotation over the interval
            got = (float(ts[i - 1]), float(ts[i] - ts[i - 1]), ra, sa, sb, w, ma[:3, 3], mb[:3, 3])
            self._intervals[i] = got
        return got

    def _polar(self, j: int):
        """The polar decomposition of camera ``j``'s linear part (memoised: two intervals share it)."""
        got = self._intervals.get(("polar", j))
        if got is None:
            m3 = self._track.cameras[j].camera_to_world[:3, :3]
            got = self._intervals[("polar", j)] = tuple(frozen(a) for a in polar_decomposition(m3))
        return got

    def _track_state(self, t: float, side: int):
        """``(F(t), D(t))`` of the track, read-only, memoised per ``(t, side)`` (an advection asks
        for the same substep and stage times many times; at most :data:`_STATES` are kept)."""
        key = (float(t), int(side))
        got = self._states.get(key)
        if got is None:
            if len(self._states) >= _STATES:
                self._states.clear()
            # the state depends on the time and the interval the side points into: both sides of
            # a time inside an interval share it (a mid-stage's side 0 asks for both)
            where = self._track_where(*key)
            got = self._states.get(where)
            if got is None:
                got = self._states[where] = tuple(frozen(a) for a in self._track_state_of(*key))
            self._states[key] = got
        return got

    def _track_where(self, t: float, side: int) -> tuple:
        """``("at", t, i)``: the time (snapped to a sample within rounding) and the track's interval
        ``[ts[i-1], ts[i]]`` that ``side`` points into; ``i`` 0 before the track (or a track of one
        sample), ``len(ts)`` after it."""
        ts = self._track.times
        if len(ts) < 2:
            return ("at", t, 0)
        # a time within rounding of a sample is that sample (stage times are sums of steps)
        j = int(np.searchsorted(ts, t))  # the nearest sample (the earlier of two as near, as argmin)
        if j == len(ts) or (j > 0 and t - ts[j - 1] <= ts[j] - t):
            j -= 1
        if abs(ts[j] - t) <= 1e-9 * max(1.0, ts[-1] - ts[0]):
            t = float(ts[j])
        if t < ts[0] or (t == ts[0] and side < 0):  # before the track: it holds its first sample
            return ("at", t, 0)
        if t > ts[-1] or (t == ts[-1] and side > 0):  # after it: the last
            return ("at", t, len(ts))
        return ("at", t, min(max(int(np.searchsorted(ts, t, side="right" if side > 0 else "left")), 1), len(ts) - 1))

    def _track_state_of(self, t: float, side: int):
        """``(F(t), D(t))`` of the track: CameraTrack's interpolation (slerp, linear scale and
        position) and its analytic derivative from the interval ``side`` points into."""
        return self._track_state_at(*self._track_where(float(t), int(side)))

    def _track_state_at(self, _at: str, t: float, i: int):
        """:meth:`_track_state_of` at a time and interval of :meth:`_track_where`."""
        ts, cams = self._track.times, self._track.cameras
        if i == 0:  # before the track: it holds its first sample
            return np.array(cams[0].camera_to_world), np.zeros((4, 4))
        if i == len(ts):  # after it: the last
            return np.array(cams[-1].camera_to_world), np.zeros((4, 4))
        # the interval [ts[i-1], ts[i]]
        ta, T, ra, sa, sb, w, pa, pb = self._track_interval(i)
        f = min(max((t - ta) / T, 0.0), 1.0)
        rf = ra @ _rotvec_matrix(f * w)
        sf = (1 - f) * sa + f * sb
        F = np.eye(4)
        F[:3, :3] = rf @ sf
        F[:3, 3] = (1 - f) * pa + f * pb
        dL = (rf @ _skew(w) @ sf + rf @ (sb - sa)) / T
        D = np.zeros((4, 4))
        D[:3, :3] = dL @ _inv3(F[:3, :3])
        D[:3, 3] = (pb - pa) / T - D[:3, :3] @ F[:3, 3]
        return F, D

    def rigid_velocity(self, xyz_ws, t: float, *, side: int = 0) -> np.ndarray:
        """``v_F(x, t)`` (N, 3): the world velocity of points rigidly attached to the frame."""
        D = self.velocity_matrix(t, side=side)
        x = np.asarray(xyz_ws, dtype=np.float64)
        return x @ D[:3, :3].T + D[:3, 3]

    def motion(self, t_from: float, t_to: float) -> np.ndarray:
        """``F(t_to) F(t_from)^-1``: where the frame carries a world point between the two times."""
        return self.matrix(t_to) @ self.inverse(t_from)

    def __repr__(self) -> str:
        kind = "camera track" if self._track is not None else "callable"
        return f"Frame({self.name!r}, {kind})"


def as_frame(frame, *, name: str | None = None) -> Frame | None:
    """The :class:`Frame` a ``frame=`` argument names; None for the world.

    Accepts None or ``"world"``, a :class:`Frame`, a :class:`~vdbflow.CameraTrack`
    (its camera-to-world matrices) or a callable ``time_seconds -> (4, 4)``.
    """
    if frame is None or (isinstance(frame, str) and frame == "world"):
        return None
    if isinstance(frame, Frame):
        return frame
    if isinstance(frame, CameraTrack):
        return Frame.from_track(frame, name=name or "camera")
    if isinstance(frame, str):
        raise FrameError(
            f"unknown frame {frame!r}: give 'world', a CameraTrack, a Frame or a callable "
            "time -> 4x4 (a USD prim is read with vdbflow.adapters.usd.camera.read_usd_frame)"
        )
    if callable(frame):
        return Frame.from_callable(frame, name=name or "frame")
    raise FrameError(
        f"a frame must be None, 'world', a Frame, a CameraTrack or a callable time -> 4x4, got {type(frame).__name__}"
    )


def frame_relative(grid: SparseGrid, frame: Frame, time: float) -> SparseGrid:
    """``grid`` (world velocity) made relative to ``frame`` at ``time``: ``v - v_F`` at
    every active voxel centre (tiles are expanded first; inactive voxels keep their value).

    This is what a ``--camera-relative`` export stores for a camera that only
    translates; for a rotating frame the export subtracts ``v_F`` at the surface
    point each voxel's value came from, which differs by ``|omega| x`` that offset.
    """
    if not isinstance(grid, SparseGrid) or grid.components != 3:
        raise FrameError("frame_relative needs a 3-vector SparseGrid")
    g = grid.expand_tiles()
    D = frame.velocity_matrix(time, side=0)
    tr = g.transform
    # v_F at index position i: D_l (A i + o) + d = (D_l A) i + (D_l o + d)
    Vi = D[:3, :3] @ tr.linear
    vo = D[:3, :3] @ tr.translation + D[:3, 3]
    # per leaf origin plus per voxel offset: a broadcast sum, no gather over the active voxels
    L = len(g.leaf_origins)
    check_allocation(L * 512 * 3 * 8, f"making grid {grid.name!r} relative to frame {frame.name!r}")
    md = dict(g.metadata)
    md["vdbflow_relative_to"] = frame.name
    if not np.any(Vi):  # a frame that only translates: one velocity for every voxel
        rel = (g.leaf_values.astype(np.float64) - vo).astype(g.dtype)
        vals = np.where(g.leaf_masks[..., None], rel, g.leaf_values)
        return g.replace(leaf_values=vals, metadata=md)
    r = np.arange(8.0)
    off = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1) @ Vi.T  # (8, 8, 8, 3)
    base = g.leaf_origins.astype(np.float64) @ Vi.T + vo  # (L, 3)
    vf = base[:, None, None, None, :] + off[None]
    vf *= g.leaf_masks[..., None]  # inactive voxels keep their value
    vals = (g.leaf_values.astype(np.float64) - vf).astype(g.dtype)
    return g.replace(leaf_values=vals, metadata=md)


# ----------------------------------------------------------------------------------------
# what the RK kernel needs: per-stage affine maps
# ----------------------------------------------------------------------------------------
#: floats per stage in :func:`stage_maps`: G (3x4), G_l^-1 (3x3), K (3x4)
STAGE_FLOATS = 33


def stage_maps(frame: Frame, transform, t_ref: float, times, sides) -> np.ndarray:
    """The kernel's per-stage maps of a frame, shape (K, 33) float64.

    The integrator's state ``y`` is the index position the point would have if
    the frame were frozen at ``t_ref``: at time ``t`` its index position is
    ``G(t) y`` with ``G = W H(t) W^-1`` (``W`` world-to-index, ``H(t) = F(t)
    F(t_ref)^-1``), and ``dy/dt = G_l^-1 (A^-1 u)`` (``u`` the relative world
    velocity, ``A`` the transform's linear part).  Where there is no velocity and
    the point must stay put in the world, ``dy/dt = K [y, 1]`` with
    ``K = -G_l^-1 dG/dt``.  Row ``k`` holds, at ``times[k]`` (derivative from
    ``sides[k]``), ``G`` (3x4, row-major), ``G_l^-1`` (3x3) and ``K`` (3x4).
    """
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    sides = np.broadcast_to(np.asarray(sides, dtype=np.int64), times.shape)
    Wi = transform.matrix
    # the rows are kept with the frame, per transform and t_ref: a later advection through the same
    # frame (``vdbflow advect --watch``'s next run) asks for the same stage times again
    ctx = (np.ascontiguousarray(Wi, np.float64).tobytes(), float(t_ref))
    memo = frame._maps.get(ctx)
    if memo is None:
        if len(frame._maps) >= 64:
            frame._maps.clear()
        memo = frame._maps[ctx] = {}
    keys = list(zip(times.tolist(), sides.tolist()))  # (float(t), int(side)) of each
    got = list(map(memo.get, keys))
    if all(row is not None for row in got):  # every row kept (a process that loaded them): one copy
        return np.array(got, dtype=np.float64).reshape(len(times), STAGE_FLOATS)
    W = F0i = None
    out = np.empty((len(times), STAGE_FLOATS))
    for k, key in enumerate(keys):
        t, sd = key
        row = memo.get(key)
        if row is None:
            if W is None:
                W, F0i = affine_inverse(Wi), frame.inverse(t_ref)
            Ft = frame.matrix(t)
            G = W @ Ft @ F0i @ Wi
            D = frame.velocity_matrix(t, side=int(sd))
            dG = W @ D @ Wi @ G  # d/dt (W F F0^-1 W^-1) = W D F F0^-1 W^-1
            Gli = _inv3(G[:3, :3])
            K = -Gli @ dG[:3, :]
            if len(memo) >= _STATES:
                memo.clear()
            row = memo[key] = frozen(np.concatenate([G[:3, :].ravel(), Gli.ravel(), K.ravel()]))
        out[k] = row
    return out


def world_motions(frame: Frame, t_ref: float, times) -> np.ndarray:
    """``H(t) = F(t) F(t_ref)^-1`` at each of ``times``, shape (K, 4, 4)."""
    F0i = frame.inverse(t_ref)
    return np.stack([frame.matrix(t) @ F0i for t in np.asarray(times, dtype=np.float64).reshape(-1)])

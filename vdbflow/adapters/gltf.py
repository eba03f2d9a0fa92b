"""glTF adapter: skinned, animated glTF 2.0 characters (``.glb`` / ``.gltf``) read with ``pygltflib``.

Owns :class:`GltfScene` (the node hierarchy, clips, skins and morph targets, evaluated at any time)
and :func:`import_gltf` (a USD stage of baked, time-sampled mesh points that ``vdbflow export`` reads).

* Animation: every channel of the clip (``translation``, ``rotation``, ``scale``, ``weights``) with
  ``LINEAR`` (rotations by normalised quaternion slerp), ``STEP`` and ``CUBICSPLINE`` (Hermite with the
  key interval's tangents) sampling, clamped outside the clip's keys, as the glTF 2.0 spec says.
* Skinning: linear blend skinning with every ``JOINTS_n`` / ``WEIGHTS_n`` set; a joint's matrix is its
  world matrix times its inverse bind matrix, and the transform of the skinned mesh's own node is
  ignored (spec 3.7.3). Rows partly NaN, infinite or negative are refused; rows that do not sum to
  one are normalised; rows with no weight at all (all zero, or all NaN as some exporters write them)
  are refused unless ``repair_weights`` (then they copy the weights of the nearest vertex that has some). Every message names the file, the mesh and the count.
* Morph targets: ``POSITION`` displacements weighted by the clip's ``weights`` channel, else the node's
  or the mesh's default weights.
* Units: glTF is metres, Y up, seconds; the stage says so (``metersPerUnit = 1``, ``upAxis = Y``).
  Frame ``f`` is clip time ``(f - first) / fps`` seconds.
* Camera (optional, glTF characters rarely carry the shot's): ``camera="side"`` adds ``/camera``, a
  level camera looking at the character from its side -- across its direction of travel, or, for a
  clip that stays in place, across the longest horizontal axis of its first pose -- that follows the
  centre of its bounds (averaged over a second, so a wing beat does not shake it) at a distance that
  keeps the bounds of every frame in view (:func:`side_camera`); a
  :class:`~vdbflow.core.camera.Camera` is written as it is.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.deps import require, require_pxr
from ..core.errors import ExportError
from ..core.files import publish
from ..core.limits import check_allocation

_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NORM = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}


def _pygltflib():
    return require("pygltflib", "reading glTF")


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, np.float64) / (np.linalg.norm(q) or 1.0)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _slerp(a, b, s):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + s * (b - a)
    else:
        th = math.acos(min(d, 1.0))
        q = (math.sin((1 - s) * th) * a + math.sin(s * th) * b) / math.sin(th)
    return q / np.linalg.norm(q)


@dataclass(frozen=True)
class _Sampler:
    times: np.ndarray  # (K,)
    values: np.ndarray  # (K, C), or (3K, C) for CUBICSPLINE (in-tangent, value, out-tangent)
    interpolation: str

    def at(self, t: float, *, rotation: bool = False) -> np.ndarray:
        ts = self.times
        cubic = self.interpolation == "CUBICSPLINE"
        val = (lambda k: self.values[3 * k + 1]) if cubic else (lambda k: self.values[k])
        if t <= ts[0] or len(ts) == 1:
            out = val(0)
        elif t >= ts[-1]:
            out = val(len(ts) - 1)
        else:
            k = int(np.searchsorted(ts, t, side="right")) - 1
            t0, t1 = ts[k], ts[k + 1]
            s = (t - t0) / (t1 - t0)
            if self.interpolation == "STEP":
                out = val(k)
            elif cubic:
                dt = t1 - t0
                v0, b0 = self.values[3 * k + 1], self.values[3 * k + 2]
                v1, a1 = self.values[3 * (k + 1) + 1], self.values[3 * (k + 1)]
                s2, s3 = s * s, s * s * s
                out = (
                    (2 * s3 - 3 * s2 + 1) * v0
                    + (s3 - 2 * s2 + s) * dt * b0
                    + (-2 * s3 + 3 * s2) * v1
                    + (s3 - s2) * dt * a1
                )
            elif rotation:
                out = _slerp(val(k), val(k + 1), s)
            else:
                out = (1 - s) * val(k) + s * val(k + 1)
        out = np.asarray(out, np.float64)
        if rotation:
            out = out / (np.linalg.norm(out) or 1.0)
        return out


@dataclass(frozen=True)
class _Primitive:
    mesh: str
    node: int
    skin: int | None
    points: np.ndarray  # (N, 3) bind-pose positions
    triangles: np.ndarray  # (T, 3)
    joints: np.ndarray  # (N, J) skin-joint slots
    weights: np.ndarray  # (N, J)
    targets: np.ndarray  # (M, N, 3) morph-target displacements
    default_weights: np.ndarray  # (M,)
    mesh_index: int


class GltfScene:
    """A glTF file's nodes, clips, skins and meshes, evaluated at any clip time (seconds).

    Parameters
    ----------
    path : path
        ``.glb`` or ``.gltf`` (external buffers next to it are read by pygltflib).
    repair_weights : bool, keyword-only
        Give vertices whose skin weights are all zero the weights of their nearest weighted
        neighbour instead of refusing the file.
    """

    def __init__(self, path, *, repair_weights: bool = False):
        pg = _pygltflib()
        self.path = Path(path)
        if not self.path.is_file():
            raise ExportError(f"{self.path}: no such glTF file")
        try:
            g = pg.GLTF2().load(str(self.path))
        except Exception as exc:  # pygltflib raises many kinds on bad input
            raise ExportError(f"{self.path}: not a readable glTF 2.0 file ({type(exc).__name__}: {exc})") from None
        if g is None:
            raise ExportError(f"{self.path}: not a readable glTF 2.0 file")
        self.g = g
        self._blobs: dict[int, bytes] = {}
        self.repaired = 0
        n = len(g.nodes)
        self.parent = np.full(n, -1, np.int64)
        for i, node in enumerate(g.nodes):
            for c in node.children or []:
                self.parent[c] = i
        self.names = [node.name or f"node{i}" for i, node in enumerate(g.nodes)]
        self._rest = [self._rest_trs(node) for node in g.nodes]
        self.clips = {(a.name or f"clip{i}"): i for i, a in enumerate(g.animations or [])}
        self.primitives = self._read_primitives(repair_weights)
        self._ibm = {i: self._inverse_binds(i) for i in range(len(g.skins or []))}
        self._clip = None
        self._channels: list = []

    # -- file access ---------------------------------------------------------------------------
    def _err(self, what: str) -> ExportError:
        return ExportError(f"{self.path}: {what}")

    def _buffer(self, i: int) -> bytes:
        if i not in self._blobs:
            b = self.g.buffers[i]
            data = None
            if b.uri is None:
                data = self.g.binary_blob()
            else:
                try:
                    data = self.g.get_data_from_buffer_uri(b.uri)
                except Exception:  # noqa: BLE001
                    p = self.path.parent / b.uri
                    data = p.read_bytes() if p.is_file() else None
            if data is None:
                raise self._err(f"buffer {i} has no data")
            self._blobs[i] = bytes(data)
        return self._blobs[i]

    def accessor(self, index: int) -> np.ndarray:
        """Accessor ``index`` as an array (count, components); normalised integers become 0..1 floats."""
        try:
            acc = self.g.accessors[index]
        except (IndexError, TypeError):
            raise self._err(f"no accessor {index}") from None
        comps = _COMPONENTS.get(acc.type)
        dt = _DTYPES.get(acc.componentType)
        if comps is None or dt is None:
            raise self._err(f"accessor {index} has an unknown type {acc.type}/{acc.componentType}")
        count = int(acc.count)
        check_allocation(count * comps * 8, f"{self.path}: accessor {index}")
        out = np.zeros((count, comps), dt)
        if acc.bufferView is not None:
            view = self.g.bufferViews[acc.bufferView]
            data = self._buffer(view.buffer)
            item = np.dtype(dt).itemsize * comps
            stride = view.byteStride or item
            start = (view.byteOffset or 0) + (acc.byteOffset or 0)
            end = start + stride * (count - 1) + item if count else start
            if end > len(data) or end > (view.byteOffset or 0) + view.byteLength:
                raise self._err(f"accessor {index} reads past the end of its buffer")
            raw = np.frombuffer(data, np.uint8, count=end - start, offset=start)
            if stride == item:
                out = raw.view(dt).reshape(count, comps).copy()
            else:
                rows = np.lib.stride_tricks.as_strided(raw, (count, item), (stride, 1))
                out = np.ascontiguousarray(rows).view(dt).reshape(count, comps)
        if acc.sparse is not None and acc.sparse.count:
            sp = acc.sparse
            iv, vv = self.g.bufferViews[sp.indices.bufferView], self.g.bufferViews[sp.values.bufferView]
            idt = _DTYPES[sp.indices.componentType]
            ib = self._buffer(iv.buffer)
            idx = np.frombuffer(ib, idt, count=sp.count, offset=(iv.byteOffset or 0) + (sp.indices.byteOffset or 0))
            vb = self._buffer(vv.buffer)
            vals = np.frombuffer(
                vb, dt, count=sp.count * comps, offset=(vv.byteOffset or 0) + (sp.values.byteOffset or 0)
            ).reshape(-1, comps)
            if len(idx) and int(idx.max()) >= count:
                raise self._err(f"sparse accessor {index} indexes past its count")
            out = out.copy()
            out[idx.astype(np.int64)] = vals
        if acc.normalized and acc.componentType in _NORM:
            return np.maximum(out.astype(np.float64) / _NORM[acc.componentType], -1.0)
        return out.astype(np.float64) if dt == np.float32 else out

    # -- nodes -----------------------------------------------------------------------------------
    @staticmethod
    def _rest_trs(node):
        if node.matrix is not None and list(node.matrix) != [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]:
            return np.array(node.matrix, np.float64).reshape(4, 4).T  # column-major in the file
        t = np.array(node.translation if node.translation is not None else [0, 0, 0], np.float64)
        r = np.array(node.rotation if node.rotation is not None else [0, 0, 0, 1], np.float64)
        s = np.array(node.scale if node.scale is not None else [1, 1, 1], np.float64)
        return (t, r, s)

    def use_clip(self, clip: str | None) -> float:
        """Select the clip whose channels animate the nodes (None: the rest pose); returns its length (s)."""
        if clip is None:
            self._clip, self._channels = None, []
            return 0.0
        if clip not in self.clips:
            have = ", ".join(repr(c) for c in self.clips) or "none"
            raise self._err(f"no animation clip {clip!r} (clips: {have})")
        anim = self.g.animations[self.clips[clip]]
        chans = []
        end = 0.0
        for c in anim.channels:
            if c.target.node is None:
                continue
            smp = anim.samplers[c.sampler]
            times = self.accessor(smp.input)[:, 0].astype(np.float64)
            vals = self.accessor(smp.output).astype(np.float64)
            interp = smp.interpolation or "LINEAR"
            if interp not in ("LINEAR", "STEP", "CUBICSPLINE"):
                raise self._err(f"clip {clip!r}: unknown interpolation {interp!r}")
            if len(times) == 0 or not np.isfinite(times).all() or np.any(np.diff(times) <= 0):
                raise self._err(
                    f"clip {clip!r}: key times of node {self.names[c.target.node]!r} are not increasing finite seconds"
                )
            if not np.isfinite(vals).all():
                raise self._err(f"clip {clip!r}: non-finite key values on node {self.names[c.target.node]!r}")
            if c.target.path == "weights":
                per = len(vals) // (len(times) * (3 if interp == "CUBICSPLINE" else 1))
                vals = vals.reshape(-1, per)
            chans.append((c.target.node, c.target.path, _Sampler(times, vals, interp)))
            end = max(end, float(times[-1]))
        self._clip, self._channels = clip, chans
        return end

    def local_matrices(self, t: float) -> np.ndarray:
        """(nodes, 4, 4) local matrices at clip time ``t`` (seconds), column vectors."""
        trs = [
            r if isinstance(r, np.ndarray) and r.shape == (4, 4) else [r[0].copy(), r[1].copy(), r[2].copy()]
            for r in self._rest
        ]
        for node, path, smp in self._channels:
            if isinstance(trs[node], np.ndarray):
                continue  # a node with a matrix is not animated (spec)
            if path == "translation":
                trs[node][0] = smp.at(t)
            elif path == "rotation":
                trs[node][1] = smp.at(t, rotation=True)
            elif path == "scale":
                trs[node][2] = smp.at(t)
        out = np.zeros((len(trs), 4, 4))
        for i, r in enumerate(trs):
            if isinstance(r, np.ndarray):
                out[i] = r
            else:
                out[i, :3, :3] = _quat_matrix(r[1]) * r[2][None, :]
                out[i, :3, 3] = r[0]
                out[i, 3, 3] = 1.0
        return out

    def world_matrices(self, t: float) -> np.ndarray:
        """(nodes, 4, 4) world matrices at clip time ``t``."""
        local = self.local_matrices(t)
        world = np.zeros_like(local)
        done = np.zeros(len(local), bool)

        def solve(i):
            chain = []
            while i >= 0 and not done[i]:
                chain.append(i)
                i = int(self.parent[i])
            for j in reversed(chain):
                p = int(self.parent[j])
                world[j] = local[j] if p < 0 else world[p] @ local[j]
                done[j] = True

        for i in range(len(local)):
            solve(i)
        return world

    def node_position(self, name: str, t: float) -> np.ndarray:
        """World position (3,) of the node called ``name`` at clip time ``t``."""
        if name not in self.names:
            raise self._err(f"no node called {name!r}")
        return self.world_matrices(t)[self.names.index(name)][:3, 3].copy()

    # -- meshes ----------------------------------------------------------------------------------
    def _inverse_binds(self, skin: int) -> np.ndarray:
        s = self.g.skins[skin]
        n = len(s.joints)
        if s.inverseBindMatrices is None:
            return np.tile(np.eye(4), (n, 1, 1))
        m = self.accessor(s.inverseBindMatrices)
        if len(m) != n:
            raise self._err(f"skin {skin}: {len(m)} inverse bind matrices for {n} joints")
        m = m.reshape(n, 4, 4).transpose(0, 2, 1)
        if not np.isfinite(m).all():
            raise self._err(f"skin {skin}: non-finite inverse bind matrices")
        return m

    def _read_primitives(self, repair: bool) -> list[_Primitive]:
        out = []
        for ni, node in enumerate(self.g.nodes):
            if node.mesh is None:
                continue
            mesh = self.g.meshes[node.mesh]
            mname = mesh.name or f"mesh{node.mesh}"
            for pi, prim in enumerate(mesh.primitives):
                label = f"mesh {mname!r} primitive {pi}"
                if prim.mode not in (None, 4):
                    raise self._err(f"{label}: only triangle primitives are read (mode {prim.mode})")
                a = prim.attributes
                if a.POSITION is None:
                    raise self._err(f"{label}: no POSITION")
                pts = self.accessor(a.POSITION)[:, :3].astype(np.float64)
                n = len(pts)
                if not np.isfinite(pts).all():
                    raise self._err(f"{label}: non-finite positions")
                tri = (
                    self.accessor(prim.indices)[:, 0].astype(np.int64)
                    if prim.indices is not None
                    else np.arange(n, dtype=np.int64)
                )
                if len(tri) % 3 or (len(tri) and (tri.min() < 0 or tri.max() >= n)):
                    raise self._err(f"{label}: triangle indices are not triples inside 0..{n - 1}")
                joints, weights = (
                    self._skin_weights(a, n, label, repair)
                    if node.skin is not None
                    else (np.zeros((n, 0), np.int64), np.zeros((n, 0)))
                )
                targets = []
                for tg in prim.targets or []:
                    pos = tg.get("POSITION") if isinstance(tg, dict) else getattr(tg, "POSITION", None)
                    targets.append(self.accessor(pos)[:, :3] if pos is not None else np.zeros((n, 3)))
                tg_arr = np.stack(targets) if targets else np.zeros((0, n, 3))
                if tg_arr.shape[1:] != (n, 3) or not np.isfinite(tg_arr).all():
                    raise self._err(f"{label}: morph targets do not match its {n} positions or are not finite")
                dw = getattr(node, "weights", None) if getattr(node, "weights", None) is not None else mesh.weights
                dw = np.array(dw if dw is not None else [0.0] * len(targets), np.float64)
                out.append(
                    _Primitive(mname, ni, node.skin, pts, tri.reshape(-1, 3), joints, weights, tg_arr, dw, node.mesh)
                )
        if not out:
            raise self._err("no mesh")
        return out

    def _skin_weights(self, a, n: int, label: str, repair: bool):
        js, ws = [], []
        k = 0
        while getattr(a, f"JOINTS_{k}", None) is not None:
            js.append(self.accessor(getattr(a, f"JOINTS_{k}")).astype(np.int64))
            w = getattr(a, f"WEIGHTS_{k}", None)
            if w is None:
                raise self._err(f"{label}: JOINTS_{k} without WEIGHTS_{k}")
            ws.append(self.accessor(w).astype(np.float64))
            k += 1
        if not js:
            raise self._err(f"{label}: a skinned mesh without JOINTS_0/WEIGHTS_0")
        j, w = np.concatenate(js, axis=1), np.concatenate(ws, axis=1)
        finite = np.isfinite(w)
        # a row with no usable weight at all (all NaN, or all zero) carries no information: repairable
        empty = (np.isnan(w) | (w == 0)).all(axis=1)
        bad = ~empty & (~finite.all(axis=1) | (np.where(finite, w, 0) < 0).any(axis=1))
        if bad.any():
            raise self._err(
                f"{label}: {int(bad.sum())} of {n} vertices have partly NaN, infinite or negative skin "
                f"weights (first: vertex {int(np.argmax(bad))}); fix the weights in the DCC"
            )
        w = np.where(empty[:, None], 0.0, w)
        total = w.sum(axis=1)
        zero = total <= 0
        if zero.any():
            if not repair:
                raise self._err(
                    f"{label}: {int(zero.sum())} of {n} vertices have no skin weights (all NaN or all "
                    f"zero; first: vertex {int(np.argmax(zero))}); --repair-weights gives them their "
                    "nearest weighted neighbour's weights"
                )
            if zero.all():
                raise self._err(f"{label}: every vertex has all-zero skin weights; nothing to repair from")
            from scipy.spatial import cKDTree

            pts = self.accessor(a.POSITION)[:, :3]
            donors = np.nonzero(~zero)[0]
            _, near = cKDTree(pts[donors]).query(pts[zero])
            j[zero], w[zero] = j[donors[near]], w[donors[near]]
            total = w.sum(axis=1)
            self.repaired += int(zero.sum())
        return j, w / total[:, None]

    def points_at(self, t: float) -> list[np.ndarray]:
        """World positions (N_p, 3) of every primitive at clip time ``t`` (skinned, morphed)."""
        world = self.world_matrices(t)
        morph = {}
        for node, path, smp in self._channels:
            if path == "weights":
                morph[node] = smp.at(t)
        out = []
        for p in self.primitives:
            pts = p.points
            if len(p.targets):
                w = morph.get(p.node, p.default_weights)
                if len(w) != len(p.targets):
                    raise self._err(f"mesh {p.mesh!r}: {len(w)} morph weights for {len(p.targets)} targets")
                pts = pts + np.tensordot(w, p.targets, axes=1)
            h = np.c_[pts, np.ones(len(pts))]
            if p.skin is not None:
                joints = self.g.skins[p.skin].joints
                mats = world[np.asarray(joints)] @ self._ibm[p.skin]  # (J, 4, 4)
                if p.joints.max(initial=0) >= len(joints):
                    raise self._err(
                        f"mesh {p.mesh!r}: joint index {int(p.joints.max())} outside the skin's {len(joints)} joints"
                    )
                blend = np.einsum("nk,nkij->nij", p.weights, mats[p.joints])  # (N, 4, 4)
                q = np.einsum("nij,nj->ni", blend, h)
            else:
                q = h @ world[p.node].T
            out.append(q[:, :3])
        return out


def _times(duration: float, fps: float, frames, substeps: int):
    f0, f1 = (1, 1 + max(1, int(math.ceil(duration * fps - 1e-9)))) if frames is None else frames
    if f1 < f0:
        raise ExportError(f"frames {f0}:{f1}: the last frame is before the first")
    codes = [f + s / substeps for f in range(int(f0), int(f1)) for s in range(substeps)] + [float(f1)]
    return codes, f0


def import_gltf(
    path,
    out,
    *,
    clip: str | None = None,
    frames=None,
    substeps: int = 1,
    fps: float = 24.0,
    prim_path: str = "/character",
    repair_weights: bool = False,
    camera=None,
) -> dict:
    """Bake a glTF clip into a USD stage of time-sampled mesh points; returns a summary dict.

    Parameters
    ----------
    path : path
        The ``.glb`` / ``.gltf``.
    out : path
        ``.usda`` / ``.usdc`` / ``.usd``; written to a temporary name and renamed.
    clip : str, optional
        The animation clip; default the only one (an error lists them when there are several).
    frames : (int, int), optional
        First and last frame; default 1 .. the clip's end. Frame ``f`` is clip time ``(f - first) / fps``.
    substeps : int
        Time samples per frame (``f + k / substeps``), so an export at that many substeps reads exact
        points instead of interpolating between frames.
    fps : float
        Time codes per second of the stage.
    prim_path : str
        The root prim (an Xform, the default prim); meshes are its children.
    repair_weights : bool
        See :class:`GltfScene`.
    camera : {"side"}, Camera or None
        Add a camera prim ``/camera`` (see the module docstring); the summary's ``camera`` names it.
    """
    Gf, Sdf, Tf, Usd, UsdGeom, Vt = require_pxr("writing USD", "Gf", "Sdf", "Tf", "Usd", "UsdGeom", "Vt")
    scene = GltfScene(path, repair_weights=repair_weights)
    if clip is None:
        if len(scene.clips) > 1:
            raise ExportError(
                f"{scene.path}: several clips ({', '.join(map(repr, scene.clips))}); name one with --clip"
            )
        clip = next(iter(scene.clips), None)
    duration = scene.use_clip(clip)
    if not (fps > 0 and math.isfinite(fps)) or int(substeps) < 1:
        raise ExportError(f"fps must be positive and substeps at least 1 (got {fps}, {substeps})")
    codes, first = _times(duration, fps, frames, int(substeps))
    if not Sdf.Path.IsValidPathString(prim_path) or not (
        Sdf.Path(prim_path).IsRootPrimPath() and Sdf.Path(prim_path).IsAbsolutePath()
    ):
        raise ExportError(f"--path must be a root prim path like /character, got {prim_path!r}")
    out = Path(out)
    if out.suffix not in (".usda", ".usdc", ".usd"):
        raise ExportError(f"{out}: the stage needs a .usda, .usdc or .usd name")
    stage = Usd.Stage.CreateInMemory("gltf" + (out.suffix if out.suffix != ".usd" else ".usdc"))
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(codes[0])
    stage.SetEndTimeCode(codes[-1])
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, prim_path)
    stage.SetDefaultPrim(root.GetPrim())
    root.GetPrim().SetCustomDataByKey("vdbflow:source", str(scene.path.name))
    if clip is not None:
        root.GetPrim().SetCustomDataByKey("vdbflow:clip", clip)
    meshes, used = [], set()
    for k, p in enumerate(scene.primitives):
        name = Tf.MakeValidIdentifier(p.mesh) + (f"_{k}" if len(scene.primitives) > 1 else "")
        while name in used:
            name += "_"
        used.add(name)
        m = UsdGeom.Mesh.Define(stage, f"{prim_path}/{name}")
        m.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(p.triangles)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray(p.triangles.reshape(-1).tolist()))
        m.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
        m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        meshes.append((m.CreatePointsAttr(), m.CreateExtentAttr()))
    check_allocation(sum(len(p.points) for p in scene.primitives) * 12 * len(codes), f"{scene.path}: baked points")
    side = isinstance(camera, str) and camera == "side"
    if camera is not None and not (side or hasattr(camera, "camera_to_world")):
        raise ExportError(f"camera must be 'side' or a Camera, got {camera!r}")
    bounds, first_pose = [], None
    for tc in codes:
        t = (tc - first) / fps
        posed = scene.points_at(t)
        for (pa, ea), pts in zip(meshes, posed):
            if not np.isfinite(pts).all():
                raise ExportError(f"{scene.path}: non-finite skinned points at frame {tc:g}")
            pa.Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)), tc)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            ea.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]), tc)
        if side and posed:
            every = np.concatenate([p.reshape(-1, 3) for p in posed])
            first_pose = every if first_pose is None else first_pose
            bounds.append((every.min(axis=0), every.max(axis=0)))
    cam_path = None
    if camera is not None:
        from .usd.camera import define_usd_camera

        cam_path = "/camera" if prim_path != "/camera" else "/shot_camera"
        if side:
            if not bounds:
                raise ExportError(f"{scene.path}: no points to aim a side camera at")
            lo_hi = np.array(bounds)
            cams = side_camera(lo_hi[:, 0], lo_hi[:, 1], fps * substeps, pose=first_pose)
            define_usd_camera(stage, cam_path, list(zip(codes, cams)))
        else:
            define_usd_camera(stage, cam_path, camera)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=out.suffix, dir=out.parent)
    os.close(fd)
    try:
        if not stage.GetRootLayer().Export(tmp):
            raise ExportError(f"{out}: USD could not write the stage")
        publish(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return {
        "path": out,
        "clip": clip,
        "frames": (first, codes[-1]),
        "samples": len(codes),
        "meshes": len(meshes),
        "points": sum(len(p.points) for p in scene.primitives),
        "repaired_vertices": scene.repaired,
        "seconds": duration,
        "camera": cam_path,
    }


def side_camera(lo, hi, samples_per_second: float, *, pose=None, focal_length: float = 35.0) -> list:
    """Cameras (:class:`~vdbflow.core.camera.Camera`, one per sample) seeing bounds from the side.

    Parameters
    ----------
    lo, hi : ndarray of shape (S, 3)
        The character's bounds at each sample (Y up).
    samples_per_second : float
        Samples a second: the tracked centre is the bounds' centre averaged over one second.
    pose : ndarray of shape (N, 3) or None
        Points of one pose: a character that does not travel (its centre moves less than its size) is
        seen across the longest horizontal axis of these points (none: across X).
    focal_length : float
        On a 36 x 20.25 film (16:9).

    The camera looks level at the tracked centre, across the direction of travel (or the pose's long
    axis), from a fixed distance at which the largest half-diagonal of the bounds, 10 % larger, plus
    the tracked centre's largest departure from the bounds' centre, fits the film's height.
    """
    from ..core.camera import Camera

    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = (lo + hi) / 2
    k = max(1, int(round(samples_per_second)))
    pad = np.concatenate([np.repeat(centre[:1], k // 2, 0), centre, np.repeat(centre[-1:], k - 1 - k // 2, 0)])
    kernel = np.ones(k) / k
    smooth = np.stack([np.convolve(pad[:, c], kernel, mode="valid") for c in range(3)], axis=1)
    radius = 1.1 * float(np.max(np.linalg.norm(hi - lo, axis=1))) / 2 + float(np.max(np.abs(smooth - centre)))
    radius = max(radius, 1e-3)
    travel = (smooth[-1] - smooth[0]) * (1.0, 0.0, 1.0)
    if np.linalg.norm(travel) > radius:
        forward = travel
    elif pose is not None and len(pose) > 1:
        xz = np.asarray(pose, np.float64)[:, [0, 2]]
        _, _, vt = np.linalg.svd(xz - xz.mean(axis=0), full_matrices=False)
        forward = np.array([vt[0, 0], 0.0, vt[0, 1]])
    else:
        forward = np.array([0.0, 0.0, 1.0])
    side = np.cross(forward, (0.0, 1.0, 0.0))
    side /= np.linalg.norm(side)
    if side[2] < 0 or (side[2] == 0 and side[0] < 0):  # the +Z (or +X) side, glTF's front and right
        side = -side
    aperture = (36.0, 20.25)
    dist = radius / (aperture[1] / 2 / focal_length)
    lens = dict(
        focal_length=focal_length,
        horizontal_aperture=aperture[0],
        vertical_aperture=aperture[1],
        clipping_range=(dist / 100, dist * 100),
    )
    return [Camera.look_at(c + dist * side, c, **lens) for c in smooth]

"""``vdbflow view``: a self-contained page to scrub an advection result in a browser (no server).

Owns :func:`view_page` (the HTML, one string: data and script inline, so it works from ``file://``
and the report can embed it in an ``<iframe srcdoc>``) and :func:`write_view` (``DIR/index.html``).

The page has a frame slider, play/pause at the shot's fps, the strokes over the character (each
frame's plate: the stage flat-shaded as the previews are, or a given image sequence), onion skins
of the strokes (the previous frames, faded, under the current one), a toggle per stroke, and the
coherence plots (:mod:`vdbflow.app.metrics`: arc ratio, cusps, trail distance where there is an
emitter) with a cursor at the slider's frame.

The strokes are not re-derived in the browser: each frame's display list -- the very polylines,
widths, colours and far-to-near order :func:`vdbflow.app.render.render_frames` rasterizes with Skia
(:func:`vdbflow.draw.render.display_list`) -- is drawn by the page's 2D canvas (Chromium's own
Skia), with round caps and joins and non-zero fills, as :func:`vdbflow.draw.render.rasterize` does.
A stroke whose width, opacity or colour vary along it (its style's ``profile`` / ``color_profile``)
carries them per point, and the page draws it as ``rasterize`` does: the union of a disc at every
point and a trapezoid between neighbours, opaque, in an offscreen layer (its coverage); its segments,
opaque and overlapping a little (an opaque colour overwrites: no seam), in their mean colour in a
second and their mean opacity as grey in a third (as the SVG frames' mask); the three combined pixel
by pixel over the stroke's box (colour, coverage times opacity), then drawn over the frame once.
The stroke layer is the canvas ``#strokes`` (onion skins are on ``#onion`` below it), so a test can
compare it with ``vdbflow render``'s PNG of the same frame.
"""

from __future__ import annotations

import base64
import html
import json
import os
from pathlib import Path

import numpy as np

from ..core.errors import RenderError

__all__ = [
    "view_page",
    "write_view",
    "write_page",
    "display_lists",
    "frame_json",
    "stage_plates",
    "sequence_plates",
    "plate_url",
]

#: ``vdbflow render``'s default curve tolerance (pixels): the page draws what it draws
TOLERANCE = 0.25


def _item_json(it, index: dict) -> list:
    st = it.style
    rgba = [*st.fill, st.fill_opacity] if it.kind == "fill" else [*st.color, st.opacity]
    polys = [np.round(np.asarray(p, np.float64), 2).reshape(-1).tolist() for p in it.polylines]
    out = [index[it.name], "f" if it.kind == "fill" else "s", round(float(it.width_px), 4), rgba, polys]
    if it.kind == "stroke" and it.widths is not None:  # along the stroke: per point (w, a[, r, g, b])
        cols = it.colors if it.colors is not None else (None,) * len(it.polylines)
        along = []
        for ws, ops, cs in zip(it.widths, it.opacities, cols):
            v = [np.nan_to_num(np.asarray(ws, np.float64)), np.asarray(ops, np.float64)]
            if cs is not None:
                v += list(np.asarray(cs, np.float64).T)
            along.append(np.round(np.stack(v, axis=1), 4).reshape(-1).tolist())
        out.append([5 if it.colors is not None else 2, along])
    return out


def display_lists(result, *, tolerance: float | None = TOLERANCE, occluders=None, margin_voxels: float = 2.0):
    """``(frames, lists)``: the result's whole frames and, per frame, its display list as the page's JSON
    (``[stroke index, "s" | "f", width px, [r, g, b, a], [[x0, y0, x1, y1, ...], ...]]``, far to near;
    an outline that varies along it has a sixth element ``[n, [[w0, a0(, r0, g0, b0), w1, ...], ...]]``:
    ``n`` values per point, per polyline)."""
    frames, lists = [], []
    for frame, time, strokes in result.frame_list():
        occ = occluders(time) if occluders is not None else None
        frames.append(frame)
        lists.append(frame_json(result, strokes, time, tolerance=tolerance, occluder=occ, margin_voxels=margin_voxels))
    return frames, lists


def frame_json(result, strokes, time: float, *, tolerance=TOLERANCE, occluder=None, margin_voxels: float = 2.0):
    """One frame's display list as the page's JSON (see :func:`display_lists`): for a caller that draws
    the frames itself and has the frame's ``occluder`` at hand (the stage's meshes' z-buffer at ``time``,
    :func:`vdbflow.app.render.stage_occluders`, or the motion field there)."""
    from ..draw.render import display_list

    w, h = (int(round(v)) for v in result.image_size)
    index = {s.name: i for i, s in enumerate(result.strokes)}
    items = display_list(
        strokes,
        result.camera.at(time),
        w,
        h,
        tolerance=tolerance,
        occluder=occluder,
        margin_voxels=margin_voxels,
    )
    return [_item_json(it, index) for it in items]


def _png_data_url(rgba) -> str:
    from ..core.deps import require
    from ..draw.preview import over_background

    iio = require("imageio.v3", "the view page's plates", "imageio")
    data = iio.imwrite("<bytes>", over_background(rgba), extension=".png")
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def plate_url(rgba, *, quality: int = 85) -> str:
    """A plate (premultiplied RGBA ``(H, W, 4)``, over the page's grey) as a JPEG data URL: a picture of
    the character and its sky is a few times smaller as a JPEG than as a PNG (the demo's report
    carries one a frame).  The page draws a plate at its own size, so a smaller one is scaled up."""
    from ..core.deps import require
    from ..draw.preview import over_background

    iio = require("imageio.v3", "the view page's plates", "imageio")
    data = iio.imwrite("<bytes>", over_background(rgba), extension=".jpg", quality=int(quality))
    return "data:image/jpeg;base64," + base64.b64encode(data).decode("ascii")


def stage_plates(stage, result, frames) -> list[str]:
    """Each frame's plate as a PNG data URL: the stage's meshes seen by the result's camera."""
    from ..draw.shade import shade_mesh
    from .plate import stage_meshes, stage_pose

    motion = stage_meshes(stage)
    w, h = (int(round(v)) for v in result.image_size)
    out = []
    for f in frames:
        cam = result.camera.at(f / result.fps)
        out.append(_png_data_url(shade_mesh(stage_pose(motion, f), motion.triangles, cam, w, h)))
    return out


_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".webp": "image/webp"}


def sequence_plates(pattern: str, frames) -> list[str | None]:
    """Each frame's plate from an image sequence (``plate.%04d.png``, ``plate.####.png``, ``$F4``, the tokens
    of :func:`vdbflow.io.patterns.find_sequence`) as a
    data URL (PNG, JPEG and WebP as they are; other formats, such as EXR, converted to PNG); None for a
    frame the sequence lacks."""
    from ..adapters.oiio import read_image
    from ..io.patterns import find_sequence

    files = {round(s.time_code, 6): str(s.path) for s in find_sequence(pattern)}
    out: list[str | None] = []
    for f in frames:
        p = files.get(round(float(f), 6))
        if p is None:
            out.append(None)
            continue
        mime = _MIME.get(os.path.splitext(p)[1].lower())
        if mime:
            out.append(f"data:{mime};base64," + base64.b64encode(Path(p).read_bytes()).decode("ascii"))
        else:
            px, _ = read_image(p)
            if px.shape[2] == 3:
                px = np.concatenate([px, np.ones_like(px[..., :1])], axis=2)
            out.append(_png_data_url(px[..., :4]))
    return out


def _plots(result) -> dict:
    from ..core.errors import MetricsError
    from .metrics import result_metrics

    try:
        m = result_metrics(result)
    except MetricsError:
        return {}

    def col(a):
        return [[None if not np.isfinite(v) else round(float(v), 5) for v in row] for row in np.asarray(a, float).T]

    plots = {"arc ratio": col(m.arc_ratio), "cusps": col(m.cusps)}
    if np.isfinite(m.trail_distance).any():
        plots["trail distance (fraction of width)"] = col(m.trail_distance)
    return {"frames": [float(f) for f in m.frames], "series": plots}


def view_page(
    result,
    *,
    plates=None,
    onion: int = 2,
    tolerance: float | None = TOLERANCE,
    occluders=None,
    margin_voxels: float = 2.0,
    title: str = "",
    lists=None,
) -> str:
    """The page (HTML text) for an :class:`~vdbflow.io.result.AdvectResult`.

    Parameters
    ----------
    plates : list of str or None, optional
        One image URL (a ``data:`` URL keeps the page self-contained) or None per whole frame.
    onion : int
        Onion skins shown at first (the page has a control for it).
    tolerance, occluders, margin_voxels
        As for ``vdbflow render`` (``--tolerance``, ``--occlude``, ``--occlusion-margin``); ``occluders``
        as :func:`vdbflow.app.render.result_occluders` makes them (the stage's meshes where it is given).
    lists : list or None
        Each whole frame's display list already made (:func:`frame_json`, with these options), in
        place of making them here.
    """
    if lists is None:
        frames, lists = display_lists(result, tolerance=tolerance, occluders=occluders, margin_voxels=margin_voxels)
    else:
        frames, lists = [f for f, _, _ in result.frame_list()], list(lists)
        if len(lists) != len(frames):
            raise RenderError(f"{len(lists)} display lists for {len(frames)} frames")
    if not frames:
        raise RenderError("the result has no whole frame to show")
    if plates is not None and len(plates) != len(frames):
        raise RenderError(f"{len(plates)} plates for {len(frames)} frames")
    w, h = (int(round(v)) for v in result.image_size)
    key = int(np.argmin(np.abs(np.asarray(frames) - result.key_time * result.fps)))
    strokes = [
        {"name": s.name, "color": [*s.style.color] if s.style.width > 0 else [*(s.style.fill or (1, 1, 1))]}
        for s in result.strokes
    ]
    data = {
        "width": w,
        "height": h,
        "fps": float(result.fps),
        "key": key,
        "onion": int(onion),
        "frames": frames,
        "lists": lists,
        "plates": plates,
        "strokes": strokes,
        "plots": _plots(result),
    }
    blob = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    name = html.escape(title or "vdbflow view")
    return _PAGE.replace("@TITLE@", name).replace("@W@", str(w)).replace("@H@", str(h)).replace("@DATA@", blob)


def write_view(result, out, *, stage=None, plates=None, **options) -> Path:
    """Write ``out/index.html`` for ``result`` (an AdvectResult or a ``.npz`` path); returns its path.

    ``stage`` (a USD stage) draws the character under the strokes; ``plates`` (an image-sequence
    pattern) takes the frames of a sequence instead.  ``options`` are :func:`view_page`'s.
    """
    from ..io.result import AdvectResult, load_result

    res = result if isinstance(result, AdvectResult) else load_result(result)
    if stage is not None and plates is not None:
        raise RenderError("give a stage or a plate sequence, not both")
    frames = [f for f, _, _ in res.frame_list()]
    urls = None
    if stage is not None:
        urls = stage_plates(stage, res, frames)
    elif plates is not None:
        urls = sequence_plates(os.fspath(plates), frames)
    title = options.pop("title", "") or (
        os.path.basename(os.fspath(result)) if not isinstance(result, AdvectResult) else ""
    )
    return write_page(view_page(res, plates=urls, title=title, **options), out)


def write_page(page: str, out) -> Path:
    """Write a page (:func:`view_page`'s text) as ``out/index.html`` (atomic); returns its path."""
    from ..core.files import replacing

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "index.html"
    with replacing(path, suffix=".html") as tmp:
        Path(tmp).write_text(page, encoding="utf-8")
    return path


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>@TITLE@</title>
<style>
body { background: #202020; color: #ddd; font: 13px sans-serif; margin: 12px; }
#view { position: relative; width: @W@px; height: @H@px; background: #404040; }
#view canvas { position: absolute; left: 0; top: 0; width: @W@px; height: @H@px; }
#controls { margin: 8px 0; display: flex; gap: 10px; align-items: center; }
#frame { width: @W@px; max-width: 70vw; }
#toggles label { margin-right: 12px; }
.plot { display: block; margin-top: 6px; background: #2a2a2a; }
</style></head>
<body>
<h3>@TITLE@</h3>
<div id="view"><canvas id="plate" width="@W@" height="@H@"></canvas><canvas id="onion" width="@W@" height="@H@"></canvas>
<canvas id="strokes" width="@W@" height="@H@"></canvas></div>
<div id="controls"><button id="play" type="button">play</button>
<input id="frame" type="range" min="0" value="0" step="1"><span id="label"></span>
<label>onion skins <input id="onion-count" type="number" min="0" max="12" step="1"></label></div>
<div id="toggles"></div>
<div id="plots"></div>
<script id="data" type="application/json">@DATA@</script>
<script>
"use strict";
const D = JSON.parse(document.getElementById("data").textContent);
const slider = document.getElementById("frame"), label = document.getElementById("label");
const onionInput = document.getElementById("onion-count");
const plateCtx = document.getElementById("plate").getContext("2d");
// every plate decoded once, up front, so scrubbing does not wait for an image to decode
const plates = D.plates ? D.plates.map((u) => { if (!u) return null; const i = new Image(); i.src = u; return i; }) : null;
const strokesCtx = document.getElementById("strokes").getContext("2d");
const onionCtx = document.getElementById("onion").getContext("2d");
const visible = D.strokes.map(() => true);
let index = D.key, timer = null;
slider.max = D.frames.length - 1;
onionInput.value = D.onion;

function css(c, a) {
  return "rgba(" + c[0] * 255 + "," + c[1] * 255 + "," + c[2] * 255 + "," + a + ")";
}
// an outline whose width, opacity or colour vary along it (see the module docstring)
const layers = [0, 1, 2].map(() => { const c = document.createElement("canvas"); c.width = D.width; c.height = D.height; return c; });
const [ctxA, ctxB, ctxC] = layers.map((c) => c.getContext("2d"));
function drawVarying(ctx, rgba, polys, along, fade) {
  const [n, per] = along;
  for (const c of [ctxA, ctxB, ctxC]) c.clearRect(0, 0, D.width, D.height);
  ctxA.fillStyle = "#fff";
  ctxA.beginPath();
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  polys.forEach((p, j) => {
    const v = per[j], m = p.length / 2;
    const X = [], Y = [], R = [], A = [], C = [];
    for (let i = 0; i < m; i++) {
      if (i > 0 && p[2 * i] === X[X.length - 1] && p[2 * i + 1] === Y[Y.length - 1]) continue;
      X.push(p[2 * i]); Y.push(p[2 * i + 1]); R.push(Math.max(0, v[n * i]) / 2); A.push(v[n * i + 1]);
      C.push(n === 5 ? [v[n * i + 2], v[n * i + 3], v[n * i + 4]] : rgba);
      const r = R[R.length - 1] + 3;
      x0 = Math.min(x0, X[X.length - 1] - r); y0 = Math.min(y0, Y[Y.length - 1] - r);
      x1 = Math.max(x1, X[X.length - 1] + r); y1 = Math.max(y1, Y[Y.length - 1] + r);
    }
    for (let i = 0; i < X.length; i++) if (R[i] > 0) { ctxA.moveTo(X[i] + R[i], Y[i]); ctxA.arc(X[i], Y[i], R[i], 0, 2 * Math.PI); }
    const band = (c, q) => { c.beginPath(); c.moveTo(q[0][0], q[0][1]); for (let i = 1; i < 4; i++) c.lineTo(q[i][0], q[i][1]); c.closePath(); c.fill(); };
    for (let k = 0; k + 1 < X.length; k++) {
      let tx = X[k + 1] - X[k], ty = Y[k + 1] - Y[k];
      const l = Math.hypot(tx, ty); tx /= l; ty /= l;
      const nx = -ty, ny = tx;
      const q = [[X[k] + nx * R[k], Y[k] + ny * R[k]], [X[k + 1] + nx * R[k + 1], Y[k + 1] + ny * R[k + 1]],
        [X[k + 1] - nx * R[k + 1], Y[k + 1] - ny * R[k + 1]], [X[k] - nx * R[k], Y[k] - ny * R[k]]];
      const area = q.reduce((s, a, i) => { const b = q[(i + 1) % 4]; return s + a[0] * b[1] - b[0] * a[1]; }, 0);
      if (area < 0) q.reverse();  // every part turning the discs' way: their union, non-zero
      ctxA.moveTo(q[0][0], q[0][1]); for (let i = 1; i < 4; i++) ctxA.lineTo(q[i][0], q[i][1]); ctxA.closePath();
      // the segment's colour (layer B) and opacity (layer C, as grey), opaque: 2 px wider, the end
      // segments past the caps, 0.5 px into the next (an opaque colour overwrites: no seam, no sum)
      const r0 = R[k] + 2, r1 = R[k + 1] + 2;
      const e0 = k === 0 ? r0 : 0.5, e1 = k + 2 === X.length ? r1 : 0.5;
      const ax = X[k] - tx * e0, ay = Y[k] - ty * e0, bx = X[k + 1] + tx * e1, by = Y[k + 1] + ty * e1;
      const seg = [[ax + nx * r0, ay + ny * r0], [bx + nx * r1, by + ny * r1], [bx - nx * r1, by - ny * r1], [ax - nx * r0, ay - ny * r0]];
      ctxB.fillStyle = css([0, 1, 2].map((i) => 0.5 * (C[k][i] + C[k + 1][i])), 1);
      band(ctxB, seg);
      const g = 0.5 * (A[k] + A[k + 1]);
      ctxC.fillStyle = css([g, g, g], 1);
      band(ctxC, seg);
    }
    if (X.length === 1) {
      ctxB.fillStyle = css(C[0], 1); ctxC.fillStyle = css([A[0], A[0], A[0]], 1);
      for (const c of [ctxB, ctxC]) c.fillRect(X[0] - R[0] - 2, Y[0] - R[0] - 2, 2 * R[0] + 4, 2 * R[0] + 4);
    }
  });
  ctxA.fill("nonzero");
  // colour from B, alpha the coverage (A) times the opacity (C)
  const bx = Math.max(0, Math.floor(x0)), by = Math.max(0, Math.floor(y0));
  const bw = Math.min(D.width, Math.ceil(x1) + 1) - bx, bh = Math.min(D.height, Math.ceil(y1) + 1) - by;
  if (bw <= 0 || bh <= 0) return;
  const a = ctxA.getImageData(bx, by, bw, bh).data, c = ctxC.getImageData(bx, by, bw, bh).data;
  const out = ctxB.getImageData(bx, by, bw, bh), o = out.data;
  for (let i = 0; i < o.length; i += 4) o[i + 3] = Math.round(a[i + 3] * c[i] / 255);
  ctxB.putImageData(out, bx, by);
  ctx.globalAlpha = fade;
  ctx.drawImage(layers[1], bx, by, bw, bh, bx, by, bw, bh);
  ctx.globalAlpha = 1;
}
function drawList(ctx, items, fade) {
  for (const [si, kind, width, rgba, polys, along] of items) {
    if (!visible[si]) continue;
    if (along) { drawVarying(ctx, rgba, polys, along, fade); continue; }
    ctx.beginPath();
    for (const p of polys) {
      ctx.moveTo(p[0], p[1]);
      for (let i = 2; i < p.length; i += 2) ctx.lineTo(p[i], p[i + 1]);
      if (kind === "f") ctx.closePath();
    }
    if (kind === "f") {
      ctx.fillStyle = css(rgba, rgba[3] * fade);
      ctx.fill("nonzero");
    } else {
      ctx.lineWidth = width;
      ctx.lineCap = "round";
      ctx.lineJoin = "round";
      ctx.strokeStyle = css(rgba, rgba[3] * fade);
      ctx.stroke();
    }
  }
}
function show(i) {
  index = Math.max(0, Math.min(D.frames.length - 1, i | 0));
  slider.value = index;
  label.textContent = "frame " + D.frames[index] + (index === D.key ? " (key)" : "");
  const pl = plates && plates[index];
  plateCtx.clearRect(0, 0, D.width, D.height);
  if (pl && pl.complete) plateCtx.drawImage(pl, 0, 0, D.width, D.height);
  else if (pl) pl.onload = () => { if (plates[index] === pl) plateCtx.drawImage(pl, 0, 0, D.width, D.height); };
  onionCtx.clearRect(0, 0, D.width, D.height);
  const n = Math.max(0, parseInt(onionInput.value, 10) || 0);
  for (let k = n; k >= 1; k--) {
    if (index - k >= 0) drawList(onionCtx, D.lists[index - k], 0.4 * (1 - k / (n + 1)));
  }
  strokesCtx.clearRect(0, 0, D.width, D.height);
  drawList(strokesCtx, D.lists[index], 1.0);
  drawPlots();
  document.body.dataset.frame = D.frames[index];
}
function drawPlots() {
  const P = D.plots;
  if (!P.series) return;
  for (const [name, rows] of Object.entries(P.series)) {
    const cv = document.getElementById("plot-" + name);
    const ctx = cv.getContext("2d"), w = cv.width, h = cv.height, m = 28;
    ctx.clearRect(0, 0, w, h);
    let lo = Infinity, hi = -Infinity;
    rows.forEach((r, j) => { if (visible[j]) for (const v of r) if (v !== null) { lo = Math.min(lo, v); hi = Math.max(hi, v); } });
    if (!(hi >= lo)) { lo = 0; hi = 1; }
    if (hi === lo) { hi += 0.5; lo -= 0.5; }
    const f0 = P.frames[0], f1 = P.frames[P.frames.length - 1] || f0 + 1;
    const X = (f) => m + (w - 2 * m) * (f - f0) / Math.max(f1 - f0, 1e-9);
    const Y = (v) => h - 16 - (h - 30) * (v - lo) / (hi - lo);
    ctx.fillStyle = "#aaa";
    ctx.fillText(name + "  [" + lo.toPrecision(3) + ", " + hi.toPrecision(3) + "]", m, 11);
    rows.forEach((r, j) => {
      if (!visible[j]) return;
      ctx.strokeStyle = css(D.strokes[j].color, 1);
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      let up = false;
      r.forEach((v, k) => {
        if (v === null) { up = false; return; }
        if (up) ctx.lineTo(X(P.frames[k]), Y(v)); else ctx.moveTo(X(P.frames[k]), Y(v));
        up = true;
      });
      ctx.stroke();
    });
    ctx.strokeStyle = "#fff";
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(X(D.frames[index]), 14);
    ctx.lineTo(X(D.frames[index]), h - 14);
    ctx.stroke();
  }
}
D.strokes.forEach((s, j) => {
  const l = document.createElement("label"), c = document.createElement("input");
  c.type = "checkbox"; c.checked = true; c.id = "stroke-" + j; c.dataset.stroke = s.name;
  c.addEventListener("change", () => { visible[j] = c.checked; show(index); });
  l.appendChild(c); l.appendChild(document.createTextNode(" " + s.name));
  l.style.color = css(s.color, 1);
  document.getElementById("toggles").appendChild(l);
});
if (D.plots.series) for (const name of Object.keys(D.plots.series)) {
  const cv = document.createElement("canvas");
  cv.className = "plot"; cv.id = "plot-" + name; cv.width = Math.max(480, Math.min(D.width, 960)); cv.height = 120;
  document.getElementById("plots").appendChild(cv);
}
slider.addEventListener("input", () => show(parseInt(slider.value, 10)));
onionInput.addEventListener("input", () => show(index));
document.getElementById("play").addEventListener("click", () => {
  const b = document.getElementById("play");
  if (timer) { clearInterval(timer); timer = null; b.textContent = "play"; return; }
  b.textContent = "pause";
  timer = setInterval(() => show(index + 1 < D.frames.length ? index + 1 : 0), 1000 / D.fps);
});
show(index);
</script>
</body></html>
"""

"""The display list as it was computed piece by piece in Python (vdbflow.draw.render before its
pieces became one numpy table), kept as the reference tests/test_render.py checks it against.

Frozen on purpose: a test oracle, not code to keep in step with draw.render (it still calls the
helpers it called then).  A change of draw.render's display list shows as a difference against it;
change this copy only together with a deliberate change of what a display list is, and say so."""

from __future__ import annotations

import numpy as np

from vdbflow.core.grid import SparseGrid
from vdbflow.draw.lift import DepthOccluder, depth_occluded, occluded, occluding_voxels
from vdbflow.draw.render import SPECK_WIDTHS, DrawItem, RenderError, _runs, sample_stroke, stroke_width_px


def display_list(
    strokes,
    camera,
    width: float,
    height: float,
    *,
    per_span: int = 16,
    tolerance: float | None = None,
    segment_samples: int = 8,
    occluder=None,
    margin_voxels: float = 2.0,
    speck_widths: float = SPECK_WIDTHS,
) -> list[DrawItem]:
    """:func:`vdbflow.draw.render.display_list` as it was written piece by piece (before its pieces
    became one table): the reference the table is checked against."""
    n_seg = int(segment_samples)
    if n_seg < 1:
        raise RenderError(f"segment_samples must be >= 1, got {segment_samples!r}")
    pieces = []  # (depth, tie, stroke index, kind, polyline, seq, per-point (widths, opacities) or None)
    if isinstance(occluder, SparseGrid):  # the character's voxels, once a frame
        occluder = occluding_voxels(occluder)
    for si, s in enumerate(strokes):
        u, px, z = sample_stroke(s, camera, width, height, per_span=per_span, tolerance=tolerance)
        valid = np.all(np.isfinite(px), axis=1)
        st = s.style
        hidden = np.zeros(len(u), bool)
        if isinstance(occluder, DepthOccluder):
            hidden = depth_occluded(occluder, px, z, width, height)
        elif occluder is not None:
            hidden = occluded(occluder, camera, s.evaluate(u), margin_voxels=margin_voxels)
        # a fill cannot be cut by the silhouette: it is drawn whole unless all of it is hidden
        if s.closed and st.fill is not None and st.fill_opacity > 0 and valid.sum() >= 3 and not hidden[valid].all():
            pieces.append((float(np.mean(z[valid])), 0, si, "fill", px[valid], 0, None))
        valid &= ~hidden
        if st.opacity <= 0 or st.width <= 0:
            continue
        along = None
        if st.varies:  # per-point width (at its own depth), opacity and colour
            wf, of = st.factors_at(u)
            zs = np.where(z > 0, z, np.nan)
            base = np.array([stroke_width_px(st, width, float(d)) for d in zs]) if st.width_depth else None
            along = (
                (stroke_width_px(st, width) if base is None else base) * wf,
                np.clip(st.opacity * of, 0.0, 1.0),
                st.colors_at(u),
            )
        seq = 0
        for a, b in _runs(valid):
            if b - a < 2:
                continue
            if speck_widths > 0 and ((a > 0 and hidden[a - 1]) or (b < len(hidden) and hidden[b])):
                length = float(np.sum(np.hypot(*np.diff(px[a:b], axis=0).T)))
                if length < speck_widths * stroke_width_px(st, width, float(np.mean(z[a:b]))):
                    continue
            starts = np.arange(a, b - 1, n_seg)
            for j in starts:
                k = min(j + n_seg + 1, b)
                extra = None if along is None else tuple(a[j:k] for a in along)
                # the mean as np.mean computes it (the same sum and division), without its overhead
                pieces.append((float(z[j:k].sum() / (k - j)), 1, si, "stroke", px[j:k], seq, extra))
                seq += 1
            seq += 1  # a gap (behind the camera) breaks contiguity
    # far first; at equal depth fills first, then strokes in drawing order
    pieces.sort(key=lambda p: (-p[0], p[1], p[2], p[5]))
    items: list[DrawItem] = []
    run: list = []

    def flush():
        if not run:
            return
        d0, _, si, kind, _, _, _ = run[0]
        s = strokes[si]
        polys, extras, last_seq = [], [], None
        for p in sorted(run, key=lambda q: q[5]):
            if polys and kind == "stroke" and p[5] == last_seq + 1:
                polys[-1] = np.concatenate([polys[-1], p[4][1:]])
                if p[6] is not None:
                    extras[-1] = tuple(np.concatenate([a, b[1:]]) for a, b in zip(extras[-1], p[6]))
            else:
                polys.append(p[4])
                extras.append(p[6])
            last_seq = p[5]
        depth = float(np.mean([p[0] for p in run]))
        if kind == "stroke" and extras[0] is not None:
            ws, ops = tuple(e[0] for e in extras), tuple(e[1] for e in extras)
            cols = tuple(e[2] for e in extras) if s.style.color_profile is not None else None
            wpx = float(np.mean(np.concatenate(ws)))
            items.append(DrawItem(kind, tuple(polys), depth, s.style, s.name, wpx, ws, ops, cols))
        else:
            items.append(DrawItem(kind, tuple(polys), depth, s.style, s.name, stroke_width_px(s.style, width, depth)))
        run.clear()

    def piece_width(p):
        return stroke_width_px(strokes[p[2]].style, width, p[0])

    for p in pieces:
        if run and not (
            p[3] == "stroke"
            and run[-1][3] == "stroke"
            and p[2] == run[-1][2]
            and (p[6] is not None or abs(piece_width(p) - piece_width(run[0])) <= 0.02 * piece_width(run[0]))
        ):
            flush()
        run.append(p)
    flush()
    return items

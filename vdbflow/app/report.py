"""Run reports: per-stage time and peak memory, and a self-contained HTML page.

:class:`StageLog` times named stages and samples the process's resident memory
while each runs; :func:`write_report` writes ``report.html`` with every picture
embedded (base64), so the file can be mailed or attached to a ticket alone.
"""

from __future__ import annotations

import base64
import html
import io
import os
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..core.files import write_text

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_bytes() -> int:
    """The current resident set size of this process (0 where /proc is absent)."""
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * _PAGE
    except OSError:
        return 0


@dataclass
class Stage:
    """One stage's record: wall ``seconds``, ``cpu_seconds`` (the process's, every thread's), peak
    resident memory, a note; ``parallel`` when it ran beside others (its time then overlaps theirs)."""

    name: str
    seconds: float
    peak_rss: int
    note: str = ""
    cpu_seconds: float = 0.0
    parallel: bool = False


@dataclass
class StageLog:
    """Collects :class:`Stage` records; use ``with log.stage("export"): ...``.

    Its :attr:`total_seconds` is the wall time from the log's making to the end of its last stage:
    stages that ran beside others (``parallel``, recorded in another process) overlap it."""

    stages: list[Stage] = field(default_factory=list)
    interval: float = 0.02
    started: float = field(default_factory=time.perf_counter)
    ended: float | None = None

    @contextmanager
    def stage(self, name: str):
        peak = [rss_bytes()]
        stop = threading.Event()

        def sample():
            while not stop.wait(self.interval):
                peak[0] = max(peak[0], rss_bytes())

        thread = threading.Thread(target=sample, daemon=True)
        thread.start()
        t0, c0 = time.perf_counter(), time.process_time()
        record = Stage(name, 0.0, 0)
        try:
            yield record
        finally:
            stop.set()
            thread.join()
            self.ended = time.perf_counter()
            record.seconds = self.ended - t0
            record.cpu_seconds = time.process_time() - c0
            record.peak_rss = max(peak[0], rss_bytes())
            self.stages.append(record)

    @property
    def total_seconds(self) -> float:
        return 0.0 if self.ended is None else self.ended - self.started


def _png_data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def figure_png(fig) -> bytes:
    """Render a matplotlib figure to PNG bytes and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def error_plot_png(
    times: np.ndarray,
    errors: np.ndarray,
    *,
    box: float | None = None,
    title: str = "Deviation of the advected point from the tracked vertex",
) -> bytes:
    """An error-over-time plot (matplotlib, Agg) as PNG bytes."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.plot(times, errors, lw=1.5, color="#1f6fb4")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("deviation (world units)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if box:
        sec = ax.secondary_yaxis("right", functions=(lambda e: 100 * e / box, lambda p: p * box / 100))
        sec.set_ylabel("% of motion box")
    return figure_png(fig)


#: the goals for the demo's default shot (all strokes, all frames)
def coherence_plot_png(metrics, *, title: str = "", goals: bool = True) -> bytes:
    """Per stroke over time: arc length against the key, cusps (dotted: the emitter's own recent path's),
    and the symmetric distance from each trail to its emitter's recent path
    (:class:`vdbflow.app.metrics.CoherenceMetrics`), as PNG bytes; ``goals`` shades :data:`~vdbflow.app.metrics.GOALS`."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .metrics import GOALS

    m = metrics
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 6.6), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    lo, hi = GOALS["arc_ratio"]
    ratio = np.where(np.asarray(m.arc_ratio) > 0, m.arc_ratio, np.nan)
    for j, name in enumerate(m.names):
        c = colours[j % len(colours)]
        axes[0].plot(
            m.frames, ratio[:, j], lw=1.4, color=c, label=name + (" (emitted)" if m.emit and m.emit[j] else "")
        )
        axes[1].step(m.frames, m.cusps[:, j], where="mid", lw=1.2, color=c)
        if m.emitter_cusps is not None and m.emitter_cusps[:, j].any():
            axes[1].step(m.frames, m.emitter_cusps[:, j], where="mid", lw=1.0, ls=":", color=c)
        if np.isfinite(m.trail_distance[:, j]).any():
            axes[2].plot(m.frames, 100 * m.trail_distance[:, j], lw=1.4, color=c)
    axes[0].set_yscale("log")
    if goals:
        axes[0].axhspan(lo, hi, color="#17702a", alpha=0.08, label=f"goal {lo:g}-{hi:g}")
        axes[2].axhline(100 * GOALS["trail_distance_mean"], color="#17702a", lw=1, ls="--", label="goal (clip mean)")
        axes[2].axhline(
            100 * GOALS["trail_distance_max_after"],
            color="#b3261e",
            lw=1,
            ls=":",
            label="goal (any frame > T from the key)",
        )
        axes[2].legend(fontsize=8, loc="upper left")
    axes[0].axhline(1.0, color="#888", lw=0.8)
    axes[0].set_ylabel("arc length / key")
    axes[1].set_ylabel("cusps\n(dotted: emitter)")
    axes[2].set_ylabel("trail distance\n(% of width, both ways)")
    axes[2].set_xlabel("frame")
    axes[0].legend(fontsize=8, loc="upper left")
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        axes[0].set_title(title, fontsize=10)
    return figure_png(fig)


def _pct(v, digits: int = 2) -> str:
    return "" if v is None else f"{100 * v:.{digits}f} %"


#: the goals' names in the report, in the order of :func:`vdbflow.app.metrics.goal_checks`
_GOAL_TEXT = {
    "trail_distance_mean": "trail distance (both ways) <= {trail_distance_mean_pct} of the width on average over the clip",
    "trail_distance_max_after": "<= {trail_distance_max_after_pct} at every frame more than T from the key",
    "cusps": "frames with cusps <= the emitter's own recent path's + {cusp_frames_over_emitter}",
    "arc_ratio": "arc length within {arc_lo:g}-{arc_hi:g} x the key's at every frame",
    "key_frame": "the key frame within {key_error_px:g} px of the drawing",
}


def _seconds(e: dict) -> str:
    """A stroke's trail duration: at the key, and its range over the clip when it follows the emitter."""
    t = e.get("trail_seconds")
    if t is None:
        return ""
    lo, hi = e.get("trail_seconds_min"), e.get("trail_seconds_max")
    if lo is None or hi is None or (f"{lo:.2f}" == f"{t:.2f}" and f"{hi:.2f}" == f"{t:.2f}"):
        return f"{t:.2f}"
    return f"{t:.2f} ({lo:.2f}-{hi:.2f})"


def coherence_fragment(summaries: dict, *, goals: bool = True) -> str:
    """A table per labelled result (``{"camera": CoherenceMetrics.summary(), ...}``): per stroke whether it
    is emitted, its trail duration ``T``, arc length against the key, frames with cusps (the emitter's own),
    the symmetric trail distance (mean, and worst more than ``T`` from the key), both directed means, the
    anchor's drift and the key frame's error; then, when ``goals``, each goal's verdict per stroke."""
    from .metrics import GOALS

    g = dict(
        GOALS,
        trail_distance_mean_pct=_pct(GOALS["trail_distance_mean"], 1),
        trail_distance_max_after_pct=_pct(GOALS["trail_distance_max_after"], 1),
        arc_lo=GOALS["arc_ratio"][0],
        arc_hi=GOALS["arc_ratio"][1],
    )
    header = (
        "stroke",
        "emitted",
        "T (s): at the key (over the clip)",
        "arc length / key",
        "frames with cusps (emitter's)",
        "trail distance: mean / max > T",
        "curve to path / path to curve",
        "anchor drift: mean / max",
        "advected anchor from the tip: max (units)",
        "key frame (px)",
    )
    out = ""
    for lab, s in summaries.items():
        rows = []
        for name, e in s["strokes"].items():
            trail = e.get("trail_distance_mean")
            rows.append(
                [
                    name,
                    f"from its {e['emit']}" if e.get("emitted") else "no (carried)",
                    _seconds(e),
                    "" if e["arc_ratio_min"] is None else f"{e['arc_ratio_min']:.2f}-{e['arc_ratio_max']:.2f}",
                    f"{e['frames_with_cusps']}"
                    + (f" ({e['emitter_frames_with_cusps']})" if "emitter_frames_with_cusps" in e else ""),
                    "" if trail is None else f"{_pct(trail)} / {_pct(e.get('trail_distance_max_after')) or '-'}",
                    ""
                    if trail is None
                    else f"{_pct(e.get('curve_to_path_mean'))} / {_pct(e.get('path_to_curve_mean'))}",
                    ""
                    if "anchor_drift_mean" not in e
                    else f"{_pct(e['anchor_drift_mean'])} / {_pct(e['anchor_drift_max'])}",
                    "" if "anchor_drift_ws_max" not in e else f"{e['anchor_drift_ws_max']:.3f}",
                    "" if "key_error_px" not in e else f"{e['key_error_px']:.2f}",
                ]
            )
        out += f"<p><b>{html.escape(lab)}</b>-relative advection, {s['frames']} frames</p>" + _table(header, rows)
        if goals:
            for key, text in _GOAL_TEXT.items():
                verdicts = [(n, e["goals"][key]) for n, e in s["strokes"].items() if e["goals"].get(key) is not None]
                if not verdicts:
                    continue
                ok = all(v for _, v in verdicts)
                failed = [n for n, v in verdicts if not v]
                out += (
                    f"<p class='{'ok' if ok else 'bad'}'>{html.escape(lab)}: {html.escape(text.format(**g))} &mdash; "
                    + ("met" if ok else f"NOT met ({html.escape(', '.join(failed))})")
                    + "</p>"
                )
    return out


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TiB"


def _table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


_CSS = """
body{font-family:system-ui,sans-serif;max-width:980px;margin:2em auto;color:#222;line-height:1.45}
h1{font-size:1.6em}h2{font-size:1.2em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.8em}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}img{max-width:100%}
.ok{color:#17702a;font-weight:600}.bad{color:#b3261e;font-weight:600}
.card{background:#262626;padding:10px;border-radius:4px;display:inline-block;margin:.6em 0}
.card img{display:block}
iframe.page{width:100%;border:1px solid #ccc;background:#202020}
"""


def write_report(path, *, title: str, sections: Sequence[tuple[str, str]]) -> Path:
    """Write a self-contained HTML page from ``(heading, html_fragment)`` sections (atomic)."""
    path = Path(path)
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
    ]
    for heading, fragment in sections:
        parts.append(f"<h2>{html.escape(heading)}</h2>{fragment}")
    parts.append("</body></html>")
    write_text(path, "".join(parts), suffix=".html")
    return path


def _note(s: Stage) -> str:
    return "; ".join(x for x in ("beside the others (in a second process)" if s.parallel else "", s.note) if x)


def stages_fragment(log: StageLog) -> str:
    rows = [(s.name, f"{s.seconds:.2f}", f"{s.cpu_seconds:.2f}", _fmt_bytes(s.peak_rss), _note(s)) for s in log.stages]
    rows.append(("total", f"{log.total_seconds:.2f}", f"{sum(s.cpu_seconds for s in log.stages):.2f}", "", ""))
    return _table(("stage", "time (s)", "CPU (s)", "peak RSS", "note"), rows)


def disk_fragment(bytes_on_disk: int, dense_bytes: int, files: int) -> str:
    ratio = dense_bytes / bytes_on_disk if bytes_on_disk else float("nan")
    return _table(
        ("", "value"),
        [
            ("files", files),
            ("bytes on disk (sparse, compressed)", _fmt_bytes(bytes_on_disk)),
            ("dense equivalent (bounding box, float32 x3)", _fmt_bytes(dense_bytes)),
            ("dense / sparse", f"{ratio:.1f}x"),
        ],
    )


def image_fragment(png: bytes, alt: str, *, dark: bool = False) -> str:
    """An inline PNG; ``dark`` puts it on a dark card (a transparent frame's pale strokes stay visible)."""
    if dark:
        return f"<div class='card'><img alt='{html.escape(alt)}' src='{_png_data_uri(png)}'></div>"
    return f"<p><img alt='{html.escape(alt)}' src='{_png_data_uri(png)}'></p>"


def page_fragment(page: str, *, title: str, height: int) -> str:
    """A whole page (``vdbflow view``'s, :func:`vdbflow.app.view.view_page`) inline in an ``<iframe
    srcdoc>``: its script runs, and the report stays one file that works from ``file://``.  The frame
    is ``height`` pixels tall until the page has loaded, then as tall as the page."""
    fit = "try{this.style.height=this.contentDocument.body.scrollHeight+40+'px'}catch(e){}"
    return (
        f"<iframe class='page' title='{html.escape(title)}' height='{int(height)}' onload=\"{fit}\" "
        f"srcdoc='{html.escape(page, quote=True)}'></iframe>"
    )


def accuracy_fragment(
    *,
    vertex_final,
    point_final,
    max_error: float,
    box: float,
    steps: int,
    target_percent: float = 0.07,
    thesis=(1.42, 200.0),
) -> str:
    """The thesis's Table 7.1 in our terms: final positions and the maximum deviation."""
    v = np.asarray(vertex_final, float)
    p = np.asarray(point_final, float)
    pct = 100.0 * max_error / box
    ok = pct <= target_percent
    rows = [
        ("tracked vertex (final)", *(f"{c:.4f}" for c in v)),
        ("advected point (final)", *(f"{c:.4f}" for c in p)),
        ("difference", *(f"{c:.4f}" for c in p - v)),
    ]
    table = _table(("", "x", "y", "z"), rows)
    summary = _table(
        ("", "vdbflow", "thesis (Ellsworth 2018)"),
        [
            ("substeps advected", steps, 1250),
            ("maximum deviation (units)", f"{max_error:.4f}", f"{thesis[0]:.2f}"),
            ("motion box (longest side)", f"{box:.1f}", f"{thesis[1]:.0f}"),
            ("maximum deviation / box", f"{pct:.4f} %", f"{100 * thesis[0] / thesis[1]:.2f} %"),
        ],
    )
    verdict = (
        f"<p class='{'ok' if ok else 'bad'}'>target: at most {target_percent} % of the motion box "
        f"&mdash; {'met' if ok else 'NOT met'}</p>"
    )
    return table + summary + verdict

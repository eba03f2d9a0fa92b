"""USD adapter: the motion export with its ``motion.usda`` beside ``motion.json``.

Owns :func:`export_motion` and :func:`finish_export` as the public API has them
(``write_usd=True`` by default): :mod:`vdbflow.export.writer` writes the cache and calls a
*sidecar* under its merge lock; here that sidecar is :func:`usd_manifest_sidecar`, which
writes the manifest layer (:func:`vdbflow.adapters.usd.manifest.write_usd_manifest`).
"""

from __future__ import annotations

from ...export import writer
from ...io.manifest import Manifest
from .manifest import write_usd_manifest

__all__ = ["export_motion", "finish_export", "usd_manifest_sidecar"]


def usd_manifest_sidecar(manifest: Manifest, extents: list) -> None:
    """The export's sidecar: writes ``motion.usda`` (the stage metrics are the manifest's)."""
    write_usd_manifest(manifest, extent=extents)


def export_motion(motion, out, *, write_usd: bool = True, **options) -> writer.ExportSummary:
    """:func:`vdbflow.export.writer.export_motion`, also writing ``motion.usda`` when ``write_usd``
    (needs ``usd-core``; the stage metrics are ``motion``'s, kept in the manifest)."""
    sidecar = usd_manifest_sidecar if write_usd else None
    return writer.export_motion(motion, out, sidecar=sidecar, **options)


def finish_export(
    manifest: Manifest,
    digest: str,
    sample_boxes: dict,
    *,
    write_usd: bool = True,
):
    """:func:`vdbflow.export.writer.finish_export`, also writing ``motion.usda`` when ``write_usd``
    (with the manifest's stage metrics)."""
    sidecar = usd_manifest_sidecar if write_usd else None
    return writer.finish_export(manifest, digest, sample_boxes, sidecar=sidecar)

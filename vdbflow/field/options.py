"""Advection's option groups in the field layer: how points are integrated, and the history window.

This module owns two frozen value objects, built once (by the CLI or a caller) and passed down
unchanged through :func:`vdbflow.app.advect.advect_keyframe`, :func:`vdbflow.inbetween`,
:func:`vdbflow.advect_sequence` and the Dask tasks of :mod:`vdbflow.app.distributed`, the way
:func:`vdbflow.export.writer.export_motion` groups its options:

* :class:`Integration` -- Runge-Kutta order, steps per substep, time interpolation, sampling
  method, reference frame and what a point outside the field does;
* :class:`Window` -- the history window's settings (:class:`~vdbflow.field.window.HistoryWindow`)
  and the frame it is pre-rolled from.

Their values are checked when they are made (a :class:`~vdbflow.VdbflowError` naming the option).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import VdbflowError
from .integrate import check_order
from .sampling import method_code
from .window import HistoryWindow

__all__ = ["Integration", "Window"]


@dataclass(frozen=True)
class Integration:
    """How points are carried through a motion sequence (frozen; checked when made).

    Attributes
    ----------
    order : {1, 2, 3, 4}
        Euler, RK2, RK3 or RK4 (see :mod:`vdbflow.field.integrate`).
    steps_per_substep : int
        Integration steps per substep interval (>= 1).
    time_interpolation : {"linear", "hold"}
        Blend the two substep grids around each stage's time, or hold the grid at the start of
        each interval.
    method : {"active", "trilinear"}
        Sampling at the edge of the active region (see :func:`vdbflow.sample`).
    frame : None, "world", "camera", Frame, CameraTrack or callable
        The reference frame to integrate in (``docs/reference-frames.md``); ``"camera"`` is
        resolved with the camera by :func:`vdbflow.app.advect.advect_keyframe` (its default);
        :func:`vdbflow.advect_sequence` takes the others.
    outside : {"frame", "world"} or None
        Where a point that finds no velocity goes: with the frame (None, the default) or nowhere
        in the world.
    """

    order: int = 4
    steps_per_substep: int = 1
    time_interpolation: str = "linear"
    method: str = "active"
    frame: Any = None
    outside: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "order", check_order(self.order))
        method_code(self.method)
        if self.time_interpolation not in ("linear", "hold"):
            raise VdbflowError(f"time_interpolation must be 'linear' or 'hold', got {self.time_interpolation!r}")
        s = self.steps_per_substep
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 1:
            raise VdbflowError(f"steps_per_substep must be a positive integer, got {s!r}")
        object.__setattr__(self, "steps_per_substep", int(s))
        if self.outside not in (None, "frame", "world"):
            raise VdbflowError(f"outside must be 'frame' or 'world', got {self.outside!r}")

    @classmethod
    def of(cls, integration: "Integration | None" = None, **fields) -> "Integration":
        """``integration`` (default ``Integration()``) with ``fields`` replaced: the group, or its
        options given one by one (as :func:`vdbflow.advect_sequence` still takes them)."""
        if integration is not None and not isinstance(integration, Integration):
            raise VdbflowError(f"integration must be an Integration, got {type(integration).__name__}")
        base = integration if integration is not None else cls()
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(fields) - names)
        if unknown:
            raise TypeError(f"unexpected keyword argument(s) {', '.join(map(repr, unknown))}")
        return dataclasses.replace(base, **fields) if fields else base


@dataclass(frozen=True)
class Window:
    """The history window of an advection from a key frame (frozen; checked when made).

    Attributes
    ----------
    history : HistoryWindow or None
        The window's settings (None: integrate through the raw grids).
    window_from : float or None
        The frame from which the window is pre-rolled before the key frame (forward pass only;
        None: it starts at the key).
    """

    history: HistoryWindow | None = None
    window_from: float | None = None

    def __post_init__(self) -> None:
        if self.history is not None and not isinstance(self.history, HistoryWindow):
            raise VdbflowError(f"window history must be a HistoryWindow or None, got {type(self.history).__name__}")
        if self.window_from is not None:
            try:
                f = float(self.window_from)
            except (TypeError, ValueError):
                f = math.nan
            if not math.isfinite(f):
                raise VdbflowError(f"window_from must be a frame number, got {self.window_from!r}")
            object.__setattr__(self, "window_from", f)

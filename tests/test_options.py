"""field.options: advection's option groups are frozen, checked when made, and reach advect_sequence."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import vdbflow
from vdbflow import HistoryWindow, SparseGrid, Transform
from vdbflow.core.errors import VdbflowError
from vdbflow.field.options import Integration, Window


def test_integration_defaults_and_checks():
    ig = Integration()
    assert (ig.order, ig.steps_per_substep, ig.time_interpolation, ig.method, ig.frame, ig.outside) == (
        4,
        1,
        "linear",
        "active",
        None,
        None,
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        ig.order = 2
    for bad, match in (
        (dict(order=5), "order must be one of"),
        (dict(order=True), "order must be one of"),
        (dict(steps_per_substep=0), "steps_per_substep must be a positive integer"),
        (dict(steps_per_substep=1.5), "steps_per_substep must be a positive integer"),
        (dict(time_interpolation="cubic"), "time_interpolation must be 'linear' or 'hold'"),
        (dict(method="nearest"), "unknown sampling method 'nearest'"),
        (dict(outside="nowhere"), "outside must be 'frame' or 'world'"),
    ):
        with pytest.raises(VdbflowError, match=match):
            Integration(**bad)


def test_integration_of_replaces_fields_and_refuses_unknown_ones():
    base = Integration(order=2, method="trilinear")
    assert Integration.of(base) is base
    assert Integration.of(None, order=1) == Integration(order=1)
    assert Integration.of(base, steps_per_substep=3) == Integration(order=2, method="trilinear", steps_per_substep=3)
    with pytest.raises(TypeError, match="'steps'"):
        Integration.of(base, steps=3)
    with pytest.raises(VdbflowError, match="integration must be an Integration"):
        Integration.of({"order": 2})


def test_window_checks():
    w = Window(HistoryWindow(max_age=4), 2)
    assert w.window_from == 2.0 and isinstance(w.window_from, float)
    assert Window().history is None and Window().window_from is None
    with pytest.raises(VdbflowError, match="HistoryWindow or None"):
        Window("on")
    with pytest.raises(VdbflowError, match="window_from must be a frame number"):
        Window(None, float("nan"))


def _seq():
    n = 4
    c = np.stack(np.meshgrid(*[np.arange(-n, n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    v = np.tile(np.array([[2.0, 0.0, -1.0]], np.float32), (len(c), 1))
    g = SparseGrid.from_coords(c, v, transform=Transform.uniform(1.0), name="vel")
    return vdbflow.MotionSequence.from_grids([g] * 5, np.linspace(0.0, 1.0, 5))


def test_advect_sequence_takes_the_group_or_its_fields_one_by_one():
    seq = _seq()
    p = [[0.0, 0.0, 0.0]]
    by_group = vdbflow.advect_sequence(seq, p, 0.0, 1.0, integration=Integration(order=2, steps_per_substep=2))
    by_fields = vdbflow.advect_sequence(seq, p, 0.0, 1.0, order=2, steps_per_substep=2, progress=False)
    assert by_group.xyz_ws.shape == (9, 1, 3)  # 4 intervals x 2 steps + the start
    np.testing.assert_array_equal(by_group.xyz_ws, by_fields.xyz_ws)
    np.testing.assert_allclose(by_group.xyz_ws[-1, 0], [2.0, 0.0, -1.0])
    with pytest.raises(VdbflowError, match="steps_per_substep must be a positive integer"):
        vdbflow.advect_sequence(seq, p, 0.0, 1.0, integration=Integration(), steps_per_substep=0)
    ib = vdbflow.inbetween(seq, p, [[2.0, 0.1, -1.0]], t_a=0.0, t_b=1.0, integration=Integration(order=1))
    np.testing.assert_allclose(ib.xyz_ws[-1], [[2.0, 0.1, -1.0]])

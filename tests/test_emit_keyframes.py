"""Emitted strokes in key frames: the Emission value, SVG data-emit/data-trail/data-air, JSON emit/trail/air."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vdbflow import StrokeError
from vdbflow.core.strokes import Emission, Stroke, Stroke2D
from vdbflow.io.keyframes import read_keyframe, write_strokes_json

SVG = """<svg xmlns="http://www.w3.org/2000/svg" width="200" height="100" data-frame="3">
 <path id="tip" d="M 10 50 L 90 50" stroke="black" data-emit="start" data-trail="0.45s" data-air="camera"/>
 <path id="tail" d="M 10 20 C 30 10 60 30 90 20" stroke="black" data-emit="END" data-trail="0.3"/>
 <path id="drift" d="M 10 80 L 90 80" stroke="black" data-emit="end" data-air="wind=1, 0 ,-2.5"/>
 <path id="body" d="M 100 10 L 150 10" stroke="black"/>
</svg>
"""


def svg(tmp_path, body, name="key.svg"):
    p = tmp_path / name
    p.write_text(f'<svg xmlns="http://www.w3.org/2000/svg" width="200" height="100">{body}</svg>')
    return p


def test_svg_attributes_make_emitted_strokes(tmp_path):
    p = tmp_path / "key.svg"
    p.write_text(SVG)
    s = {x.name: x for x in read_keyframe(p).strokes}
    assert s["tip"].emission == Emission("start", 0.45, "camera")
    assert s["tail"].emission == Emission("end", 0.3, "world")
    assert s["drift"].emission.end == "end" and s["drift"].emission.trail is None
    assert s["drift"].emission.air_kind == "wind"
    np.testing.assert_array_equal(s["drift"].emission.wind, [1.0, 0.0, -2.5])
    assert s["body"].emission is None


@pytest.mark.parametrize(
    "attrs, match",
    [
        ('data-emit="middle"', "emit must be 'start' or 'end'"),
        ('data-emit="start" data-trail="fast"', "trail must be a duration"),
        ('data-emit="start" data-trail="-1s"', "positive number of seconds"),
        ('data-emit="start" data-trail="0"', "positive number of seconds"),
        ('data-emit="start" data-air="water"', "air must be 'world', 'camera' or 'wind"),
        ('data-emit="start" data-air="wind=1,2"', "air must be"),
        ('data-emit="start" data-air="wind=1,2,nan"', "air must be"),
        ('data-trail="0.4s"', "data-trail needs data-emit"),
        ('data-air="camera"', "data-air needs data-emit"),
    ],
)
def test_bad_svg_emission_names_the_file_and_element(tmp_path, attrs, match):
    p = svg(tmp_path, f'<path id="bad" d="M 0 0 L 10 10" stroke="black" {attrs}/>')
    with pytest.raises(StrokeError, match=match) as e:
        read_keyframe(p)
    assert str(p) in str(e.value) and "'bad'" in str(e.value)


def test_closed_path_cannot_be_emitted(tmp_path):
    p = svg(tmp_path, '<path id="loop" d="M 0 0 L 10 0 L 10 10 Z" stroke="black" data-emit="start"/>')
    with pytest.raises(StrokeError, match="'loop'.*open path"):
        read_keyframe(p)
    with pytest.raises(StrokeError, match="closed stroke cannot be emitted"):
        Stroke2D(np.zeros((4, 2)), closed=True, emission=Emission("start"))


def test_emission_value():
    e = Emission.parse(" Start ", "1.5 s", "WIND=0 1 0")
    assert e == Emission("start", 1.5, "wind=0.0,1.0,0.0") and e.air_kind == "wind"
    assert Emission("end").air == "world" and Emission("end").wind is None
    assert Emission.parse("end", 2).trail == 2.0
    with pytest.raises(StrokeError, match="trail must be"):
        Emission.parse("end", True)
    with pytest.raises(StrokeError, match="Emission or None"):
        Stroke(np.zeros((4, 3)), emission="start")
    s = Stroke(np.zeros((4, 3)), emission=e)
    assert s.replace(points=np.ones((4, 3))).emission == e


def test_json_round_trip_and_versions(tmp_path):
    p = tmp_path / "key.svg"
    p.write_text(SVG)
    kf = read_keyframe(p)
    out = tmp_path / "key.json"
    write_strokes_json(out, kf.strokes, width=kf.width, height=kf.height, frame=kf.frame)
    doc = json.loads(out.read_text())
    assert doc["version"] == 2
    assert doc["strokes"][0]["emit"] == "start" and doc["strokes"][0]["trail"] == 0.45
    assert doc["strokes"][0]["air"] == "camera" and "emit" not in doc["strokes"][3]
    back = {s.name: s.emission for s in read_keyframe(out).strokes}
    assert back == {s.name: s.emission for s in kf.strokes}
    # no emitted stroke: version 1, as older vdbflow wrote (and reads)
    plain = tmp_path / "plain.json"
    write_strokes_json(plain, kf.strokes[3:], width=kf.width, height=kf.height)
    assert json.loads(plain.read_text())["version"] == 1
    # version 1 has no emit keys
    doc["version"] = 1
    out.write_text(json.dumps(doc))
    with pytest.raises(StrokeError, match="unknown keys"):
        read_keyframe(out)


@pytest.mark.parametrize(
    "extra, match",
    [
        ({"emit": "side"}, "emit must be"),
        ({"emit": "start", "trail": "soon"}, "trail must be"),
        ({"emit": "start", "air": 3}, "air must be"),
        ({"trail": 0.5}, "trail needs emit"),
    ],
)
def test_bad_json_emission(tmp_path, extra, match):
    doc = {
        "schema": "vdbflow.strokes",
        "version": 2,
        "width": 100,
        "height": 100,
        "strokes": [{"name": "a", "points": [[0, 0], [1, 1], [2, 2], [3, 3]], **extra}],
    }
    p = tmp_path / "k.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(StrokeError, match=match) as e:
        read_keyframe(p)
    assert str(p) in str(e.value) and "'a'" in str(e.value)


def test_lifting_keeps_the_emission():
    from vdbflow.core.camera import Camera
    from vdbflow.draw.lift import lift_strokes

    cam = Camera.look_at((0, 0, 10), (0, 0, 0), focal_length=50, horizontal_aperture=20, vertical_aperture=20)
    e = Emission("end", 0.5, "wind=1,0,0")
    s2 = Stroke2D(np.array([[10.0, 50], [40, 50], [60, 50], [90, 50]]), depth=10.0, canvas=(100, 100), emission=e)
    (s3,) = lift_strokes([s2], cam, 0.0)
    assert s3.emission == e

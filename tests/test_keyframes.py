"""Key frames: every SVG element kind, styles, transforms, the JSON format and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tests.test_view import browser  # noqa: F401 (the headless Chromium fixture)
from vdbflow import StrokeError
from vdbflow.core.strokes import Stroke2D
from vdbflow.io.keyframes import (
    DroppedElementWarning,
    load_keyframe,
    read_keyframe,
    read_strokes_json,
    write_strokes_json,
)

SVG = """<svg xmlns="http://www.w3.org/2000/svg" width="400" height="200" viewBox="0 0 800 400" data-frame="1">
 <g transform="translate(100,50)" opacity="1">
  <circle id="ring" cx="100" cy="100" r="40" stroke="#ff0000" stroke-width="6" fill="none" data-depth="12.5"/>
 </g>
 <ellipse id="egg" cx="400" cy="200" rx="60" ry="30" transform="rotate(30 400 200)" stroke="blue" fill="#00ff00" fill-opacity="0.5"/>
 <path id="wave" d="M 10 10 Q 50 90 90 10 C 120 -20 150 40 180 10 L 200 50 A 40 20 0 0 1 280 50" stroke="black"
       stroke-opacity="0.5" opacity="0.8" fill="none"/>
 <path id="two" d="M 0 0 L 10 0 L 10 10 Z M 20 20 L 30 30" stroke="#808080"/>
 <polyline id="pl" points="0,0 10,5 20,0" stroke="black" fill="none"/>
 <polygon id="pg" points="0,0 10,0 5,8" stroke="black"/>
 <line id="ln" x1="0" y1="0" x2="40" y2="20" stroke="black"/>
 <rect id="box" x="500" y="50" width="100" height="60" rx="10" stroke="black" fill="white"/>
</svg>
"""


@pytest.fixture
def svg_file(tmp_path):
    p = tmp_path / "key.svg"
    p.write_text(SVG)
    return p


def by_name(strokes):
    return {s.name: s for s in strokes}


def test_svg_elements_become_exact_strokes(svg_file):
    kf = read_keyframe(svg_file)
    assert (kf.width, kf.height, kf.frame) == (400, 200, 1)
    s = by_name(kf.strokes)
    assert list(s) == ["ring", "egg", "wave", "two", "two.1", "pl", "pg", "ln", "box"]
    # the circle: viewBox halves everything, the group translates
    ring = s["ring"]
    assert ring.closed and ring.is_rational and ring.degree == 3 and ring.depth == 12.5
    p = ring.evaluate(np.linspace(*ring.domain, 2001))
    np.testing.assert_allclose(np.hypot(p[:, 0] - 100, p[:, 1] - 75), 20, atol=1e-9)
    assert ring.style.color == (1, 0, 0) and ring.style.width == pytest.approx(3) and ring.style.fill is None
    assert ring.canvas == (400, 200)
    # the rotated ellipse is exact under its transform
    egg = s["egg"]
    q = egg.evaluate(np.linspace(*egg.domain, 999)) - [200, 100]
    a = math.radians(-30)
    r = q @ np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]).T
    np.testing.assert_allclose((r[:, 0] / 30) ** 2 + (r[:, 1] / 15) ** 2, 1, atol=1e-9)
    assert egg.style.fill == (0, 1, 0) and egg.style.fill_opacity == pytest.approx(0.5)


def test_path_segments_convert_exactly(svg_file):
    wave = by_name(load_keyframe(svg_file))["wave"]
    assert not wave.closed and wave.style.opacity == pytest.approx(0.4)
    # knots: one span per segment (quad, cubic, line, arc of 180 degrees = 2 pieces)
    assert np.array_equal(wave.span_breaks(), [0, 1, 2, 3, 4, 5])
    t = np.linspace(0, 1, 51)[:, None]
    quad = ((1 - t) ** 2 * [10, 10] + 2 * (1 - t) * t * [50, 90] + t**2 * [90, 10]) / 2
    np.testing.assert_allclose(wave.evaluate(t[:, 0]), quad, atol=1e-9)
    cub = (
        (1 - t) ** 3 * [90, 10] + 3 * (1 - t) ** 2 * t * [120, -20] + 3 * (1 - t) * t**2 * [150, 40] + t**3 * [180, 10]
    ) / 2
    np.testing.assert_allclose(wave.evaluate(1 + t[:, 0]), cub, atol=1e-9)
    # the arc: ellipse rx 40, ry 20 around (240, 50) in user units
    arc = wave.evaluate(3 + 2 * t[:, 0]) * 2 - [240, 50]
    np.testing.assert_allclose((arc[:, 0] / 40) ** 2 + (arc[:, 1] / 20) ** 2, 1, atol=1e-9)
    np.testing.assert_allclose(wave.evaluate([5.0])[0], [140, 25], atol=1e-9)


def test_subpaths_polys_and_rect(svg_file):
    s = by_name(load_keyframe(svg_file))
    assert s["two"].closed and not s["two.1"].closed
    assert s["two"].style.fill == (0, 0, 0)  # SVG's default fill, closed subpath only
    assert s["two.1"].style.fill is None
    np.testing.assert_allclose(s["two"].evaluate([0, 1, 2, 3]), [[0, 0], [5, 0], [5, 5], [0, 0]], atol=1e-12)
    assert not s["pl"].closed and s["pg"].closed
    np.testing.assert_allclose(s["ln"].evaluate([0, 0.5, 1]), [[0, 0], [10, 5], [20, 10]], atol=1e-12)
    box = s["box"]
    assert box.closed and box.is_rational
    p = box.evaluate(np.linspace(*box.domain, 4001))
    assert p[:, 0].min() == pytest.approx(250) and p[:, 0].max() == pytest.approx(300)
    assert p[:, 1].min() == pytest.approx(25) and p[:, 1].max() == pytest.approx(55)


def test_inkscape_style_file(tmp_path):
    p = tmp_path / "ink.svg"
    p.write_text("""<?xml version="1.0" encoding="UTF-8" standalone="no"?>
<svg xmlns:inkscape="http://www.inkscape.org/namespaces/inkscape" xmlns="http://www.w3.org/2000/svg"
     width="210mm" height="100mm" viewBox="0 0 210 100">
  <defs><linearGradient id="lg"><stop offset="0" style="stop-color:#000"/></linearGradient></defs>
  <g inkscape:groupmode="layer" id="layer1" transform="translate(-10,5)">
    <path style="fill:none;stroke:#ff0000;stroke-width:2;stroke-opacity:0.8" id="trail"
          d="m 20,20 c 10,0 20,10 30,10 s 20,-10 30,-10 h 20 v 10 z" data-depth="4"/>
    <text x="10" y="10">a caption</text>
    <circle style="fill:url(#lg);stroke:#00f" cx="100" cy="50" r="5" id="dot"/>
  </g>
</svg>""")
    kf = read_keyframe(p)
    mm = 96 / 25.4  # svgelements' default: 96 px per inch
    assert kf.width == pytest.approx(210 * mm, rel=1e-5) and kf.height == pytest.approx(100 * mm, rel=1e-5)
    trail, dot = kf.strokes
    assert trail.name == "trail" and trail.closed and trail.depth == 4
    assert trail.style.width == pytest.approx(2 * mm, rel=1e-5) and trail.style.opacity == pytest.approx(0.8)
    np.testing.assert_allclose(trail.points[0], [10 * mm, 25 * mm], rtol=1e-5)  # relative commands, transform, units
    # the smooth cubic reflects the previous control point
    np.testing.assert_allclose(trail.points[4], np.array([50, 35]) * mm, rtol=1e-5)
    assert dot.style.fill is None  # gradients are not drawn


def test_json_round_trip(svg_file, tmp_path):
    kf = read_keyframe(svg_file)
    out = tmp_path / "key.json"
    write_strokes_json(out, kf.strokes, width=kf.width, height=kf.height, frame=kf.frame)
    back = read_keyframe(out)
    assert back.frame == 1 and len(back.strokes) == len(kf.strokes)
    for a, b in zip(kf.strokes, back.strokes):
        assert a.name == b.name and a.closed == b.closed and a.style == b.style and a.depth == b.depth
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.knots, b.knots)


def test_json_minimal_stroke(tmp_path):
    p = tmp_path / "k.json"
    p.write_text(
        json.dumps(
            {
                "schema": "vdbflow.strokes",
                "version": 1,
                "width": 100,
                "height": 50,
                "strokes": [{"points": [[0, 0], [10, 0], [20, 5], [30, 0]], "depth": 4}],
            }
        )
    )
    (s,) = read_strokes_json(p).strokes
    assert s.degree == 3 and s.depth == 4 and s.name == "stroke-0"
    np.testing.assert_array_equal(s.knots, [0, 0, 0, 0, 1, 1, 1, 1])


@pytest.mark.parametrize(
    "text, match",
    [
        ("<svg", "not a readable SVG"),
        ("<svg xmlns='http://www.w3.org/2000/svg' width='10' height='10'><g/></svg>", "no strokes"),
        (
            "<svg xmlns='http://www.w3.org/2000/svg' width='10' height='10'><path d='Z'/><circle r='0'/></svg>",
            "no strokes",
        ),
        (
            "<svg xmlns='http://www.w3.org/2000/svg' width='10' height='10'><path d='M0 0 L 1 1' opacity='nan'/></svg>",
            "element <path>: opacity='nan' is not finite",
        ),
        ("<svg xmlns='http://www.w3.org/2000/svg' width='0' height='10'><path d='M0 0 L 1 1'/></svg>", "width/height"),
        (
            "<svg xmlns='http://www.w3.org/2000/svg' width='10' height='10'><path d='M0 0 L 1 1' "
            "data-depth='far'/></svg>",
            "data-depth='far' is not a number",
        ),
        (
            "<svg xmlns='http://www.w3.org/2000/svg' width='10' height='10'><path d='M0 0 L 1 1' "
            "data-depth='-2'/></svg>",
            "must be positive",
        ),
    ],
)
@pytest.mark.filterwarnings("ignore::vdbflow.io.keyframes.DroppedElementWarning")  # the elements left out
def test_malformed_svg(tmp_path, text, match):
    p = tmp_path / "bad.svg"
    p.write_text(text)
    with pytest.raises(StrokeError, match=match) as info:
        load_keyframe(p)
    assert "bad.svg" in str(info.value)


@pytest.mark.parametrize(
    "doc, match",
    [
        ("{", "not valid JSON"),
        ('{"schema": "other", "version": 1}', "not a 'vdbflow.strokes' file"),
        ('{"schema": "vdbflow.strokes", "version": 9, "width": 1, "height": 1, "strokes": []}', "newer"),
        ('{"schema": "vdbflow.strokes", "version": 1, "width": 1, "height": 1, "strokes": []}', "non-empty"),
        (
            '{"schema": "vdbflow.strokes", "version": 1, "width": 1, "height": 1, "strokes": [{"points": [[0,0]]}]}',
            "at least 4 control points",
        ),
        (
            '{"schema": "vdbflow.strokes", "version": 1, "width": 1, "height": 1, "strokes": [{"points": "ab"}]}',
            "must be numbers|shape",
        ),
        (
            '{"schema": "vdbflow.strokes", "version": 1, "width": 1, "height": 1, "strokes": [{"pts": []}]}',
            "unknown keys",
        ),
        (
            '{"schema": "vdbflow.strokes", "version": 1, "width": 1, "height": 1, '
            '"strokes": [{"points": [[0,0],[1,1],[2,2],[3,3]], "style": {"color": [5,0,0]}}]}',
            "0..1",
        ),
    ],
)
def test_malformed_json(tmp_path, doc, match):
    p = tmp_path / "bad.json"
    p.write_text(doc)
    with pytest.raises(StrokeError, match=match) as info:
        load_keyframe(p)
    assert "bad.json" in str(info.value)


def test_missing_and_unknown_files(tmp_path):
    with pytest.raises(StrokeError, match="no such key-frame file"):
        load_keyframe(tmp_path / "none.svg")
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(StrokeError, match="unknown key-frame format"):
        load_keyframe(tmp_path / "x.txt")


def test_depth_hint_attribute(tmp_path):
    p = tmp_path / "h.svg"
    p.write_text(
        "<svg xmlns='http://www.w3.org/2000/svg' width='10' height='10'>"
        "<path id='far' d='M0 0 L 5 5' stroke='red' data-depth-hint='70'/></svg>"
    )
    (s,) = load_keyframe(p)
    assert s.depth_hint == 70 and s.depth is None
    out = tmp_path / "h.json"
    write_strokes_json(out, [s], width=10, height=10)
    assert load_keyframe(out)[0].depth_hint == 70
    p.write_text(p.read_text().replace("'70'", "'-1'"))
    with pytest.raises(StrokeError, match="data-depth-hint must be positive"):
        load_keyframe(p)


def test_taper_and_fade_along_a_path(tmp_path):
    p = tmp_path / "t.svg"
    p.write_text(
        "<svg xmlns='http://www.w3.org/2000/svg' width='100' height='50'>"
        "<path id='three' d='M0 0 L 40 0 L 80 20' stroke='red' stroke-width='8' data-taper='1 0.5 0'/>"
        "<path id='ends' d='M0 10 L 40 10 L 80 30' stroke='red' data-taper='1 0' data-fade='1 0.25'/>"
        "<path id='plain' d='M0 40 L 80 40' stroke='red'/></svg>"
    )
    s = by_name(load_keyframe(p))
    # one factor per node (node i at parameter i), or two for the start and the end, linear in between
    assert s["three"].style.profile == ((0.0, 1.0, 1.0), (1.0, 0.5, 1.0), (2.0, 0.0, 1.0))
    assert s["ends"].style.profile == ((0.0, 1.0, 1.0), (1.0, 0.5, 0.625), (2.0, 0.0, 0.25))
    assert s["plain"].style.profile is None and s["three"].style.width == 8
    out = tmp_path / "t.json"  # the JSON style carries it
    write_strokes_json(out, list(s.values()), width=100, height=50)
    assert [b.style for b in load_keyframe(out)] == [a.style for a in s.values()]
    for attr, match in (
        ("data-taper='1 0 0 1'", "lists 4 numbers"),
        ("data-fade='1'", "two or more numbers"),
        ("data-taper='1 -1'", "two or more numbers"),
        ("data-fade='a b'", "not a number or a list of numbers"),
    ):
        p.write_text(
            f"<svg xmlns='http://www.w3.org/2000/svg' width='10' height='10'><path id='x' d='M0 0 L 5 5 L 9 9' "
            f"stroke='red' {attr}/></svg>"
        )
        with pytest.raises(StrokeError, match=match):
            load_keyframe(p)


GRADIENTS = """<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink"
 width="200" height="100" viewBox="0 0 100 50">
 <defs>
  <linearGradient id="stops"><stop offset="0" style="stop-color:#ff0000;stop-opacity:1"/>
   <stop offset="100%" style="stop-color:#0000ff;stop-opacity:0.5"/></linearGradient>
  <linearGradient id="user" xlink:href="#stops" x1="5" y1="0" x2="25" y2="0" gradientUnits="userSpaceOnUse"/>
  <linearGradient id="turned" xlink:href="#stops" x1="0" y1="0" x2="40" y2="0" gradientUnits="userSpaceOnUse"
   gradientTransform="rotate(90)"/>
  <linearGradient id="mirror" xlink:href="#stops" x2="50%" spreadMethod="reflect"/>
  <radialGradient id="round" xlink:href="#stops" cx="50" cy="40" r="20" gradientUnits="userSpaceOnUse"/>
  <linearGradient id="empty"/>
  <linearGradient id="solid"><stop offset="0" stop-color="#00ff00"/></linearGradient>
 </defs>
 <g transform="translate(5,0)"><path id="user" d="M 5 10 L 25 10" stroke="url(#user)" stroke-width="4"
   transform="scale(2 1)" fill="none" data-taper="1 0.5"/></g>
 <path id="turned" d="M 60 0 L 60 40" stroke="url(#turned)" fill="none"/>
 <path id="box" d="M 10 30 L 90 32" style="stroke:url(#mirror);fill:none"/>
 <path id="round" d="M 30 40 L 70 40" stroke="url(#round)" fill="none"/>
 <path id="empty" d="M 0 45 L 10 45" stroke="url(#empty)" fill="none"/>
 <path id="solid" d="M 0 48 L 10 48" stroke="url(#solid)" fill="none"/>
</svg>
"""


def test_a_gradient_drawing_is_parsed_as_xml_once(tmp_path, monkeypatch):
    """The nested-<svg> check and the paint servers take one ElementTree parse of the key file
    (svgelements' own passes aside); the strokes read are those of the gradient test below."""
    import xml.etree.ElementTree as ET

    p = tmp_path / "g.svg"
    p.write_text(GRADIENTS)
    calls = []
    parse = ET.parse
    monkeypatch.setattr(ET, "parse", lambda source, *a, **kw: calls.append(str(source)) or parse(source, *a, **kw))
    s = by_name(load_keyframe(p))
    assert calls == [str(p)]
    assert {"user", "turned", "box", "solid"} <= set(s) and s["user"].style.color_profile is not None


def test_gradient_strokes_become_colour_along_the_curve(tmp_path):
    p = tmp_path / "g.svg"
    p.write_text(GRADIENTS)
    s = by_name(load_keyframe(p))

    def look(name, x):
        st, c = s[name].style, s[name]
        u = np.interp(x, c.evaluate(c.sample_params(64))[:, 0], c.sample_params(64))
        return st.colors_at([u])[0], st.factors_at([u])[1][0] * st.opacity

    # userSpaceOnUse in the element's own space (its transforms), through the href chain: red at
    # local x 5 (viewport 30), blue at 25 (viewport 110); the stops' opacity 1 -> 0.5 times the fade
    for x, t in ((30, 0.0), (50, 0.25), (70, 0.5), (90, 0.75)):
        rgb, a = look("user", x)
        np.testing.assert_allclose(rgb, [1 - t, 0, t], atol=1 / 255)
        assert a == pytest.approx(1 - 0.5 * t, abs=1 / 255)
    assert s["user"].style.factors_at([0, 1])[0].tolist() == [1.0, 0.5]  # the taper kept
    # the gradient's own transform: rotated 90 degrees, it runs down the vertical path
    c = s["turned"]
    y = c.evaluate([c.domain[0], c.domain[1]])[:, 1]
    assert y.tolist() == [0.0, 80.0]
    np.testing.assert_allclose(c.style.colors_at(list(c.domain)), [[1, 0, 0], [0, 0, 1]], atol=1 / 255)
    # objectBoundingBox (the default): half the box, then reflected back
    for x, t in ((20, 0.0), (60, 0.5), (100, 1.0), (140, 0.5), (180, 0.0)):
        np.testing.assert_allclose(look("box", x)[0], [1 - t, 0, t], atol=1 / 255)
    # radial: red at the centre, blue at the radius
    for x, t in ((60, 1.0), (80, 0.5), (100, 0.0), (120, 0.5), (140, 1.0)):
        np.testing.assert_allclose(look("round", x)[0], [1 - t, 0, t], atol=2 / 255)
    # no stops: no paint (SVG's rule); one stop: one colour, a uniform style
    assert s["empty"].style.width == 0
    assert s["solid"].style.color == (0.0, 1.0, 0.0) and s["solid"].style.color_profile is None
    # the JSON style carries it
    out = tmp_path / "g.json"
    write_strokes_json(out, list(s.values()), width=200, height=100)
    assert [b.style for b in load_keyframe(out)] == [a.style for a in s.values()]


@pytest.mark.parametrize(
    "defs, stroke, match",
    [
        ("", "url(#nothing)", "names no element"),
        ("<pattern id='pat'/>", "url(#pat)", "is a <pattern>; only gradients"),
        ("<linearGradient id='a' xlink:href='#b'/><linearGradient id='b' xlink:href='#a'/>", "url(#a)", "itself"),
        ("<radialGradient id='f' fr='2'><stop offset='0' stop-color='red'/></radialGradient>", "url(#f)", "focal"),
        ("<linearGradient id='o'><stop offset='x' stop-color='red'/></linearGradient>", "url(#o)", "offset"),
        (
            "<linearGradient id='h'><stop offset='0' stop-color='red'/><stop offset='1' stop-color='blue'/></linearGradient>",
            "url(#h)",
            "no width",
        ),
    ],
)
def test_bad_gradient_strokes_are_refused_naming_the_element(tmp_path, defs, stroke, match):
    p = tmp_path / "g.svg"
    y0 = 9 if stroke == "url(#h)" else 0  # a horizontal line: a box of no height
    p.write_text(
        "<svg xmlns='http://www.w3.org/2000/svg' xmlns:xlink='http://www.w3.org/1999/xlink' width='10' height='10'>"
        f"<defs>{defs}</defs><path id='line' d='M0 {y0} L 9 9' stroke='{stroke}'/></svg>"
    )
    with pytest.raises(StrokeError, match=f"g.svg: element 'line'.*{match}"):
        load_keyframe(p)


RED_BLUE = (
    "<linearGradient id='g'{}><stop offset='0' stop-color='red'/><stop offset='1' stop-color='blue'/></linearGradient>"
)


def gradient_svg(tmp_path, defs, path, head="width='10' height='10'"):
    p = tmp_path / "g.svg"
    p.write_text(
        f"<svg xmlns='http://www.w3.org/2000/svg' xmlns:xlink='http://www.w3.org/1999/xlink' {head}>"
        f"<defs>{defs}</defs>{path}<path id='kept' d='M0 0 L 9 5' stroke='red'/></svg>"
    )
    return p


@pytest.mark.parametrize("transform", ["scale(0)", "scale(1 0)", "matrix(1 2 2 4 0 0)"])
@pytest.mark.parametrize(
    "paint",
    [
        "stroke='url(#g)'",
        "stroke='red'",  # a plain colour: dropped the same way (it was read as a line of width 0)
        "stroke='red' vector-effect='non-scaling-stroke'",  # its width not scaled to 0 by the transform
        "fill='red' stroke='none'",  # a fill: SVG renders none of it either
    ],
)
@pytest.mark.parametrize("where", ["element", "group"])
def test_a_flattening_transform_drops_the_element(tmp_path, transform, paint, where):
    d = "M0 0 L 9 9 L 0 9 Z" if "fill" in paint else "M0 0 L 9 9"
    el = f"<path id='flat' d='{d}' {paint}" + (f" transform='{transform}'/>" if where == "element" else "/>")
    p = gradient_svg(
        tmp_path,
        RED_BLUE.format(" gradientUnits='userSpaceOnUse' x2='9'"),
        el if where == "element" else f"<g transform='{transform}'>{el}</g>",
    )
    with pytest.warns(DroppedElementWarning, match="g.svg: element 'flat'.*transform flattens it"):
        assert [s.name for s in load_keyframe(p)] == ["kept"]
    with pytest.raises(StrokeError, match="g.svg: element 'flat'.*transform flattens it"):
        read_keyframe(p, strict=True)


def test_user_space_percentages_measure_the_viewbox(tmp_path):
    # the viewport is 10 times the viewBox: 100% is the viewBox's 100 user units (as a browser draws it)
    head = "width='1000' height='500' viewBox='0 0 100 50'"
    defs = (
        RED_BLUE.format(" gradientUnits='userSpaceOnUse' x2='100%'")
        + RED_BLUE.replace("'g'", "'d'").format(" gradientUnits='userSpaceOnUse'")  # x2 defaults to 100%
        + "<radialGradient id='r' gradientUnits='userSpaceOnUse'><stop offset='0' stop-color='red'/>"
        "<stop offset='1' stop-color='blue'/></radialGradient>"  # centre 50% 50%, r 50% of the diagonal
    )
    paths = (
        "<path id='x' d='M0 10 L 100 10' stroke='url(#g)'/><path id='dflt' d='M0 20 L 100 20' stroke='url(#d)'/>"
        "<path id='round' d='M50 25 L 80 25' stroke='url(#r)'/>"
    )
    s = by_name(load_keyframe(gradient_svg(tmp_path, defs, paths, head)))
    for name in ("x", "dflt"):
        np.testing.assert_allclose(s[name].style.colors_at(list(s[name].domain)), [[1, 0, 0], [0, 0, 1]], atol=1 / 255)
    # radial: r = 50% of hypot(100, 50) / sqrt(2) = 39.5 user units; the path's end is 30 from the centre
    c = s["round"]
    t = 30 / (0.5 * math.hypot(100, 50) / math.sqrt(2))
    np.testing.assert_allclose(c.style.colors_at(list(c.domain)), [[1, 0, 0], [1 - t, 0, t]], atol=2 / 255)


@pytest.mark.browser
def test_user_space_percentages_as_chromium_draws_them(tmp_path, browser):  # noqa: F811 (the fixture)
    """The colours read along gradient strokes whose percentages measure a viewBox of another size
    than the viewport are those Chromium paints there."""
    from tests.test_view import browser_raster

    head = "width='400' height='200' viewBox='0 0 100 50'"
    defs = (
        RED_BLUE.format(" gradientUnits='userSpaceOnUse' x1='10%' x2='90%'")
        + RED_BLUE.replace("'g'", "'d'").format(" gradientUnits='userSpaceOnUse'")
        + "<radialGradient id='r' gradientUnits='userSpaceOnUse' cx='50%' cy='75%' r='40%'>"
        "<stop offset='0' stop-color='red'/><stop offset='1' stop-color='blue'/></radialGradient>"
    )
    paths = (
        "<path id='x' d='M0 10 L 100 10' stroke='url(#g)' stroke-width='6'/>"
        "<path id='dflt' d='M0 25 L 100 25' stroke='url(#d)' stroke-width='6'/>"
        "<path id='round' d='M50 40 L 100 40' stroke='url(#r)' stroke-width='6'/>"
    )
    p = gradient_svg(tmp_path, defs, paths, head)
    s = by_name(load_keyframe(p))
    page = browser_raster(browser, p.read_bytes(), 400, 200)
    for name, y, xs in (
        ("x", 40, range(8, 400, 16)),
        ("dflt", 100, range(8, 400, 16)),
        ("round", 160, range(204, 400, 16)),
    ):
        c = s[name]
        u = c.sample_params(256)
        at = np.interp(list(xs), c.evaluate(u)[:, 0], u)
        px = page[y, list(xs)]
        assert np.all(px[:, 3] > 0.99)
        np.testing.assert_allclose(px[:, :3], c.style.colors_at(at), atol=3 / 255)


@pytest.mark.parametrize(
    "attrs, stop, match",
    [
        (" x1='nan'", "0", "gradient #g: gradient coordinate 'nan' is not a finite number"),
        (" x2='inf'", "0", "gradient #g: gradient coordinate 'inf' is not a finite number"),
        (" y2='1e400'", "0", "gradient #g: gradient coordinate '1e400' is not a finite number"),
        (" gradientTransform='scale(nan)'", "0", "gradient #g: gradientTransform 'scale\\(nan\\)' holds a number"),
        (" gradientTransform='translate(1e400)'", "0", "gradient #g: gradientTransform .* holds a number"),
        ("", "nan", "gradient #g: a gradient stop's offset 'nan' is not a finite number"),
        ("", "-inf", "gradient #g: a gradient stop's offset '-inf' is not a finite number"),
    ],
)
def test_non_finite_gradient_numbers_are_refused_naming_file_element_and_gradient(tmp_path, attrs, stop, match):
    defs = RED_BLUE.format(attrs).replace("offset='0'", f"offset='{stop}'")
    p = gradient_svg(tmp_path, defs, "<path id='line' d='M0 0 L 9 9' stroke='url(#g)'/>")
    with pytest.raises(StrokeError, match=f"g.svg: element 'line': {match}"):
        load_keyframe(p)


@pytest.mark.parametrize(
    "stops",
    [
        "<stop offset='0' stop-color='red' stop-opacity='0.5'/>",
        "<stop offset='0' stop-color='red' stop-opacity='0.5'/><stop offset='1' stop-color='blue' stop-opacity='0.5'/>",
    ],
)
def test_one_opacity_along_a_gradient_is_the_style_opacity(tmp_path, stops):
    defs = f"<linearGradient id='g'>{stops}</linearGradient>"
    p = gradient_svg(tmp_path, defs, "<path id='line' d='M0 0 L 9 9' stroke='url(#g)' opacity='0.8'/>")
    st = by_name(load_keyframe(p))["line"].style
    assert st.opacity == pytest.approx(0.4) and st.profile is None
    p = gradient_svg(tmp_path, defs, "<path id='line' d='M0 0 L 9 9' stroke='url(#g)' data-fade='1 0.5'/>")
    st = by_name(load_keyframe(p))["line"].style
    assert st.opacity == pytest.approx(0.5) and st.factors_at([0, 1])[1].tolist() == [1.0, 0.5]  # the fade kept


def test_a_depth_per_node_or_per_control_point(tmp_path):
    p = tmp_path / "d.svg"
    svg = (
        "<svg xmlns='http://www.w3.org/2000/svg' width='10' height='10'>"
        "<path id='trail' d='M0 0 C 1 0 2 0 3 0 C 4 0 5 0 6 0' stroke='red' data-depth='{}'/></svg>"
    )
    p.write_text(svg.format("10 13 16"))  # one per node: the handles take the depths between
    (s,) = load_keyframe(p)
    np.testing.assert_allclose(s.depth, [10, 11, 12, 13, 14, 15, 16])
    assert not s.depth.flags.writeable
    p.write_text(svg.format("10,11,12,13,14,15,9"))  # one per control point
    (s,) = load_keyframe(p)
    np.testing.assert_allclose(s.depth, [10, 11, 12, 13, 14, 15, 9])
    out = tmp_path / "d.json"
    write_strokes_json(out, [s], width=10, height=10)
    np.testing.assert_allclose(load_keyframe(out)[0].depth, s.depth)
    p.write_text(svg.format("10 12"))
    with pytest.raises(StrokeError, match="lists 2 depths; its path has 3 nodes and 7 control points"):
        load_keyframe(p)
    p.write_text(svg.format("10 0 12"))
    with pytest.raises(StrokeError, match="data-depth must be positive"):
        load_keyframe(p)
    p.write_text(svg.format("1 2 3").replace("C 4 0", "M 4 0 C 4 0"))
    with pytest.raises(StrokeError, match="a data-depth list needs a path of one subpath"):
        load_keyframe(p)
    with pytest.raises(StrokeError, match="a depth per control point needs 7 values, got 2"):
        Stroke2D(s.points, knots=s.knots, weights=s.weights, name="trail", depth=[1.0, 2.0])


def test_a_depth_per_control_point_lifts_each_point_to_its_depth():
    from vdbflow.core.camera import Camera
    from vdbflow.draw.lift import lift_strokes

    cam = Camera.look_at((0, 0, 10), (0, 0, 0), focal_length=50, horizontal_aperture=20, vertical_aperture=20)
    s = Stroke2D(np.array([[10.0, 10], [40, 80], [70, 20], [90, 60]]), canvas=(100, 100), depth=[4, 5, 6, 9])
    (lifted,) = lift_strokes([s], cam)
    np.testing.assert_allclose(cam.world_to_screen(lifted.points)[1], [4, 5, 6, 9])
    u = np.linspace(0, 1, 33)
    px, _ = cam.world_to_pixel(lifted.evaluate(u), 100, 100)
    np.testing.assert_allclose(px, s.evaluate(u), atol=1e-9)


@pytest.mark.parametrize("viewbox", [" viewBox='0 0 10 5'", "", " viewBox='0 0 10 5' width='0'"])
def test_a_nested_svg_is_refused_naming_the_file(tmp_path, viewbox):
    # (one of no width: svgelements took it for the root, and the elements after it were lost)
    # its viewport would clip its content, and a userSpaceOnUse gradient's 100% in it is its viewBox's
    # width (10), not the root's (100): read against the root's, the stroke was red to 90 % red
    p = tmp_path / "n.svg"
    width = "" if "width" in viewbox else " width='40'"
    p.write_text(
        "<svg xmlns='http://www.w3.org/2000/svg' width='200' height='100' viewBox='0 0 100 50'><defs>"
        + RED_BLUE.format(" gradientUnits='userSpaceOnUse' x2='100%'")
        + f"</defs><path id='outside' d='M0 0 L 9 5' stroke='red'/><svg id='inner' x='10' y='10'{width} "
        f"height='20'{viewbox}><path id='a' d='M0 0 L10 5' stroke='url(#g)'/></svg></svg>"
    )
    with pytest.raises(StrokeError, match=r"n.svg: a nested <svg> element 'inner' is not read.*<g transform"):
        read_keyframe(p)
    # a hidden one draws nothing: read without it
    p.write_text(p.read_text().replace("<svg id='inner'", "<svg id='inner' display='none'"))
    assert [s.name for s in load_keyframe(p)] == ["outside"]


@pytest.mark.parametrize("where", ["defs", "symbol", "mask", "hidden-group"])
def test_a_nested_svg_that_is_never_drawn_where_it_is_is_not_refused(tmp_path, where):
    # inside <defs>, <symbol>, <mask> or a display:none group it draws nothing there: the file is read
    inner = "<svg id='inner' width='10' height='10'><path d='M0 0 L5 5' stroke='red'/></svg>"
    holder = "<g display='none'>{}</g>" if where == "hidden-group" else f"<{where} id='h'>{{}}</{where}>"
    p = tmp_path / "d.svg"
    p.write_text(
        "<svg xmlns='http://www.w3.org/2000/svg' width='100' height='100'>"
        + holder.format(inner)
        + "<path id='drawn' d='M0 0 L 9 5' stroke='red'/></svg>"
    )
    assert "drawn" in [s.name for s in load_keyframe(p)]


@pytest.mark.parametrize(
    "how",
    ["stroke-width='10%'", "style='stroke-width:10%'", "group"],
)
def test_a_percentage_stroke_width_measures_the_normalised_diagonal(tmp_path, how):
    # SVG: 10 % of sqrt((100^2 + 50^2) / 2) = 7.906 user units of the viewBox, 15.81 px in the viewport
    # (headless Chromium covers 16.0 px across such a line; svgelements alone gave 22.36, the diagonal's 10 %)
    el = "<path id='w' d='M0 0 L 90 40' stroke='red'{}/>"
    body = f"<g stroke-width='10%'>{el.format('')}</g>" if how == "group" else el.format(" " + how)
    p = tmp_path / "w.svg"
    p.write_text(f"<svg xmlns='http://www.w3.org/2000/svg' width='200' height='100' viewBox='0 0 100 50'>{body}</svg>")
    (s,) = load_keyframe(p)
    assert s.style.width == pytest.approx(0.1 * math.sqrt((100**2 + 50**2) / 2) * 2, rel=1e-9)

"""``vdbflow view`` (issue 22.3): the self-contained page, and (``-m browser``, ``make test-browser``) the
page in a real headless Chromium, its stroke layer at three frames against ``vdbflow render``'s PNGs."""

from __future__ import annotations

import base64
import json
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from vdbflow.cli import main
from vdbflow.core.errors import VdbflowError
from vdbflow.io.result import load_result

RESULT = Path(__file__).parent / "data" / "result_v1.npz"


def _data(page: str) -> dict:
    m = re.search(r'<script id="data" type="application/json">(.*?)</script>', page, flags=re.S)
    return json.loads(m.group(1))


def test_the_page_holds_every_frame_and_needs_nothing_else(tmp_path, capsys):
    assert main(["view", str(RESULT), "--out", str(tmp_path / "v"), "--onion", "3"]) == 0
    assert "index.html" in capsys.readouterr().out
    page = (tmp_path / "v" / "index.html").read_text()
    # self-contained: no file, script, style or image is fetched
    assert not re.search(r"""(src|href)\s*=\s*["'](?!data:)""", page)
    assert "http://" not in page and "https://" not in page
    d = _data(page)
    res = load_result(RESULT)
    assert d["frames"] == [f for f, _, _ in res.frame_list()]
    assert d["fps"] == res.fps and d["onion"] == 3 and d["plates"] is None
    assert [s["name"] for s in d["strokes"]] == [s.name for s in res.strokes]
    assert len(d["lists"]) == len(d["frames"]) and all(d["lists"])
    # every frame's coherence measures, one series per stroke
    assert set(d["plots"]["series"]) >= {"arc ratio", "cusps"}
    assert all(len(row) == len(d["plots"]["frames"]) for row in d["plots"]["series"]["arc ratio"])


def test_plates_from_a_sequence_or_a_stage(tmp_path):
    import imageio.v3 as iio

    from vdbflow.app.view import write_view

    res = load_result(RESULT)
    frames = [f for f, _, _ in res.frame_list()]
    for f in frames[:-1]:  # the last frame has no plate
        iio.imwrite(tmp_path / f"bg.{int(f):04d}.png", np.full((64, 96, 3), 40 * int(f), np.uint8))
    d = _data(write_view(res, tmp_path / "a", plates=str(tmp_path / "bg.####.png")).read_text())
    assert [p is not None for p in d["plates"]] == [True] * (len(frames) - 1) + [False]
    first = iio.imread(base64.b64decode(d["plates"][0].split(",", 1)[1]))
    assert first.shape == (64, 96, 3) and first[0, 0, 0] == 40 * int(frames[0])
    with pytest.raises(VdbflowError, match="none.####.png: no file matches"):
        write_view(res, tmp_path / "b", plates=str(tmp_path / "none.####.png"))


def test_stage_and_plates_are_exclusive(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["view", str(RESULT), "--out", str(tmp_path), "--stage", "a.usd", "--plates", "b.####.png"])
    assert e.value.code == 2 and "not allowed with" in capsys.readouterr().err


# -- in a real browser ------------------------------------------------------------------------------

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")


@pytest.fixture
def browser():
    if not (CHROMIUM and DRIVER):
        pytest.fail("the browser test needs Debian's chromium and chromium-driver: run `make test-browser`")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="vdbflow-chromium-")
    for a in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
    ):
        opts.add_argument(a)
    driver = webdriver.Chrome(options=opts, service=Service(DRIVER))
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _premultiplied(rgba_u8) -> np.ndarray:
    a = np.asarray(rgba_u8, np.float32) / 255.0
    return np.concatenate([a[..., :3] * a[..., 3:4], a[..., 3:4]], axis=2)


def browser_raster(browser, svg: bytes, width: int, height: int) -> np.ndarray:
    """``svg`` as Chromium draws it (an image on a ``width`` x ``height`` canvas), premultiplied
    float32 RGBA of shape (height, width, 4)."""
    import base64

    import imageio.v3 as iio

    src = "data:image/svg+xml;base64," + base64.b64encode(svg).decode()
    browser.get("data:text/html,<html><body></body></html>")
    url = browser.execute_async_script(
        "const [src, w, h, done] = arguments; const i = new Image();"
        "i.onload = () => { const c = document.createElement('canvas'); c.width = w; c.height = h;"
        "c.getContext('2d').drawImage(i, 0, 0); done(c.toDataURL('image/png')); }; i.src = src;",
        src,
        width,
        height,
    )
    return _premultiplied(iio.imread(base64.b64decode(url.split(",", 1)[1])))


@pytest.mark.browser
def test_the_page_inside_a_report_scrubs_in_chromium(tmp_path, browser):
    """The report's embedded page (an iframe's srcdoc, from file://): its slider moves the frames, and
    each frame's stroke layer is the frame `vdbflow render` draws."""
    import imageio.v3 as iio
    from selenium.webdriver.common.by import By

    from vdbflow.app import report
    from vdbflow.app.view import plate_url, view_page

    res = load_result(RESULT)
    w, h = (int(round(v)) for v in res.image_size)
    grey = [plate_url(np.full((h // 2, w // 2, 4), [0.1 * k, 0.1 * k, 0.1 * k, 1.0], np.float32)) for k in range(4)]
    page = view_page(res, plates=grey)
    path = report.write_report(
        tmp_path / "report.html",
        title="a report",
        sections=[("before", "<p>text</p>"), ("the page", report.page_fragment(page, title="view", height=h + 560))],
    )
    assert main(["render", str(RESULT), "--out", str(tmp_path / "r"), "--formats", "png", "--quiet"]) == 0
    browser.get(path.as_uri())
    browser.switch_to.frame(browser.find_element(By.CSS_SELECTOR, "iframe.page"))
    frames = browser.execute_script("return D.frames")
    slider = browser.find_element(By.ID, "frame")
    layers = {}
    for i in (2, 0, 1):
        browser.execute_script(
            "arguments[0].value = arguments[1]; arguments[0].dispatchEvent(new Event('input'))", slider, i
        )
        assert browser.find_element(By.TAG_NAME, "body").get_attribute("data-frame") == f"{frames[i]:g}"
        url = browser.execute_script("return document.getElementById('strokes').toDataURL('image/png')")
        layers[i] = _premultiplied(iio.imread(base64.b64decode(url.split(",", 1)[1])))
        ref = _premultiplied(iio.imread(tmp_path / "r" / f"strokes.{int(frames[i]):04d}.png"))
        drawn = (layers[i][..., 3] > 0) | (ref[..., 3] > 0)
        assert drawn.sum() > 200
        off = np.abs(layers[i] - ref).max(axis=2)[drawn] > 32 / 255
        assert off.mean() <= 0.01, f"frame {frames[i]:g}: {off.mean():.1%} of the stroke pixels differ"
    assert np.abs(layers[0] - layers[2]).max() > 0.5  # the slider moved the strokes
    plots = browser.execute_script("return document.querySelectorAll('canvas.plot').length")
    browser.switch_to.default_content()
    assert plots >= 2
    # the frame is as tall as its page once loaded (no scrolling inside it)
    fits = (
        "const f = document.querySelector('iframe.page'); return [f.clientHeight, f.contentDocument.body.scrollHeight]"
    )
    outer, inner = browser.execute_script(fits)
    assert outer >= inner > h
    assert browser.find_element(By.TAG_NAME, "h1").text == "a report"


@pytest.mark.browser
def test_the_page_in_chromium_draws_what_render_draws(tmp_path, browser):
    import imageio.v3 as iio
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    for f in range(1, 5):  # a plate sequence of flat greys, 40 * frame
        iio.imwrite(tmp_path / f"bg.{f:04d}.png", np.full((64, 96, 3), 40 * f, np.uint8))
    assert main(["view", str(RESULT), "--out", str(tmp_path / "v"), "--plates", str(tmp_path / "bg.%04d.png")]) == 0
    assert main(["render", str(RESULT), "--out", str(tmp_path / "r"), "--formats", "png", "--quiet"]) == 0
    browser.get((tmp_path / "v" / "index.html").as_uri())
    frames = browser.execute_script("return D.frames")
    slider = browser.find_element(By.ID, "frame")

    def stroke_layer(i=None):
        if i is not None:  # the page shows that frame
            assert browser.find_element(By.TAG_NAME, "body").get_attribute("data-frame") == f"{frames[i]:g}"
        url = browser.execute_script("return document.getElementById('strokes').toDataURL('image/png')")
        return _premultiplied(iio.imread(base64.b64decode(url.split(",", 1)[1])))

    def move_to(i):
        browser.execute_script(
            "arguments[0].value = arguments[1]; arguments[0].dispatchEvent(new Event('input'))", slider, i
        )

    seen = {}
    for i in (2, 0):  # moved as a script would
        move_to(i)
        seen[i] = stroke_layer(i)
    slider.send_keys(Keys.ARROW_RIGHT)  # and by the keyboard, as a person would: from 0 to 1
    seen[1] = stroke_layer(1)
    # the plate under the strokes is the frame's own
    browser.execute_script("arguments[0].value = 3; arguments[0].dispatchEvent(new Event('input'))", slider)
    pixel = "return Array.from(document.getElementById('plate').getContext('2d').getImageData(0, 0, 1, 1).data)"
    from selenium.webdriver.support.ui import WebDriverWait

    want = [40 * int(frames[3])] * 3 + [255]
    WebDriverWait(browser, 10).until(lambda b: b.execute_script(pixel) == want)  # once the image has decoded
    for i, page in seen.items():
        f = frames[i]
        ref = _premultiplied(iio.imread(tmp_path / "r" / f"strokes.{int(f):04d}.png"))
        assert page.shape == ref.shape
        drawn = (page[..., 3] > 0) | (ref[..., 3] > 0)
        assert drawn.sum() > 200  # the strokes are there
        off = np.abs(page - ref).max(axis=2)[drawn] > 32 / 255
        assert off.mean() <= 0.01, f"frame {f:g}: {off.mean():.1%} of the stroke pixels differ"
    # the frames differ from each other (the slider moved the strokes)
    assert np.abs(seen[0] - seen[2]).max() > 0.5
    # a stroke's toggle hides it; play runs and pauses
    browser.find_element(By.ID, "stroke-0").click()
    assert np.abs(stroke_layer() - seen[1]).max() > 0.5
    play = browser.find_element(By.ID, "play")
    play.click()
    assert play.text == "pause" and browser.execute_script("return D.fps") == 24.0
    play.click()
    assert play.text == "play"


def test_display_lists_made_frame_by_frame_make_the_same_page():
    from vdbflow.app.view import frame_json, view_page

    res = load_result(RESULT)
    lists = [frame_json(res, strokes, t) for _, t, strokes in res.frame_list()]
    assert view_page(res, lists=lists) == view_page(res)
    with pytest.raises(VdbflowError, match="1 display lists for 4 frames"):
        view_page(res, lists=lists[:1])


def _styled_result(tmp_path) -> Path:
    """A result whose strokes vary along them: the ring's width and opacity, the tail's colour, width
    and opacity (its own curve parameter 0 .. 1)."""
    import dataclasses

    from tests.test_cmd_advect_render import synthetic_result
    from vdbflow.io.result import save_result

    res = synthetic_result()
    ring, tail = res.strokes
    ring = dataclasses.replace(ring, style=dataclasses.replace(ring.style, width=6, profile=((0, 1, 1), (4, 0.3, 0.4))))
    tail = dataclasses.replace(
        tail,
        style=dataclasses.replace(
            tail.style,
            width=8,
            canvas_width=res.image_size[0],
            profile=((0, 1, 1), (1, 0.25, 0.5)),
            color_profile=((0, 1, 0, 0), (0.5, 1, 1, 0), (1, 0, 0, 1)),
        ),
    )
    p = tmp_path / "styled.npz"
    save_result(p, dataclasses.replace(res, strokes=(ring, tail)))
    return p


def test_the_page_carries_width_opacity_and_colour_along_a_stroke(tmp_path):
    from vdbflow.app.view import frame_json

    res = load_result(_styled_result(tmp_path))
    _, t, strokes = res.frame_list()[0]
    items = frame_json(res, strokes, t)
    tail = [it for it in items if it[0] == 1 and it[1] == "s"]
    ring = [it for it in items if it[0] == 0 and it[1] == "s"]
    assert tail and ring and all(len(it) == 6 for it in tail + ring)
    n, per = tail[0][5]
    assert n == 5 and len(per) == len(tail[0][4])  # width, opacity, r, g, b per point, per polyline
    v = np.array(per[0]).reshape(-1, 5)
    assert len(v) == len(tail[0][4][0]) // 2
    np.testing.assert_allclose(v[0], [8, 1, 1, 0, 0], atol=1e-3)  # wide, opaque, red at its start
    np.testing.assert_allclose(v[-1], [2, 0.5, 0, 0, 1], atol=1e-3)  # thin, faint, blue at its end
    assert ring[0][5][0] == 2  # width and opacity only
    fill = [it for it in items if it[1] == "f"]
    assert fill and all(len(it) == 5 for it in fill)  # fills as before


@pytest.mark.browser
def test_the_page_in_chromium_draws_the_look_along_a_stroke_as_render_does(tmp_path, browser):
    import imageio.v3 as iio

    res = _styled_result(tmp_path)
    assert main(["view", str(res), "--out", str(tmp_path / "v")]) == 0
    assert main(["render", str(res), "--out", str(tmp_path / "r"), "--formats", "png", "--quiet"]) == 0
    browser.get((tmp_path / "v" / "index.html").as_uri())
    frames = browser.execute_script("return D.frames")
    slider = browser.find_element("id", "frame")
    for i, f in enumerate(frames):
        browser.execute_script(
            "arguments[0].value = arguments[1]; arguments[0].dispatchEvent(new Event('input'))", slider, i
        )
        url = browser.execute_script("return document.getElementById('strokes').toDataURL('image/png')")
        page = _premultiplied(iio.imread(base64.b64decode(url.split(",", 1)[1])))
        ref = _premultiplied(iio.imread(tmp_path / "r" / f"strokes.{int(f):04d}.png"))
        drawn = (page[..., 3] > 0) | (ref[..., 3] > 0)
        assert drawn.sum() > 200
        off = np.abs(page - ref).max(axis=2)[drawn] > 32 / 255
        assert off.mean() <= 0.01, f"frame {f:g}: {off.mean():.1%} of the stroke pixels differ"
        # the colours where both are solid (unpremultiplied): the tail's red .. yellow .. blue, the ring's
        solid = (page[..., 3] > 0.5) & (ref[..., 3] > 0.5)
        hue = np.abs(page[solid, :3] / page[solid, 3:] - ref[solid, :3] / ref[solid, 3:])
        assert solid.sum() > 100 and np.median(hue) < 0.02 and hue.max() < 0.25

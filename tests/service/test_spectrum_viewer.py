"""The spectrum viewer (static/spectrum.js) in headless Chromium, as tests/service/test_browser.py
drives it: zoom narrows the axis, synthetic pointer events give a readout of the stored line under
the pointer, a sideband cursor marks the picked line +- n shaft orders, axe finds no serious or
critical violation at 1280 and 390 px (the page without JavaScript: test_spectra_views.py)."""

from __future__ import annotations

import pytest

from service.app import create_app
from service.demo import ServerThread
from tests.service.helpers import h, synthetic_wav, upload
from tests.service.test_browser import CHROMEDRIVER, CHROMIUM, _free_port, _loaded, browser, check_page  # noqa: F401

pytestmark = [pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                                 reason="browser test: Debian's chromium and chromium-driver are not installed"),
              pytest.mark.slow]


@pytest.fixture
def served(client, keys, asset, settings):
    upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), baseline_depth_um=0,
           recorded_at="2026-11-01T08:00:00Z")
    latest = upload(client, keys["write"], asset["id"], synthetic_wav(6.0, 1), recorded_at="2026-11-02T08:00:00Z").json()
    plot = client.get(f"/api/v1/records/{latest['id']}/plot", headers=h(keys["read"])).json()
    port = _free_port()
    server = ServerThread(create_app(settings), "127.0.0.1", port)
    server.start()
    yield f"http://127.0.0.1:{port}", asset["id"], plot
    server.stop()


def _point_at(driver, order: float, kind: str = "pointermove", buttons: int = 0) -> None:
    """A synthetic pointer event over the spectrum at ``order`` (screen position from the SVG's own
    transform and the viewer's current axis)."""
    driver.execute_script("""
        const fig = document.getElementById('spectrum-chart'), svg = fig.querySelector('svg.interactive');
        const x0 = +fig.dataset.x0, x1 = +fig.dataset.x1, vx = 64 + (arguments[0] - x0) / (x1 - x0) * (800 - 64 - 16);
        const pt = svg.createSVGPoint(); pt.x = vx; pt.y = 150;
        const p = pt.matrixTransform(svg.getScreenCTM());
        svg.querySelector('rect.hit').dispatchEvent(new PointerEvent(arguments[1],
            {bubbles: true, clientX: p.x, clientY: p.y, buttons: arguments[2], pointerId: 1}));
    """, order, kind, buttons)


def test_spectrum_viewer_in_chromium(served, browser, keys) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import Select, WebDriverWait

    url, asset_id, plot = served
    browser.get(url + "/login")
    browser.find_element(By.ID, "key").send_keys(keys["read"])
    browser.find_element(By.CSS_SELECTOR, "form[action='/login'] button[type=submit]").click()
    WebDriverWait(browser, 60).until(EC.presence_of_element_located((By.ID, "fleet")))
    browser.get(f"{url}/assets/{asset_id}")
    WebDriverWait(browser, 60).until(EC.presence_of_element_located((By.CSS_SELECTOR, "#spectrum-chart[data-enhanced=true]")))
    fig = browser.find_element(By.ID, "spectrum-chart")
    amp, teeth = plot["order_spectrum"]["amplitude"], plot["teeth"]
    assert float(fig.get_attribute("data-x0")) == 0 and float(fig.get_attribute("data-x1")) == len(amp) - 1
    # zoom in: the axis spans half as many orders, its tick labels follow
    ticks_before = [t.text for t in fig.find_elements(By.CSS_SELECTOR, "text.x-tick")]
    fig.find_element(By.CSS_SELECTOR, "button.zoom-in").click()
    x0, x1 = float(fig.get_attribute("data-x0")), float(fig.get_attribute("data-x1"))
    assert x1 - x0 == pytest.approx((len(amp) - 1) / 2)
    assert [t.text for t in fig.find_elements(By.CSS_SELECTOR, "text.x-tick")] != ticks_before
    fig.find_element(By.CSS_SELECTOR, "button.zoom-reset").click()
    # the cursor readout at the first mesh harmonic: the stored line there, within one bin
    _point_at(browser, teeth + 0.3)
    readout = fig.find_element(By.CSS_SELECTOR, "output.spectrum-readout")
    order = float(readout.get_attribute("data-order"))
    assert abs(order - teeth) <= 1
    assert float(readout.get_attribute("data-amplitude")) == pytest.approx(amp[round(order)], rel=1e-6)
    assert float(readout.get_attribute("data-hz")) == pytest.approx(order * plot["shaft_hz"], rel=1e-6)
    assert "Hz" in readout.text and "order" in readout.text
    # sideband cursors around the picked mesh line: at +-n shaft orders (shaft 1: the TSA's, order 1)
    Select(fig.find_element(By.CSS_SELECTOR, "select.cursor-mode")).select_by_value("sidebands")
    _point_at(browser, teeth, "pointerdown", 1)
    _point_at(browser, teeth, "pointerup")
    marks = sorted(float(c.get_attribute("data-x")) for c in fig.find_elements(By.CSS_SELECTOR, "line.cursor-sideband"))
    assert marks == pytest.approx(sorted(teeth + s * n for n in range(1, 6) for s in (-1, 1)))
    # harmonic cursors: k x the picked line
    Select(fig.find_element(By.CSS_SELECTOR, "select.cursor-mode")).select_by_value("harmonics")
    harmonics = [float(c.get_attribute("data-x")) for c in fig.find_elements(By.CSS_SELECTOR, "line.cursor-harmonic")]
    assert harmonics == pytest.approx([k * teeth for k in range(1, len(harmonics) + 1)]) and len(harmonics) == 5
    # the train's markers are drawn by the viewer too
    assert fig.find_elements(By.CSS_SELECTOR, "line.marker-sideband")
    check_page(browser, "asset-spectrum-viewer")

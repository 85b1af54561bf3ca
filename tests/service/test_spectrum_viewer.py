"""The spectrum viewer (static/spectrum.js) in headless Chromium, as tests/service/test_browser.py
drives it: zoom narrows the axis, synthetic pointer events give a readout of the stored line under
the pointer, a sideband cursor marks the picked line +- n shaft orders, axe finds no serious or
critical violation at 1280 and 390 px (the page without JavaScript: test_spectra_views.py); the
same for the Hz and envelope spectra on the record page, the twin's expectation and legend
redrawn, and a picked line's trend shown without a reload."""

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


def _point_at(driver, order: float, kind: str = "pointermove", buttons: int = 0, figure: str = "spectrum-chart") -> None:
    """A synthetic pointer event over the spectrum of ``figure`` at ``order`` (or Hz, on the Hz
    spectrum; screen position from the SVG's own transform and the viewer's current axis)."""
    driver.execute_script("""
        const fig = document.getElementById(arguments[3]), svg = fig.querySelector('svg.interactive');
        fig.scrollIntoView();
        const x0 = +fig.dataset.x0, x1 = +fig.dataset.x1, vx = 64 + (arguments[0] - x0) / (x1 - x0) * (800 - 64 - 16);
        const pt = svg.createSVGPoint(); pt.x = vx; pt.y = 150;
        const p = pt.matrixTransform(svg.getScreenCTM());
        svg.querySelector('rect.hit').dispatchEvent(new PointerEvent(arguments[1],
            {bubbles: true, clientX: p.x, clientY: p.y, buttons: arguments[2], pointerId: 1}));
    """, order, kind, buttons, figure)


def _open(driver, key: str, url: str, page: str, figures: tuple[str, ...]) -> None:
    """Sign in with ``key``, open ``page`` and wait until the viewer has taken over its ``figures``."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    driver.get(url + "/login")
    driver.find_element(By.ID, "key").send_keys(key)
    driver.find_element(By.CSS_SELECTOR, "form[action='/login'] button[type=submit]").click()
    WebDriverWait(driver, 60).until(EC.presence_of_element_located((By.ID, "fleet")))
    driver.get(url + page)
    for element in figures:
        WebDriverWait(driver, 60).until(EC.presence_of_element_located((By.CSS_SELECTOR, f"#{element}[data-enhanced=true]")))


def test_spectrum_viewer_in_chromium(served, browser, keys) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select, WebDriverWait

    url, asset_id, plot = served
    _open(browser, keys["read"], url, f"/assets/{asset_id}", ("spectrum-chart",))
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
    # the static figure's twin expectation and legend, redrawn by the viewer (one diamond a mesh harmonic)
    expected = browser.execute_script("return JSON.parse(document.getElementById('spectrum-data').textContent).expected")
    drawn = fig.find_elements(By.CSS_SELECTOR, "svg.interactive path.twin-expected")
    assert len(expected) >= 1 and len(drawn) == len(expected)
    assert [float(d.get_attribute("data-amplitude")) for d in drawn] == pytest.approx([e["amplitude"] for e in expected])
    legend = [t.text for t in fig.find_elements(By.CSS_SELECTOR, "svg.interactive g.legend text")]
    assert legend[:2] == ["measured mesh harmonic", "twin expectation"] and "mesh ± shaft sidebands" in legend
    # trend the picked line: the server's SVG of its amplitude over the records, shown without a reload
    page = browser.find_element(By.TAG_NAME, "html")
    fig.find_element(By.CSS_SELECTOR, "button.trend-line").click()
    WebDriverWait(browser, 60).until(lambda d: d.execute_script(
        "const i = document.querySelector('#spectrum-chart img.line-trend-chart'); return i && i.complete && i.naturalWidth > 0"))
    trend = fig.find_element(By.CSS_SELECTOR, "img.line-trend-chart")
    assert float(trend.get_attribute("data-x")) == teeth and f"x={teeth}" in trend.get_attribute("src")
    assert "kind=order" in trend.get_attribute("src") and page.is_enabled()  # the same page: no reload
    check_page(browser, "asset-spectrum-viewer")


def test_hz_and_envelope_viewers_on_the_record_page(served, browser, keys) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    url, asset_id, plot = served
    _open(browser, keys["read"], url, f"/assets/{asset_id}/records/{plot['record_id']}",
          ("spectrum-chart", "spectrum-hz-chart", "spectrum-envelope-chart"))
    shaft_hz = plot["shaft_hz"]
    # the Hz spectrum: zoom, a cursor on its stored line, the train's markers at order x shaft Hz
    fig = browser.find_element(By.ID, "spectrum-hz-chart")
    hz, amp = plot["spectrum"]["frequency_hz"], plot["spectrum"]["amplitude"]
    assert float(fig.get_attribute("data-x1")) == pytest.approx(hz[-1])
    fig.find_element(By.CSS_SELECTOR, "button.zoom-in").click()
    assert float(fig.get_attribute("data-x1")) - float(fig.get_attribute("data-x0")) == pytest.approx(hz[-1] / 2)
    fig.find_element(By.CSS_SELECTOR, "button.zoom-reset").click()
    mesh_hz = plot["teeth"] * shaft_hz
    _point_at(browser, mesh_hz, figure="spectrum-hz-chart")
    readout = fig.find_element(By.CSS_SELECTOR, "output.spectrum-readout")
    at = float(readout.get_attribute("data-hz"))
    step = hz[1] - hz[0]
    assert abs(at - mesh_hz) <= step
    assert float(readout.get_attribute("data-amplitude")) == pytest.approx(amp[round(at / step)], rel=1e-6)
    assert float(readout.get_attribute("data-order")) == pytest.approx(at / shaft_hz, rel=1e-6)
    markers = fig.find_elements(By.CSS_SELECTOR, "svg.interactive line.marker")
    assert markers and all(float(m.get_attribute("data-x")) == pytest.approx(float(m.get_attribute("data-order")) * shaft_hz)
                           for m in markers)
    # sidebands around the picked line: +-n shaft orders, in Hz
    Select(fig.find_element(By.CSS_SELECTOR, "select.cursor-mode")).select_by_value("sidebands")
    _point_at(browser, mesh_hz, "pointerdown", 1, figure="spectrum-hz-chart")
    _point_at(browser, mesh_hz, "pointerup", figure="spectrum-hz-chart")
    centre = float(fig.find_element(By.CSS_SELECTOR, "line.cursor-centre").get_attribute("data-x"))
    assert abs(centre - mesh_hz) <= 2 * step
    marks = sorted(float(c.get_attribute("data-x")) for c in fig.find_elements(By.CSS_SELECTOR, "line.cursor-sideband"))
    assert marks == pytest.approx(sorted(centre + s * n * shaft_hz for n in range(1, 6) for s in (-1, 1)))
    # the envelope spectrum, in shaft orders: the readout is the stored line's
    env = browser.find_element(By.ID, "spectrum-envelope-chart")
    orders, env_amp = plot["envelope"]["order"], plot["envelope"]["amplitude"]
    _point_at(browser, 1.0, figure="spectrum-envelope-chart")
    readout = env.find_element(By.CSS_SELECTOR, "output.spectrum-readout")
    got = float(readout.get_attribute("data-order"))
    i = min(range(len(orders)), key=lambda k: abs(orders[k] - got))
    assert abs(got - 1.0) <= orders[1] - orders[0] and float(readout.get_attribute("data-amplitude")) == pytest.approx(env_amp[i], rel=1e-6)
    check_page(browser, "record-spectra")

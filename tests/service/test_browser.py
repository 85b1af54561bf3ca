"""The web dashboard in a real browser: headless Chromium (Debian's chromium and chromium-driver)
driven by selenium against the app served by uvicorn on loopback, on a seeded database. Checks the
sign-in, the fleet page order, the asset page charts, an upload through the form, accessibility with
axe-core (no serious or critical violation) and saves screenshots at 1280 and 390 px under
``test-output/screenshots``. ``make test`` installs Chromium with apt-get and axe-core with npm
when they are absent; the test skips, saying which, only where they could not be installed."""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
from pathlib import Path

import pytest

from service.app import create_app
from service.demo import ServerThread
from tests.service.helpers import PRESET, h, synthetic_wav, upload

ROOT = Path(__file__).resolve().parents[2]
OUTPUT = Path(os.environ.get("GEARWATCH_TEST_OUTPUT", ROOT / "test-output")) / "screenshots"
AXE = Path(os.environ.get("GEARWATCH_AXE_JS", ROOT / "build" / "npm" / "node_modules" / "axe-core" / "axe.min.js"))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")

pytestmark = [
    pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                       reason="browser test: Debian's chromium and chromium-driver are not installed "
                              "(make test installs them with apt-get where it can)"),
    pytest.mark.contract,
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def site(client, keys, settings):
    """Three assets (worn, healthy, no data), served on a free port; the worn one at a path under an
    alarm rule that its last record raises."""
    w = keys["write"]
    assets = {}
    rule = {"name": "wear", "path": "farm-1", "metric": "wear_depth_um", "alert": 6.0, "danger": 12.0}
    assert client.post("/api/v1/alarm-rules", json=rule, headers=h(keys["admin"])).status_code == 201
    for name, depths in (("pump-healthy", [0.0, 0.5]), ("wind-worn", [0.0, 4.0, 8.0]), ("spare", [])):
        path = "farm-1/wtg-07/gb" if name == "wind-worn" else ""
        a = client.post("/api/v1/assets", json={"name": name, "preset": PRESET, "path": path}, headers=h(w)).json()
        assets[name] = a["id"]
        for i, d in enumerate(depths):
            form = {"recorded_at": f"2026-11-{i + 1:02d}T06:00:00Z", "operating_hours": 200 * i}
            if i == 0:
                form["baseline_depth_um"] = 0
            assert upload(client, w, a["id"], synthetic_wav(d, 70 + i), f"{name}-{i}.wav", **form).status_code == 201
    port = _free_port()
    server = ServerThread(create_app(settings), "127.0.0.1", port)
    server.start()
    yield f"http://127.0.0.1:{port}", assets
    server.stop()


@pytest.fixture
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="gearwatch-chromium-")
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--window-size=1280,900"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()
    shutil.rmtree(profile, ignore_errors=True)


def axe_violations(driver) -> list[dict]:
    if not AXE.exists():
        pytest.skip(f"axe-core not found at {AXE} (make test installs it with npm)")
    driver.execute_script(AXE.read_text())
    result = driver.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        "axe.run(document, {resultTypes: ['violations']}).then(r => done(r.violations)).catch(e => done([{id: 'axe-error', impact: 'critical', description: String(e)}]));")
    return [v for v in result if v.get("impact") in ("serious", "critical")]


def shots(driver, name: str) -> None:
    OUTPUT.mkdir(parents=True, exist_ok=True)
    for width in (1280, 390):
        driver.set_window_size(width, 900)
        height = driver.execute_script("return document.documentElement.scrollHeight")
        driver.set_window_size(width, min(max(height, 600), 6000))
        path = OUTPUT / f"{name}-{width}.png"
        assert driver.save_screenshot(str(path)) and path.stat().st_size > 5000
        if width == 390:  # readable on a phone: nothing wider than the screen
            overflow = driver.execute_script("return document.documentElement.scrollWidth")
            assert overflow <= 400, f"{name} is {overflow} px wide at 390 px"
    driver.set_window_size(1280, 900)


def test_dashboard_in_chromium(site, browser, keys, tmp_path) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    url, assets = site
    browser.get(url + "/")
    assert "/login" in browser.current_url
    assert axe_violations(browser) == []
    field = browser.find_element(By.ID, "key")
    field.send_keys("gw_wrong")
    field.send_keys(Keys.ENTER)
    assert "unknown or revoked" in browser.page_source
    browser.find_element(By.ID, "key").send_keys(keys["write"] + Keys.ENTER)
    WebDriverWait(browser, 60).until(EC.presence_of_element_located((By.ID, "fleet")))
    # fleet page: the alarm first, then the tree, worst first
    assert browser.find_elements(By.CSS_SELECTOR, "#alarms-table tr[data-level=alert]")
    assert browser.find_element(By.CSS_SELECTOR, "#fleet tr[data-node=farm-1]").text.startswith("farm-1")
    rows = browser.find_elements(By.CSS_SELECTOR, "#fleet tbody tr[data-asset]")
    names = [r.find_element(By.TAG_NAME, "a").text for r in rows]
    assert names == ["wind-worn", "pump-healthy", "spare"], names
    severities = [int(r.get_attribute("data-severity")) for r in rows]
    assert severities == sorted(severities, reverse=True)
    assert rows[0].find_elements(By.CSS_SELECTOR, "svg.spark")
    assert axe_violations(browser) == []
    shots(browser, "fleet")
    # asset page: the trend chart and the latest spectrum
    rows[0].find_element(By.TAG_NAME, "a").click()
    WebDriverWait(browser, 60).until(EC.presence_of_element_located((By.ID, "wear-chart")))
    assert browser.find_element(By.TAG_NAME, "h1").text == "wind-worn"
    assert browser.find_elements(By.CSS_SELECTOR, "#wear-chart svg[role=img]")
    assert browser.find_elements(By.CSS_SELECTOR, "#spectrum-chart svg[role=img]")
    before = len(browser.find_elements(By.CSS_SELECTOR, "#records-table tbody tr[data-record]"))
    assert before == 3
    assert axe_violations(browser) == []
    shots(browser, "asset")
    # acknowledge the alarm through its form: the event history shows who and why
    browser.find_element(By.CSS_SELECTOR, "#alarms-table input[name=comment]").send_keys("inspection booked")
    browser.find_element(By.CSS_SELECTOR, "#alarms-table form[action$='/ack'] button").click()
    status = WebDriverWait(browser, 60).until(EC.presence_of_element_located((By.CSS_SELECTOR, "p.message"))).text
    assert "acknowledged" in status
    events = browser.find_elements(By.CSS_SELECTOR, "#events-table tbody tr[data-event]")
    assert [e.find_elements(By.TAG_NAME, "td")[1].text for e in events] == ["acknowledged", "raised"]
    assert "inspection booked" in events[0].text
    # upload through the form: the record appears in the table
    record = tmp_path / "from-the-browser.wav"
    record.write_bytes(synthetic_wav(6.0, 99))
    browser.find_element(By.ID, "file").send_keys(str(record))
    browser.find_element(By.ID, "recorded_at").send_keys("2026-11-20T06:00:00Z")
    browser.find_element(By.ID, "operating_hours").send_keys("600")
    browser.find_element(By.CSS_SELECTOR, "form.upload button[type=submit]").click()
    status = WebDriverWait(browser, 60).until(EC.presence_of_element_located((By.CSS_SELECTOR, "p.message"))).text
    assert "stored" in status and "wear" in status
    rows = browser.find_elements(By.CSS_SELECTOR, "#records-table tbody tr[data-record]")
    assert len(rows) == before + 1
    assert "from-the-browser.wav" in rows[0].text
    # a bad upload comes back to the form with the reason, nothing stored
    bad = tmp_path / "notes.bin"
    bad.write_bytes(b"\x00\x01binary junk" * 50)
    browser.find_element(By.ID, "file").send_keys(str(bad))
    browser.find_element(By.CSS_SELECTOR, "form.upload button[type=submit]").click()
    error = WebDriverWait(browser, 60).until(EC.presence_of_element_located((By.CSS_SELECTOR, "p.error")))
    assert "unsupported format" in error.text
    assert len(browser.find_elements(By.CSS_SELECTOR, "#records-table tbody tr[data-record]")) == before + 1
    # keyboard: the skip link is the first focus and leads to the content
    from selenium.webdriver.common.action_chains import ActionChains

    browser.get(f"{url}/assets/{assets['wind-worn']}")
    ActionChains(browser).send_keys(Keys.TAB).perform()
    assert browser.switch_to.active_element.get_attribute("class") == "skip"
    # a report from the asset page, viewed in the browser
    browser.find_element(By.CSS_SELECTOR, "form[action$='/reports'] button").click()
    WebDriverWait(browser, 60).until(EC.url_contains("/reports/"))
    assert browser.find_element(By.TAG_NAME, "h1").text == "Health report: wind-worn"
    assert len(browser.find_elements(By.CSS_SELECTOR, "figure svg")) == 3
    assert axe_violations(browser) == []
    shots(browser, "report")

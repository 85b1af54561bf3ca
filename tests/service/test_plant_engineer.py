"""Fifteen things a new user tripped over in the dashboard, reports and CLI: one test per item (the browser's widths and
axe-core are in test_browser.py; SIGTERM in test_shutdown.py)."""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest
from scipy.io import wavfile

from service.api.records import UploadFields
from tests.service.helpers import ORIGIN, PRESET, csrf, h, synthetic_wav, upload, variant

ROOT = Path(__file__).resolve().parents[2]
GEARWATCH = [sys.executable, "-c", "from service.cli import main; main()"]


def _no_wear_asset(client, keys) -> int:
    """An asset whose nominal point is outside its own operating range: no curve, so no record of it
    gets a wear estimate (as a SpectraQuest record under the paper's preset)."""
    r = client.post("/api/v1/assets", json={"name": "no-model", "preset": PRESET,
                                             "operating_range": {"speed_rpm": [300.0, 400.0]}}, headers=h(keys["write"]))
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_item1_asset_without_wear_estimate_page_and_report(client, keys) -> None:
    from pypdf import PdfReader

    aid = _no_wear_asset(client, keys)
    r = upload(client, keys["write"], aid, synthetic_wav(3.0, 5, duration_s=2.0), recorded_at="2026-03-01T08:00:00Z")
    assert r.status_code == 201 and r.json()["analysis"]["wear"]["reason_code"] == "no_curve"
    page = client.get(f"/assets/{aid}", headers=h(keys["read"]))
    assert page.status_code == 200, page.text
    assert 'id="missing"' in page.text and "No wear estimate for the latest record" in page.text
    assert "no_curve" in page.text and "No projection to the wear limit" in page.text
    assert 'id="spectrum-chart"' in page.text  # what it has is still shown
    rep = client.post(f"/api/v1/assets/{aid}/reports", headers=h(keys["write"]))
    assert rep.status_code == 201, rep.text
    body = client.get(f"/api/v1/reports/{rep.json()['id']}", headers=h(keys["read"])).json()["summary"]
    assert body["wear"] is None and body["wear_trend"] == []
    assert any("no_curve" in m for m in body["missing"])
    pdf = client.get(f"/api/v1/reports/{rep.json()['id']}", headers={**h(keys["read"]), "Accept": "application/pdf"})
    text = " ".join(p.extract_text() for p in PdfReader(io.BytesIO(pdf.content)).pages)
    assert "What is missing" in text and "no_curve" in text
    html = client.get(f"/api/v1/reports/{rep.json()['id']}", headers={**h(keys["read"]), "Accept": "text/html"}).text
    assert "What is missing" in html


def _csv(wav: bytes) -> bytes:
    """The WAV's two channels as a headed CSV without a time column: the file does not carry fs."""
    _, data = wavfile.read(io.BytesIO(wav))
    buf = io.StringIO()
    np.savetxt(buf, data.astype(float), delimiter=",", header="vib,tacho", comments="", fmt="%.6g")
    return buf.getvalue().encode()


def test_item3_upload_form_has_the_api_fields_and_takes_a_csv(client, keys, asset) -> None:
    page = client.get(f"/assets/{asset['id']}", headers=h(keys["write"])).text
    form = page[page.index('<form class="upload"'):]
    form = form[: form.index("</form>")]
    names = set(re.findall(r'name="([a-z_]+)"', form)) - {"csrf_token"}
    wanted = {"fs", "speed_rpm", "torque_nm", "vibration_channel", "tacho_channel", "unit", "force_fs"}
    assert wanted <= names
    assert names - {"file"} <= set(UploadFields.model_fields)  # the API's names, no other
    for name in wanted:  # every field has its label
        assert re.search(rf'<label[^>]*for="{name}"|<label[^>]*>\s*<input id="{name}"', form), name
    wav = synthetic_wav(2.0, 21, duration_s=2.0)
    r = client.post(f"/assets/{asset['id']}/upload", headers={**h(keys["write"]), **ORIGIN}, follow_redirects=False,
                    files={"file": ("r.csv", _csv(wav))},
                    data={"csrf_token": csrf(page), "fs": "12800", "vibration_channel": "vib", "tacho_channel": "tacho",
                          "unit": "", "speed_rpm": "", "torque_nm": ""})
    assert r.status_code == 303 and "message=" in r.headers["location"], r.headers["location"]
    assert "stored" in r.headers["location"]


def test_item7_fs_that_contradicts_the_header(client, keys, asset, cli, tmp_path) -> None:
    wav = synthetic_wav(0.0, 22, duration_s=2.0)
    r = upload(client, keys["write"], asset["id"], wav, fs="1000")
    assert r.status_code == 422 and "disagrees with the wav file's own 12800 Hz" in r.json()["detail"]
    assert "force_fs=true" in r.json()["detail"]
    r = upload(client, keys["write"], asset["id"], wav, fs="12800", force_fs="maybe")
    assert r.status_code == 422 and "force_fs='maybe'" in r.json()["detail"]
    r = upload(client, keys["write"], asset["id"], wav, fs="12900", force_fs="true")
    assert r.status_code == 201, r.text
    path = tmp_path / "r.wav"
    path.write_bytes(wav)
    code, _, err = cli("analyze", str(path), "--fs", "1000")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--force-fs" in err


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*GEARWATCH, *args], capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env={"PATH": "/usr/bin:/bin", "PYTHONIOENCODING": "utf-8", "HOME": str(ROOT)})


def test_item8_cli_errors_are_one_line_and_simulate_has_defaults(cli, tmp_path) -> None:
    code, _, err = cli("simulate", "--out", str(tmp_path / "r.wav"), "--hours", "-5")
    assert code == 2 and err.strip().count("\n") == 0 and "--hours -5" in err
    missing = _run("simulate")  # a usage error: one line, not a box
    assert missing.returncode == 2 and missing.stderr.strip().count("\n") == 0, missing.stderr
    assert "--out" in missing.stderr and "╭" not in missing.stderr
    text = tmp_path / "notes.txt"
    text.write_text("inspection notes\nall fine\n")
    read = _run("analyze", str(text))
    assert read.returncode == 2 and read.stderr.strip().count("\n") == 0, read.stderr
    assert "UserWarning" not in read.stderr and "np." not in read.stderr
    code, out, err = cli("simulate", "--out", str(tmp_path / "d.wav"), "--depth-um", "2", "--json")
    assert code == 0, err
    truth = json.loads(out)
    assert truth["duration_s"] == 10.0 and truth["fs"] == 25600.0


def test_item2_analyze_without_preset_says_what_it_did_not_compute(cli, tmp_path) -> None:
    path = tmp_path / "r.wav"
    path.write_bytes(synthetic_wav(0.0, 23, duration_s=2.0))
    code, out, err = cli("analyze", str(path))
    assert code == 0, err
    assert "were not computed" in out and "--preset" in out
    assert "━━━ mesh harmonics" not in out and "k ┃ order" not in out  # no empty table
    assert not re.search(r"fm4: FM4\s+-", out)  # no rows of '-'
    assert "raw_kurtosis: kurtosis of the raw signal" in out and "rms: r.m.s. of the TSA, m/s^2" in out
    assert re.search(r"strongest peak at order [0-9.]+ = [0-9.]+ Hz", out)


def test_item5_raw_indicators_beside_the_tsa_ones() -> None:
    """A train of impulses not locked to the shaft: impulsive raw (kurtosis >> 3), averaged out of
    the TSA. The raw indicators are of the samples as given."""
    from dsp.indicators import RAW_INDICATORS, raw_indicators

    rng = np.random.default_rng(7)
    x = 0.1 * rng.standard_normal(100_000)
    x[::997] += 5.0
    ind = raw_indicators(x)
    assert set(ind) == set(RAW_INDICATORS)
    assert ind["raw_kurtosis"] > 20 and ind["raw_peak"] == pytest.approx(np.max(np.abs(x - x.mean())))
    assert ind["raw_rms"] == pytest.approx(np.std(x))


def test_item5_6_unit_per_record_and_labels(client, keys) -> None:
    w = h(keys["write"])
    bad = client.post("/api/v1/assets", json={"name": "x", "preset": PRESET, "sensor": {"unit": "ips"}}, headers=w)
    assert bad.status_code == 422 and "sensor.unit='ips'" in bad.json()["detail"]
    volts = client.post("/api/v1/assets", json={"name": "x", "preset": PRESET, "sensor": {"unit": "V"}}, headers=w)
    assert volts.status_code == 422 and "sensitivity" in volts.json()["detail"]
    aid = client.post("/api/v1/assets", json={"name": "in-g", "preset": PRESET, "sensor": {"unit": "m/s^2"}},
                      headers=w).json()["id"]
    wav = synthetic_wav(1.0, 24, duration_s=2.0)
    as_is = upload(client, keys["write"], aid, wav, recorded_at="2026-03-01T08:00:00Z").json()["analysis"]
    r = upload(client, keys["write"], aid, variant(wav, 1, level=1e-5), unit="g", recorded_at="2026-03-02T08:00:00Z")
    assert r.status_code == 201 and not r.json().get("duplicate"), r.text
    in_g = r.json()["analysis"]
    for name in ("raw_rms", "raw_peak", "rms"):
        assert in_g["indicators"][name] / as_is["indicators"][name] == pytest.approx(9.80665, rel=1e-3), name
    assert in_g["indicators"]["raw_kurtosis"] == pytest.approx(as_is["indicators"]["raw_kurtosis"], rel=1e-3)
    assert upload(client, keys["write"], aid, wav, unit="furlong").status_code == 422
    page = client.get(f"/assets/{aid}", headers=h(keys["read"])).text
    assert 'id="indicators-table"' in page, page[page.find("<main"):][:3000]
    assert "rms: r.m.s. of the TSA, m/s²" in page and "raw_rms: r.m.s. of the raw signal, m/s²" in page
    assert 'id="asset-unit">m/s²' in page


def test_item10_fleet_health_stale_and_last_record(client, keys, asset) -> None:
    old = (datetime.now(timezone.utc) - timedelta(days=300)).isoformat()
    assert upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 25, duration_s=2.0),
                  recorded_at=old).status_code == 201
    fresh = client.post("/api/v1/assets", json={"name": "fresh", "preset": PRESET}, headers=h(keys["write"])).json()
    fleet = {a["name"]: a for a in client.get("/api/v1/fleet/health", headers=h(keys["read"])).json()["assets"]}
    assert fleet["gb2"]["stale"] is True and fleet["gb2"]["last_record_at"].startswith(old[:16])
    assert fleet["fresh"]["stale"] is False and fleet["fresh"]["last_record_at"] is None
    page = client.get("/", headers=h(keys["read"])).text
    assert re.search(rf'href="/assets/{asset["id"]}">gb2</a> <span class="stale"', page)
    assert "2 assets by site" in page and "1 assets" not in page
    assert fresh["id"]


def test_item9_projection_dates_and_the_chart(client, keys, asset) -> None:
    from service.web import charts

    t0 = datetime(2026, 5, 1, tzinfo=timezone.utc)
    for i, d in enumerate((0.0, 3.0, 6.0)):
        form = {"recorded_at": (t0 + timedelta(days=10 * i)).isoformat(), "operating_hours": 240 * i}
        if i == 0:
            form["baseline_depth_um"] = 0
        assert upload(client, keys["write"], asset["id"], synthetic_wav(d, 30 + i, duration_s=2.0), **form).status_code == 201
    rate = client.get(f"/api/v1/assets/{asset['id']}/wear-rate", headers=h(keys["read"])).json()
    assert rate["hours_to_limit"] > 0
    last = t0 + timedelta(days=20)
    ratio = 20 * 24 / 480  # calendar hours per operating hour over the records
    assert datetime.fromisoformat(rate["date_to_limit"]) == pytest.approx(
        last + timedelta(hours=rate["hours_to_limit"] * ratio), abs=timedelta(seconds=1))
    lo, hi = rate["date_to_limit_ci95"]
    assert datetime.fromisoformat(lo) <= datetime.fromisoformat(rate["date_to_limit"])
    assert hi is None or datetime.fromisoformat(hi) >= datetime.fromisoformat(rate["date_to_limit"])
    points = client.get(f"/api/v1/assets/{asset['id']}/trend", params={"metric": "wear_depth_um"},
                        headers=h(keys["read"])).json()["points"]
    svg = charts.wear_trend(points, asset["thresholds_um"], asset["wear_limit_um"], rate, "t", "l")
    # the fitted line through its values at the records (on the axis it was fitted on), ending
    # where the projection starts
    fit = re.search(r'class="fit" points="([^"]+)"', svg)
    proj = re.search(r'class="projection" x1="([\d.]+)" y1="([\d.]+)"', svg)
    assert fit and proj and fit.group(1).split()[-1] == f"{proj.group(1)},{proj.group(2)}"  # continued, no jump
    page = client.get(f"/assets/{asset['id']}", headers=h(keys["read"])).text
    card = re.search(r'id="asset-projection">(.*?)</dd>', page).group(1)
    # the records are of May 2026: once their projected date has passed, it reads "overdue since"
    overdue = datetime.fromisoformat(rate["date_to_limit"]) <= datetime.now(timezone.utc)
    when = r'<strong class="overdue" id="asset-overdue">overdue since \d{4}-\d\d-\d\d</strong>' if overdue else \
        r"about \d{4}-\d\d-\d\d"
    assert rate["overdue"] is overdue
    assert re.search(r"\d+ h \(95 % \d+–(\d+|open) h\), " + when + r" \(95 % \d{4}-\d\d-\d\d to ", card), card


def test_item11_order_axis_and_the_largest_other_line() -> None:
    from service.web import charts
    from service.reports import figures

    amp = [0.01] * 300
    for k in range(1, 6):
        amp[59 * k] = 0.5 / k
    amp[295 - 2] = 0.9  # a large line that is no mesh harmonic
    plot = {"teeth": 59, "shaft_hz": 8.5, "order_spectrum": {"order": list(range(300)), "amplitude": amp,
                                                           "mesh_orders": [59 * k for k in range(1, 6)]},
            "tsa": {"units": "m/s^2"}}
    assert figures.largest_unmarked(plot) == (293, 0.9)
    svg = charts.order_spectrum(plot, None, "t", "l")
    assert "order 293" in svg and "order of the 59-tooth gear&#x27;s shaft at 8.50 Hz" in svg
    fig = figures.order_spectrum(plot, None, "t")
    ax = fig.axes[0]
    assert "59-tooth gear's shaft" in ax.get_xlabel() and any(t.get_text() == "order 293" for t in ax.texts)


def test_item12_pdf_a4_numbered_every_section_legible(client, keys, asset) -> None:
    from pypdf import PdfReader

    from service.reports import figures

    for i, d in enumerate((0.0, 4.0)):
        form = {"recorded_at": f"2026-06-0{i + 1}T00:00:00Z", "operating_hours": 300 * i}
        if i == 0:
            form["baseline_depth_um"] = 0
        upload(client, keys["write"], asset["id"], synthetic_wav(d, 40 + i, duration_s=2.0), **form)
    rid = client.post(f"/api/v1/assets/{asset['id']}/reports", headers=h(keys["write"])).json()["id"]
    pdf = client.get(f"/api/v1/reports/{rid}", headers={**h(keys["read"]), "Accept": "application/pdf"}).content
    pages = PdfReader(io.BytesIO(pdf)).pages
    sizes = {(round(float(p.mediabox.width)), round(float(p.mediabox.height))) for p in pages}
    assert sizes == {(595, 842)}  # A4 in points, every page
    texts = [p.extract_text() for p in pages]
    for i, t in enumerate(texts, start=1):
        assert f"page {i} of {len(pages)}" in t
    html = client.get(f"/api/v1/reports/{rid}", headers={**h(keys["read"]), "Accept": "text/html"}).text
    headings = re.findall(r"<h2[^>]*>(.*?)</h2>", html) + re.findall(r"<figcaption>(.*?)</figcaption>", html)
    whole = " ".join(texts)
    for heading in headings:
        assert heading in whole, heading
    for needle in ("thresholds 5, 10, 20 µm", "wear limit", "95 %", "Data quality", "Mesh harmonics"):
        assert needle in whole, needle
    # the figures on the objects: fonts >= 8 pt, lines >= 0.8 pt, the TSA an envelope not a block
    summary = client.get(f"/api/v1/reports/{rid}", headers=h(keys["read"])).json()["summary"]
    from service.analysis.views import plot_of
    from db.models import Record

    with client.app.state.sessions() as s:
        plot = plot_of(s, s.get(Record, summary["provenance"]["latest_record_id"]))
    page = figures.figure_pages([("TSA waveform", lambda p: figures.tsa_waveform(plot, "w", p)),
                                 ("TSA order spectrum", lambda p: figures.order_spectrum(plot, None, "s", p))])[0]
    assert tuple(page.get_size_inches()) == figures.A4_IN
    page.canvas.draw()
    texts_ = [t for t in page.findobj(lambda o: hasattr(o, "get_fontsize") and hasattr(o, "get_text"))
              if t.get_text().strip() and t.get_visible()]
    assert texts_ and min(t.get_fontsize() for t in texts_) >= figures.MIN_FONT_PT
    lines = [ln for ax in page.get_axes() for ln in ax.get_lines()]
    assert lines and min(ln.get_linewidth() for ln in lines) >= figures.MIN_LINE_PT
    whole_ax = page.get_axes()[0]
    assert whole_ax.collections and not whole_ax.get_lines()  # the revolution as a band


def test_item14_warnings_cite_docs_model() -> None:
    """What users read (geometry warnings, the lubrication note, the presets' assumptions) cites
    docs/model.md sections that exist, never the physics reference users do not have."""
    from service.analysis.twin_views import lubrication_payload, resolve
    import twin.presets as presets
    from twin.lubrication import lubrication_along_path

    ctx = resolve("paper-gb2", None, 1, "paper")
    lub = lubrication_payload(ctx, lubrication_along_path(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant))
    said = [*ctx.geometry.warnings, lub["known_discrepancy"]["note"], *presets._NOTES]
    assert any("docs/model.md section 2" in w for w in ctx.geometry.warnings)
    model = (ROOT / "docs" / "model.md").read_text()
    for text in said:
        assert "physics-reference" not in text, text
        for cited in re.findall(r"docs/model\.md section (\d+)", text):
            assert re.search(rf"^## {cited}\. ", model, re.M), text


def test_item15_one_spelling_per_medium(client, keys, asset) -> None:
    from service.units import micro

    class Stream:
        def __init__(self, encoding: str) -> None:
            self.encoding = encoding

    assert micro(Stream("utf-8")) == "µm" and micro(Stream("ascii")) == "um"
    page = client.get(f"/assets/{asset['id']}", headers=h(keys["read"])).text
    visible = re.sub(r"<[^>]+>", " ", page)
    assert "µm" in visible and not re.search(r"\bum\b", visible)
    assert "m/s^2" not in visible

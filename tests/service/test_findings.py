"""Every finding in sight: the change test and the local-fault test in the CLI text, on the record
and asset pages, in the report and as implicit alarm rules that judge only records received after
the rules came; one record without a depth does not blank an asset's wear on the fleet view."""

from __future__ import annotations

import re
import tempfile
from datetime import datetime, timedelta, timezone
from functools import lru_cache
from pathlib import Path

import pytest
from sqlalchemy import update

from tests.conftest import SHARED
from tests.service.helpers import PRESET, h, synthetic_wav, upload

SQ = SHARED / "data" / "spectraquest-gearbox"
T0 = datetime(2026, 5, 1, 8, tzinfo=timezone.utc)
FINDING_RULES = ("change", "local_fault", "unexplained")


@lru_cache(maxsize=4)
def damaged_wav(seed: int, tooth: int = 5, loss_pct: float = 50.0) -> bytes:
    """``gearwatch simulate --tooth-damage TOOTH:PCT`` of the paper's stage 1 at 0 um, on the
    machine of :func:`synthetic_wav` (the same transfer path)."""
    from service.analysis.imperfections_cli import imperfections_of
    from service.analysis.synthetic_files import write_record
    from service.analysis.twin_views import resolve, simulate_record
    from twin.synthesis import SynthesisSpec

    ctx = resolve(PRESET)
    spec = SynthesisSpec(duration_s=4.0, fs_hz=12800.0, snr_db=20.0, gain=2.5, path_seed=42, seed=seed,
                         other_mesh_orders=ctx.gearbox.other_mesh_orders(0))
    sim = simulate_record(ctx, hours=None, depth_um=0.0, synthesis=spec,
                          imperfections=imperfections_of(0.0, 0.0, 0.0, [f"{tooth}:{loss_pct:g}"], "driven", 42))
    with tempfile.TemporaryDirectory() as tmp:
        return write_record(sim.record, Path(tmp) / "r.wav").read_bytes()


@pytest.mark.skipif(not (SQ / "b30hz0.csv.gz").is_file(), reason=f"shared SpectraQuest recordings not found at {SQ}")
def test_cli_text_shows_the_spectraquest_change_with_its_drivers(cli, cli_json) -> None:
    """The broken-tooth file against the healthy one: the text says the change is significant and
    names the drivers the JSON gives, largest |z| first."""
    args = (str(SQ / "b30hz0.csv.gz"), "--teeth", "32", "--fs", "12800", "--baseline", str(SQ / "h30hz0.csv.gz"))
    code, out, err = cli("analyze", *args)
    assert code == 0, err
    d = cli_json("analyze", *args)
    assert d["change"]["significant"]
    line = next(x for x in out.splitlines() if "change" in x)
    assert line.startswith("FOUND: significant change against 1 baseline")
    named = re.findall(r"(\S+) \(z = ", line)
    assert named == [x["feature"] for x in d["change"]["drivers"][:3]]
    assert "local fault" in out  # the local-fault test's outcome is said either way


def _set_starts(sessions, at: datetime) -> None:
    from db.models import ImplicitRuleStart

    with sessions() as s:
        s.execute(update(ImplicitRuleStart).values(judges_from=at))
        s.commit()


@pytest.mark.slow
def test_tooth_damage_shows_everywhere_and_raises_the_finding_rules(client, keys, asset, sessions) -> None:
    """Two healthy baselines, then a record with a damaged tooth: with the rules' start after the
    records (as for records received before the upgrade, then re-analysed) nothing is raised; with
    it before, the change, local-fault and unexplained rules raise alert alarms and events, and the
    record page, the asset page and the report show both findings."""
    from service.alarms import store as alarm_store

    aid = asset["id"]
    _set_starts(sessions, datetime.now(timezone.utc) + timedelta(days=1))
    for i in range(2):
        r = upload(client, keys["write"], aid, synthetic_wav(0.0, 700 + i), f"h{i}.wav",
                   recorded_at=(T0 + timedelta(hours=i)).isoformat(), baseline_depth_um=0)
        assert r.status_code == 201, r.text
    r = upload(client, keys["write"], aid, damaged_wav(703), "d.wav", recorded_at=(T0 + timedelta(hours=2)).isoformat())
    assert r.status_code == 201, r.text
    rec = r.json()
    a = rec["analysis"]
    assert a["change"]["significant"] and a["local_fault"]["found"] and a["local_fault"]["tooth"] == 5
    alarms = client.get("/api/v1/alarms", params={"asset_id": aid}, headers=h(keys["read"])).json()["data"]
    assert not [x for x in alarms if x["rule"] in FINDING_RULES]  # older than the rules: not judged
    # the rules came before the records: a re-evaluation judges them
    _set_starts(sessions, T0 - timedelta(days=1))
    with sessions() as s:
        alarm_store.reevaluate(s, aid, "value")
        s.commit()
    alarms = client.get("/api/v1/alarms", params={"asset_id": aid}, headers=h(keys["read"])).json()["data"]
    raised = {x["rule"]: x for x in alarms}
    assert set(FINDING_RULES) <= set(raised)
    assert all(raised[n]["level"] == "alert" and raised[n]["raised_record_id"] == rec["id"] for n in FINDING_RULES)
    events = client.get("/api/v1/events", params={"asset_id": aid, "kind": "raised"},
                        headers=h(keys["read"])).json()["data"]
    assert {e["rule"] for e in events} >= set(FINDING_RULES)
    # the pages
    page = client.get(f"/assets/{aid}/records/{rec['id']}", headers=h(keys["read"])).text
    findings = page.split('id="findings"')[1].split("</section>")[0]
    assert 'data-finding="change" data-found="true"' in findings and "significant change against 2 baselines" in findings
    assert a["change"]["drivers"][0]["feature"] in findings  # the evidence: every driver
    assert 'data-finding="local_fault" data-found="true"' in findings and "driven gear, tooth 5" in findings
    # the residual around the faulty tooth: the driven shaft's, tooth 5 shaded
    residual = findings.split('class="wide residual"')
    assert len(residual) == 2 and "TSA residual of the driven shaft" in residual[1] and 'class="tooth"' in residual[1]
    page = client.get(f"/assets/{aid}", headers=h(keys["read"])).text
    card = page.split('id="asset-findings"')[1].split("</dd>")[0]
    assert "significant change" in card and "tooth 5" in card
    assert f'/assets/{aid}/records/{rec["id"]}#findings' in card
    # the report, HTML and its JSON summary
    rep = client.post(f"/api/v1/assets/{aid}/reports", headers=h(keys["write"]))
    assert rep.status_code in (200, 201), rep.text
    html = client.get(f"/reports/{rep.json()['id']}", headers=h(keys["read"])).text
    section = html.split('id="findings"')[1].split("</section>")[0]
    assert "significant change" in section and "driven gear, tooth 5" in section
    summary = client.get(f"/api/v1/reports/{rep.json()['id']}", headers={**h(keys["read"]), "Accept": "application/json"}).json()
    assert [f["kind"] for f in summary["summary"]["findings"] if f["found"]] == ["change", "local_fault"]


@pytest.mark.skipif(not (SQ / "h30hz0.csv.gz").is_file(), reason=f"shared SpectraQuest recordings not found at {SQ}")
def test_a_no_model_record_is_flagged_and_keeps_the_assets_wear(client, keys, asset) -> None:
    """An upload from another machine (no_model) after an estimate: the fleet row keeps the
    estimate's depth and band, says when it is from, and flags the latest record."""
    aid = asset["id"]
    r = upload(client, keys["write"], aid, synthetic_wav(3.0, 5), "r.wav", recorded_at=T0.isoformat())
    assert r.status_code == 201, r.text
    first = r.json()
    assert first["analysis"]["wear"]["depth_um"] is not None
    r = upload(client, keys["write"], aid, (SQ / "h30hz0.csv.gz").read_bytes(), "other.csv.gz", fs="12800",
               recorded_at=(T0 + timedelta(hours=1)).isoformat())
    assert r.status_code == 201, r.text
    assert r.json()["analysis"]["wear"]["state"] == "no_model"
    row = next(x for x in client.get("/api/v1/fleet/health", headers=h(keys["read"])).json()["assets"] if x["id"] == aid)
    w = first["analysis"]["wear"]
    assert row["wear_depth_um"] == pytest.approx(w["depth_um"]) and row["state"] == w["state"]
    assert row["latest_flag"] == row["latest_state"] == "no_model"
    assert row["estimate"]["record_id"] == first["id"] and row["estimate"]["recorded_at"].startswith("2026-05-01T08:00")
    page = client.get("/", headers=h(keys["read"])).text
    cells = page.split(f'data-asset="{aid}"')[1].split("</tr>")[0]
    assert 'data-flag="no_model"' in cells and f"{w['depth_um']:.2f}" in cells and "wear of 2026-05-01" in cells
    page = client.get(f"/assets/{aid}", headers=h(keys["read"])).text
    assert 'id="asset-latest-flag"' in page and f"{w['depth_um']:.2f} µm" in page.split('id="asset-wear"')[1][:200]


def _plant(sessions, asset_id: int, rows: list[tuple[datetime, float | None, float, dict]]) -> list[int]:
    """Records with analyses as the pipeline stores them, without running it: (recorded_at,
    operating hours, depth um, extra wear fields) each; the rollups and latest pointer rebuilt and
    the alarms re-evaluated as after a re-analysis. The record ids."""
    from db.models import Record
    from service.alarms import store as alarm_store
    from service.records.derived import rebuild_derived
    from service.records.rows import analysis_row

    ids = []
    with sessions() as s:
        for i, (at, hours, depth, extra) in enumerate(rows):
            rec = Record(asset_id=asset_id, recorded_at=at, operating_hours=hours, content_hash=f"{asset_id}-{i:060d}",
                         blob=f"planted/{i}", filename=f"p{i}.wav", size_bytes=1, fs_hz=12800.0, samples=1,
                         channels=["vib"], read_options={})
            s.add(rec)
            s.flush()
            wear = {"depth_um": depth, "ci95_um": [depth - 0.4, depth + 0.4], "state": extra.pop("state", "mild"),
                    "calibrated": True, **extra}
            s.add(analysis_row(rec, {"wear": wear}, {}, None, None))
            ids.append(rec.id)
        s.flush()
        rebuild_derived(s, asset_id)
        alarm_store.reevaluate(s, asset_id, "reanalysis")
        s.commit()
    return ids


def test_band_probability_limit_rule_and_overdue_projection(client, keys, asset, sessions) -> None:
    """A run past the wear limit logged at 48 operating hours a calendar day: the band with its
    probability on the fleet row, the asset and record pages; P(over limit) beside the limit; the
    wear_limit rule at danger; the projection at 24 h a day, flagged, and overdue since a date in
    the past with its interval; the fitted line drawn through the fit's values at the records."""
    aid = asset["id"]
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    # 4 records a day apart, 48 operating hours apart; a stop of 10 days before the last one
    days, depths = (0, 1, 2, 12), (17.0, 19.0, 21.0, 23.0)
    probs = ({"state": "severe", "state_probability": 0.6, "p_over_limit": 0.05},
             {"state": "severe", "state_probability": 0.7, "p_over_limit": 0.2},
             {"state": "severe", "state_probability": 0.97, "p_over_limit": 0.9},
             {"state": "severe", "state_probability": 0.78, "p_over_limit": 0.999})
    ids = _plant(sessions, aid, [(t0 + timedelta(days=d), 48.0 * i, depth, dict(p))
                                 for i, (d, depth, p) in enumerate(zip(days, depths, probs))])
    rate = client.get(f"/api/v1/assets/{aid}/wear-rate", headers=h(keys["read"])).json()
    assert rate["basis"] == "operating_hours" and rate["operating_hours_consistent"] is False
    assert "24 operating hours a day" in rate["note"]
    assert rate["hours_to_limit"] == 0.0 and rate["overdue"] is True
    crossed = datetime.fromisoformat(rate["date_to_limit"])
    last = t0 + timedelta(days=12)
    # the line crossed 20 um at 72 operating hours, between the 2nd and 3rd records (48 and 96 h, a
    # day apart): half way between them on the calendar
    crossing_h = 144.0 - (rate["current_depth_um"] - 20.0) / rate["rate_um_per_hour"]
    assert crossing_h == pytest.approx(72.0, abs=0.5)
    assert crossed == pytest.approx(t0 + timedelta(days=1 + (crossing_h - 48) / 48), abs=timedelta(seconds=1))
    early, late = (None if d is None else datetime.fromisoformat(d) for d in rate["date_to_limit_ci95"])
    assert late is not None and crossed <= late <= last and (early is None or early <= crossed)
    assert len(rate["fit_line"]) == 4
    # the fit in operating hours: the stop leaves the line flat on the calendar axis
    f = [p["depth_um"] for p in rate["fit_line"]]
    assert f[3] - f[2] == pytest.approx(f[2] - f[1], rel=1e-9)
    page = client.get(f"/assets/{aid}", headers=h(keys["read"])).text
    assert "overdue since " + crossed.date().isoformat() in page.split('id="asset-projection"')[1][:400]
    assert 'id="asset-hours-inconsistent"' in page
    assert re.search(r'id="asset-state">severe<span class="probability">, 78 %</span>', page) and 'id="asset-p-over-limit">&gt; 99 %' in page
    chart = page.split('id="wear-chart"')[1].split("</figure>")[0]
    assert "latest P(over) &gt; 99 %" in chart and chart.count('class="fit"') == 1
    fit = re.search(r'<polyline class="fit" points="([^"]+)"', chart)[1].split()
    assert len(fit) == 4
    record = client.get(f"/assets/{aid}/records/{ids[-1]}", headers=h(keys["read"])).text
    assert 'id="record-state">severe<span class="probability">, 78 %</span>' in record and "P(over limit) &gt; 99 %" in record
    row = next(x for x in client.get("/api/v1/fleet/health", headers=h(keys["read"])).json()["assets"] if x["id"] == aid)
    assert row["state"] == "severe" and row["state_probability"] == 0.78 and row["latest_flag"] is None
    fleet = client.get("/", headers=h(keys["read"])).text
    assert 'severe<span class="probability">, 78 %</span>' in fleet.split(f'data-asset="{aid}"')[1].split("</tr>")[0]
    # the wear_limit rule judged the planted (re-evaluated) records: danger from the third on
    alarms = client.get("/api/v1/alarms", params={"asset_id": aid}, headers=h(keys["read"])).json()["data"]
    limit = next(x for x in alarms if x["rule"] == "wear_limit")
    assert limit["level"] == "danger" and limit["raised_record_id"] == ids[2] and limit["value"] == 0.9
    # the report: the state line with its probability, P(over limit), the overdue date
    rep = client.post(f"/api/v1/assets/{aid}/reports", headers=h(keys["write"]))
    assert rep.status_code in (200, 201), rep.text
    html = client.get(f"/reports/{rep.json()['id']}", headers=h(keys["read"])).text
    assert 'id="report-state">severe, 78 %' in html and 'id="report-p-over-limit">&gt; 99 %' in html
    assert "overdue since " + crossed.date().isoformat() in html.split('id="projection"')[1][:300]


def test_band_and_finding_words() -> None:
    from service.analysis.findings import band_text, change_finding, local_fault_finding, over_limit_text, percent

    assert [percent(p) for p in (0.0, 0.004, 0.5, 0.78, 0.996, 1.0)] == ["< 1 %", "< 1 %", "50 %", "78 %", "> 99 %", "> 99 %"]
    assert band_text({"state": "moderate", "state_probability": 0.78}) == "moderate, 78 %"
    assert band_text({"state": "moderate"}) == "moderate" and band_text(None) is None  # stored before the field
    assert over_limit_text({"state": "severe"}) is None
    assert over_limit_text({"p_over_limit": 0.6, "beyond_curve": True}).startswith("P(over limit) 60 %, the interval")
    quiet = change_finding({"significant": False, "p_value": 0.4, "drivers": [], "baselines": 3})
    assert not quiet.found and quiet.text == "no significant change against 3 baselines (p = 0.4)"
    blind = local_fault_finding({"found": True, "shaft": "driver", "tooth": None, "severity_db": 13.0, "p_value": 1e-9})
    assert blind.found and "tooth unknown (no angle reference)" in blind.text

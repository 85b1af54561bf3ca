"""Inspections (admin changes, every change kept) and the twin prognosis contract."""

from __future__ import annotations

import time
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
import sqlalchemy as sa
from sqlalchemy import select

from db.models import Analysis, PrognosisSummary, Record, TwinCurveRow
from service.records.documents import service_sessions
from db.session import make_engine, session_factory
from service.settings import Settings
from tests.service.helpers import h

INSPECTION = {"inspected_at": "2026-11-01T08:00:00Z", "operating_hours": 300.0, "max_wear_depth_um": 6.0,
              "uncertainty_um": 1.0, "member": "driven", "method": "profilometer", "note": "replica at stop 3"}


def _add_analyses(settings: Settings, asset_id: int) -> None:
    """Stored analyses as the estimator with the fitted torque axis writes them (a profile and a
    fitted torque) and as older ones do (depth and interval only)."""
    engine = make_engine(settings.database)
    t0 = datetime(2026, 10, 20, tzinfo=timezone.utc)
    grid = np.linspace(0.0, 20.0, 41)
    with service_sessions(settings, engine)() as s:
        for i, hours in enumerate((24.0, 96.0, 192.0, 288.0)):
            depth = 1.0 + 0.018 * hours
            rec = Record(asset_id=asset_id, recorded_at=t0 + timedelta(hours=hours), operating_hours=hours,
                         torque_nm=None, content_hash=f"{i:064d}", blob=f"b{i}", filename="r.wav", size_bytes=1,
                         fs_hz=12800.0, samples=1, channels=["v"], read_options={})
            s.add(rec)
            s.flush()
            wear = {"depth_um": depth, "ci95_um": [depth - 2.0, depth + 2.0], "state": "healthy"}
            if i % 2:
                wear["loglik"] = {"depth_um": grid.tolist(), "value": (-0.5 * ((grid - depth) / 1.0) ** 2).tolist()}
                wear["operating_point"] = {"torque_nm": 520.0, "torque_ci95_nm": [480.0, 560.0], "source": "fitted"}
            s.add(Analysis(record_id=rec.id, asset_id=asset_id, recorded_at=rec.recorded_at, state="healthy",
                           wear_depth_um=depth, wear_lo_um=depth - 2.0, wear_hi_um=depth + 2.0, payload={"wear": wear},
                           loglik=wear.get("loglik"), fitted_torque_nm=(wear.get("operating_point") or {}).get("torque_nm"),
                           metrics={}, code_version="test"))
        s.commit()
    engine.dispose()


def test_inspections_admin_only_and_every_change_kept(client, keys, asset) -> None:
    url = f"/api/v1/assets/{asset['id']}/inspections"
    assert client.post(url, json=INSPECTION, headers=h(keys["write"])).status_code == 403
    r = client.post(url, json=INSPECTION, headers=h(keys["admin"]))
    assert r.status_code == 201, r.text
    made = r.json()
    assert made["max_wear_depth_um"] == 6.0 and made["created_by"] == "admin-key"
    bad = client.post(url, json={**INSPECTION, "uncertainty_um": -1}, headers=h(keys["admin"]))
    assert bad.status_code == 422 and "uncertainty_um" in bad.json()["detail"] and "0.001" in bad.json()["detail"]
    assert client.post(url, json={**INSPECTION, "inspected_at": "yesterday"}, headers=h(keys["admin"])).status_code == 422
    assert client.post(url, json={**INSPECTION, "member": "sun"}, headers=h(keys["admin"])).status_code == 422
    one = f"{url}/{made['id']}"
    assert client.patch(one, json={"max_wear_depth_um": 6.5}, headers=h(keys["write"])).status_code == 403
    r = client.patch(one, json={"max_wear_depth_um": 6.5}, headers=h(keys["admin"]))
    assert r.status_code == 200 and r.json()["max_wear_depth_um"] == 6.5
    listed = client.get(url, headers=h(keys["read"])).json()
    assert listed["count"] == 1 and listed["data"][0]["max_wear_depth_um"] == 6.5
    assert client.delete(one, headers=h(keys["admin"])).status_code == 204
    assert client.get(url, headers=h(keys["read"])).json()["count"] == 0
    history = client.get(f"{url}/history", headers=h(keys["read"])).json()["data"]
    assert [c["action"] for c in history] == ["create", "update", "delete"]
    assert [c["values"]["max_wear_depth_um"] for c in history] == [6.0, 6.5, 6.5]
    assert {c["by"] for c in history} == {"admin-key"}
    assert client.get("/api/v1/assets/999/inspections", headers=h(keys["read"])).status_code == 404


def _prepared(client, url: str, key: str):
    """The first GET of a gearbox's prognosis is 202 "being prepared" while its wear-rate table is
    built in the background; then it answers."""
    first = client.get(url, headers=h(key))
    assert first.status_code == 202, first.text
    assert first.json()["status"] == "preparing" and "being prepared" in first.json()["detail"]
    assert int(first.headers["Retry-After"]) == first.json()["retry_after_s"] > 0
    deadline = time.monotonic() + 120.0
    while (r := client.get(url, headers=h(key))).status_code == 202 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert r.status_code == 200, r.text
    return r


def test_prognosis_contract_and_what_an_inspection_does(client, keys, asset, settings) -> None:
    _add_analyses(settings, asset["id"])
    url = f"/api/v1/assets/{asset['id']}/prognosis"
    before = _prepared(client, url, keys["read"])
    p = before.json()
    assert p["method"] == "twin"
    for key in ("wear_rate_scale", "bias_um", "expected_depth_um", "hours_to_limit", "date_to_limit"):
        assert set(p[key]) >= {"median", "ci90"} and len(p[key]["ci90"]) == 2
    assert set(p["linear"]) >= {"hours_to_limit", "ci90"}
    assert p["inputs"]["records"] == 4 and p["inputs"]["inspections"] == 0
    assert p["inputs"]["likelihood_profiles"] == 2 and p["inputs"]["gaussian_fallback"] == 2
    lo, hi = p["hours_to_limit"]["ci90"]
    assert lo <= p["hours_to_limit"]["median"] <= hi
    datetime.fromisoformat(p["date_to_limit"]["median"])
    # an inspection far deeper than the twin's default: the scale rises, the limit comes nearer
    r = client.post(f"/api/v1/assets/{asset['id']}/inspections",
                    json={**INSPECTION, "max_wear_depth_um": 14.0, "uncertainty_um": 0.5}, headers=h(keys["admin"]))
    assert r.status_code == 201
    after = client.get(url, headers=h(keys["read"])).json()
    assert after["inputs"]["inspections"] == 1
    assert after["wear_rate_scale"]["median"] > 1.5 * p["wear_rate_scale"]["median"]
    assert after["hours_to_limit"]["median"] < p["hours_to_limit"]["median"]
    assert abs(after["expected_depth_um"]["median"] - 14.0) < 2.0
    # s is log-normal: its interval narrows as a ratio (hi / lo), the width at a scale 2.5 times larger is no measure
    ci = after["wear_rate_scale"]["ci90"]
    assert ci[1] / ci[0] < p["wear_rate_scale"]["ci90"][1] / p["wear_rate_scale"]["ci90"][0]
    assert client.get("/api/v1/assets/999/prognosis", headers=h(keys["read"])).status_code == 404


def test_inspections_on_the_wear_trend_and_in_reports(client, keys, asset) -> None:
    from service.web import charts

    r = client.post(f"/api/v1/assets/{asset['id']}/inspections", json=INSPECTION, headers=h(keys["admin"]))
    assert r.status_code == 201
    report = client.post(f"/api/v1/assets/{asset['id']}/reports", headers=h(keys["write"]))
    assert report.status_code == 201, report.text
    got = client.get(f"/api/v1/reports/{report.json()['id']}", headers={**h(keys["read"]), "Accept": "application/json"})
    shown = got.json()["summary"]["inspections"]
    assert len(shown) == 1 and shown[0]["depth_um"] == 6.0
    assert shown[0]["lo"] == pytest.approx(6.0 - 1.96) and shown[0]["hi"] == pytest.approx(6.0 + 1.96)
    svg = charts.wear_trend([], [5.0, 10.0, 20.0], 20.0, None, "t", "l", inspections=shown)
    assert "inspection (95 % error bar)" in svg and "no wear estimates yet" not in svg


def _forbid(monkeypatch, name: str, why: str) -> None:
    """Make ``service.asset_prognosis.<name>`` fail the test with ``why`` if it is called."""
    from service import asset_prognosis

    def forbidden(*_args, **_kwargs):
        raise AssertionError(why)

    monkeypatch.setattr(asset_prognosis, name, forbidden)


def test_prognosis_answer_is_kept_until_an_input_changes(client, keys, asset, settings, monkeypatch) -> None:
    _add_analyses(settings, asset["id"])
    url = f"/api/v1/assets/{asset['id']}/prognosis"
    first = _prepared(client, url, keys["read"]).json()
    _forbid(monkeypatch, "update", "the update ran although no input changed")
    assert client.get(url, headers=h(keys["read"])).json() == first
    # a re-analysis rewrites an analysis in place (a new created_at and depth): the update runs again
    _reanalyse_first(settings, asset["id"])
    monkeypatch.undo()
    again = client.get(url, headers=h(keys["read"]))
    assert again.status_code == 200 and again.json() != first


def test_an_inspection_change_reuses_the_asset_record_arrays(client, keys, asset, settings, monkeypatch) -> None:
    """The records' part of the update is kept under a key of the records and their analyses: an
    inspection change reruns the update without reading them again, a re-analysis reads them anew
    and replaces the asset's kept arrays (one row per asset), and deleting the asset removes them."""
    from service import asset_prognosis

    _add_analyses(settings, asset["id"])
    url = f"/api/v1/assets/{asset['id']}/prognosis"
    first = _prepared(client, url, keys["read"]).json()
    _forbid(monkeypatch, "_read_records", "the records were read again although only an inspection changed")
    assert client.post(f"/api/v1/assets/{asset['id']}/inspections", json=INSPECTION, headers=h(keys["admin"])).status_code == 201
    inspected = client.get(url, headers=h(keys["read"])).json()
    assert inspected["inputs"]["inspections"] == 1 and inspected["inputs"]["records"] == first["inputs"]["records"]
    assert inspected["hours_to_limit"] != first["hours_to_limit"]
    monkeypatch.undo()
    _reanalyse_first(settings, asset["id"])
    assert client.get(url, headers=h(keys["read"])).json()["expected_depth_um"] != inspected["expected_depth_um"]
    engine = make_engine(settings.database)

    def kept() -> list[str]:
        with session_factory(engine)() as s:
            return s.scalars(select(TwinCurveRow.key).where(TwinCurveRow.key.startswith(f"{asset_prognosis.RECORDS_PREFIX}{asset['id']}-"))).all()

    assert len(kept()) == 1
    # deleting the asset deletes its kept arrays too (their key is no foreign key)
    assert client.delete(f"/api/v1/assets/{asset['id']}", headers=h(keys["admin"])).status_code == 204
    assert kept() == []
    engine.dispose()


def _reanalyse_first(settings: Settings, asset_id: int) -> None:
    """What a re-analysis does to the asset's first analysis: a new depth and ``created_at``, in place."""
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        row = s.scalars(select(Analysis).where(Analysis.asset_id == asset_id).order_by(Analysis.id)).first()
        row.wear_depth_um, row.created_at = row.wear_depth_um + 1.0, datetime.now(timezone.utc)
        s.commit()
    engine.dispose()


def _add_rows(settings: Settings, asset_id: int, hours: np.ndarray, *, profile_every: int = 0) -> None:
    """Records (recorded at their hours after a start date) and their analyses, in bulk: depth and
    interval, and the likelihood profile and fitted torque on every ``profile_every``-th row (none if 0)."""
    engine = make_engine(settings.database)
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    grid = np.linspace(0.0, 20.0, 41)
    with service_sessions(settings, engine)() as s:
        first = (s.scalar(select(sa.func.max(Record.id))) or 0) + 1
        ids = range(first, first + hours.size)
        s.execute(sa.insert(Record), [dict(id=i, asset_id=asset_id, recorded_at=t0 + timedelta(hours=float(x)),
                                           operating_hours=float(x), torque_nm=450.0 + 10.0 * (i % 9), content_hash=f"{i:064d}",
                                           blob=f"b{i}", filename="r.wav", size_bytes=1, fs_hz=12800.0, samples=1,
                                           channels=["v"], read_options={}) for i, x in zip(ids, hours)])
        rows = []
        for i, x in zip(ids, hours):
            depth = 1.0 + 0.01 * x + 0.3 * np.sin(i)
            wear = {"depth_um": depth, "ci95_um": [depth - 1.5, depth + 1.5], "state": "healthy"}
            if profile_every and i % profile_every == 0:
                wear["loglik"] = {"depth_um": grid.tolist(), "value": (-0.5 * ((grid - depth) / 0.8) ** 2).tolist()}
                wear["operating_point"] = {"torque_nm": 520.0, "torque_ci95_nm": [480.0, 560.0], "source": "fitted"}
            rows.append(dict(record_id=i, asset_id=asset_id, recorded_at=t0 + timedelta(hours=float(x)), state="healthy",
                             wear_depth_um=depth, wear_lo_um=depth - 1.5, wear_hi_um=depth + 1.5, payload={"wear": wear},
                             metrics={}, code_version="test"))
        s.execute(sa.insert(Analysis), rows)
        s.commit()
    engine.dispose()


def _numbers(body: dict) -> list[float]:
    """Every number of an answer, in order (dates as seconds)."""
    if isinstance(body, dict):
        return [x for k in sorted(body) for x in _numbers(body[k])]
    if isinstance(body, list):
        return [x for v in body for x in _numbers(v)]
    if isinstance(body, str):
        try:
            return [datetime.fromisoformat(body).timestamp()]
        except ValueError:
            return []
    return [] if body is None else [float(body)]


def _rebuilt(client, settings: Settings, url: str, key: str, asset_id: int) -> dict:
    """The answer from the asset's records read anew: its kept arrays and answer dropped."""
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        s.execute(sa.delete(TwinCurveRow).where(TwinCurveRow.key.startswith(f"prognosis-records-{asset_id}-")))
        s.execute(sa.delete(PrognosisSummary).where(PrognosisSummary.asset_id == asset_id))
        s.commit()
    engine.dispose()
    return client.get(url, headers=h(key)).json()


def test_new_records_are_appended_to_the_kept_arrays_and_answer_as_a_rebuild(client, keys, asset, settings, monkeypatch) -> None:
    """Rows added after the kept arrays' last record are read alone and appended (here across a
    merge of the groups: 100 -> 140 records, 2 -> 4 per group): the same answer as reading every row
    anew, to 1e-9. A re-analysis of an older row, or a new record whose operating hours sort among
    the kept ones, reads every row anew."""
    from service import asset_prognosis

    _add_rows(settings, asset["id"], np.arange(1.0, 101.0) * 6.0, profile_every=7)
    url = f"/api/v1/assets/{asset['id']}/prognosis"
    _prepared(client, url, keys["read"])
    reads: list[int] = []
    read_all = asset_prognosis._read_records
    monkeypatch.setattr(asset_prognosis, "_read_records", lambda *args: reads.append(1) or read_all(*args))
    for hours in (np.arange(101.0, 141.0) * 6.0, np.array([141.0 * 6.0])):
        _add_rows(settings, asset["id"], hours, profile_every=7)
        appended = client.get(url, headers=h(keys["read"])).json()
        assert not reads, "the kept rows were read again although records were only appended"
        assert appended["inputs"]["records"] == 100 + 40 + (hours.size == 1)
        rebuilt = _rebuilt(client, settings, url, keys["read"], asset["id"])
        assert reads == [1]
        reads.clear()
        assert rebuilt["inputs"] == appended["inputs"]
        np.testing.assert_allclose(_numbers(appended), _numbers(rebuilt), rtol=1e-9)
    # a re-analysis of an old row: read anew
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        row = s.scalars(select(Analysis).where(Analysis.asset_id == asset["id"]).order_by(Analysis.id)).first()
        row.wear_depth_um, row.created_at = row.wear_depth_um + 1.0, datetime.now(timezone.utc)
        s.commit()
    engine.dispose()
    client.get(url, headers=h(keys["read"]))
    assert reads == [1]
    # a new record among the kept ones' hours (an out-of-order upload): read anew
    _add_rows(settings, asset["id"], np.array([300.5]))
    assert client.get(url, headers=h(keys["read"])).json()["inputs"]["records"] == 142
    assert reads == [1, 1]
    # and one after them again: appended
    _add_rows(settings, asset["id"], np.array([2000.0]))
    assert client.get(url, headers=h(keys["read"])).json()["inputs"]["records"] == 143
    assert reads == [1, 1]


def test_a_stored_profile_the_update_cannot_read_falls_back_to_the_depth_and_interval() -> None:
    """A profile with a null or infinite value, unsorted depths or lengths that differ is not read
    (the update refuses non-finite rows); its record enters by the Gaussian fallback."""
    from service.asset_prognosis import _usable

    grid = [0.0, 0.5, 1.0, 1.5]
    assert _usable({"depth_um": grid, "value": [-2.0, -0.5, 0.0, -0.5]})
    for bad in ({"depth_um": grid, "value": [-2.0, None, 0.0, -0.5]}, {"depth_um": grid, "value": [-2.0, float("-inf"), 0.0, -0.5]},
                {"depth_um": grid, "value": [-2.0, 0.0]}, {"depth_um": [0.0, 1.0, 0.5, 1.5], "value": [-2.0, -0.5, 0.0, -0.5]},
                {"depth_um": grid, "value": "x"}, [grid], None):
        assert not _usable(bad), bad

"""Records through the API: upload contract and formats, every rejection with nothing stored,
duplicates, baselines and recalibration, records queries, the twin endpoints, restart."""

from __future__ import annotations

import gzip
import io

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.io import savemat, wavfile

from service.app import create_app
from tests.service.helpers import PRESET, blob_files, h, synthetic_wav, upload

PROBLEM = "application/problem+json"


def records_stored(client, key, asset_id) -> int:
    return client.get(f"/api/v1/assets/{asset_id}/records", headers=h(key)).json()["count"]


@pytest.mark.contract
def test_upload_contract_matches_analyze_json(client, keys, asset, cli_json, tmp_path) -> None:
    data = synthetic_wav(0.0, 0)
    r = upload(client, keys["write"], asset["id"], data, "base.wav", baseline_depth_um=0,
               recorded_at="2026-03-01T08:00:00Z", operating_hours=0)
    assert r.status_code == 201, r.text
    body = r.json()
    assert isinstance(body["id"], int) and body["duplicate"] is False
    a = body["analysis"]
    assert set(a["wear"]) >= {"depth_um", "ci95_um", "state", "calibrated"}
    assert a["wear"]["calibrated"] is True and a["wear"]["state"] == "healthy"
    assert len(a["wear"]["ci95_um"]) == 2 and a["wear"]["ci95_um"][0] <= a["wear"]["depth_um"] <= a["wear"]["ci95_um"][1]
    assert isinstance(a["indicators"], dict) and "fm4" in a["indicators"]
    assert [x["k"] for x in a["harmonics"]] == [1, 2, 3, 4]
    assert isinstance(a["quality"]["warnings"], list)
    assert body["recorded_at"].startswith("2026-03-01T08:00:00") and body["baseline_depth_um"] == 0.0
    # the same shape as `gearwatch analyze --json`
    path = tmp_path / "base.wav"
    path.write_bytes(data)
    cli_payload = cli_json("analyze", str(path), "--preset", PRESET)
    assert set(a) >= set(cli_payload) - {"record"}
    assert set(a["wear"]) == set(cli_payload["wear"])
    assert set(a["indicators"]) == set(cli_payload["indicators"])
    # baseline change: the first baseline has nothing to compare against; a later record of the same machine
    # is tested against the stored baseline features and shaft averages (no raw file re-read)
    assert a["change"] is None and a["local_fault"]["found"] is False
    later = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 5), "later.wav").json()["analysis"]
    ch = later["change"]
    assert set(ch) >= {"statistic", "p_value", "significant", "drivers"} and ch["baselines"] == 1
    assert ch["significant"] is False and all(set(d) == {"feature", "value", "baseline", "z"} for d in ch["drivers"])
    lf = later["local_fault"]
    assert lf["found"] is False and lf["tooth"] is None and set(lf["indicators"]) == {"driver", "driven"}
    assert "na4" in lf["indicators"]["driven"] and later["wear"]["state"] == "healthy"


def test_upload_defaults_and_duplicate(client, keys, asset, settings) -> None:
    data = synthetic_wav(3.0, 1)
    first = upload(client, keys["write"], asset["id"], data)
    assert first.status_code == 201
    body = first.json()
    assert body["speed_rpm"] is None and body["analysis"]["wear"]["calibrated"] is False
    assert any("not calibrated" in w for w in body["analysis"]["quality"]["warnings"])
    again = upload(client, keys["write"], asset["id"], data, "same-bytes-other-name.wav")
    assert again.status_code == 200 and again.json()["duplicate"] is True and again.json()["id"] == body["id"]
    assert records_stored(client, keys["read"], asset["id"]) == 1
    assert len(blob_files(settings)) == 1
    # the same bytes for another asset are that asset's record (one file in the store)
    other = client.post("/api/v1/assets", json={"name": "twin-of-gb2", "preset": PRESET}, headers=h(keys["write"])).json()
    r = upload(client, keys["write"], other["id"], data)
    assert r.status_code == 201 and r.json()["id"] != body["id"]
    assert len(blob_files(settings)) == 1


def _formats(wav: bytes) -> dict[str, tuple[bytes, dict]]:
    fs, x = wavfile.read(io.BytesIO(wav))
    x = x.astype(np.float64)
    t = np.arange(x.shape[0]) / fs
    csv = "time_s,acc,tacho\n" + "\n".join(f"{a:.8f},{b:.7g},{c:.4g}" for a, b, c in zip(t, x[:, 0], x[:, 1]))
    npz, npy, mat = io.BytesIO(), io.BytesIO(), io.BytesIO()
    np.savez(npz, vibration=x[:, 0], tacho=x[:, 1], fs=np.float64(fs))
    np.save(npy, x)
    savemat(mat, {"vibration": x[:, 0], "tacho": x[:, 1], "fs": float(fs)})
    return {
        "r.wav": (wav, {}),
        "r.csv": (csv.encode(), {}),
        "r.npz": (npz.getvalue(), {}),
        "r.npy": (npy.getvalue(), {"fs": fs, "vibration_channel": "0", "tacho_channel": "1"}),
        "r.mat": (mat.getvalue(), {}),
        "r.wav.gz": (gzip.compress(wav), {}),
    }


@pytest.mark.parametrize("name", ["r.wav", "r.csv", "r.npz", "r.npy", "r.mat", "r.wav.gz"])
def test_every_upload_format(client, keys, asset, name) -> None:
    data, form = _formats(synthetic_wav(5.0, 2))[name]
    r = upload(client, keys["write"], asset["id"], data, name, **form)
    assert r.status_code == 201, r.text
    a = r.json()["analysis"]
    assert a["mesh"]["found"] and a["wear"] is not None
    assert r.json()["fs_hz"] == 12800.0


def test_rejections_are_problems_and_store_nothing(client, keys, asset, settings) -> None:
    aid = asset["id"]
    wav = synthetic_wav(0.0, 0)
    flat = io.BytesIO()
    wavfile.write(flat, 8000, np.zeros(8000, np.float32))
    cases = [
        (b"\x00\x01\x02garbage" * 100, "x.bin", {}, 415, "unsupported"),
        (b"", "empty.wav", {}, 422, "empty"),
        (b"1.0\n2.0\n3.0\n" * 100, "nofs.csv", {}, 422, "fs"),
        (flat.getvalue(), "flat.wav", {}, 422, "flat"),
        (b"RIFF....WAVEjunk", "broken.wav", {}, 422, ""),
        (wav, "r.wav", {"recorded_at": "yesterday"}, 422, "ISO 8601"),
        (wav, "r.wav", {"speed_rpm": "fast"}, 422, "number"),
        (wav, "r.wav", {"speed_rpm": "-5"}, 422, "speed_rpm"),
        (wav, "r.wav", {"vibration_channel": "accel-9"}, 422, "accel-9"),
        (wav, "r.wav", {"pulses_per_rev": "1.5"}, 422, "whole"),
    ]
    for data, name, form, status, words in cases:
        r = upload(client, keys["write"], aid, data, name, **form)
        assert r.status_code == status, (name, form, r.status_code, r.text)
        assert r.headers["content-type"].startswith(PROBLEM)
        body = r.json()
        assert body["status"] == status and body["title"] and words.lower() in body["detail"].lower(), body
    missing = client.post(f"/api/v1/assets/{aid}/records", data={"fs": "1000"}, headers=h(keys["write"]))
    assert missing.status_code == 422 and "file" in missing.json()["detail"]
    nowhere = upload(client, keys["write"], 999, wav)
    assert nowhere.status_code == 404
    assert records_stored(client, keys["read"], aid) == 0
    assert blob_files(settings) == []


def _multipart(parts: list[tuple[str, str | None, bytes]], boundary: str = "gwtestboundary") -> tuple[bytes, dict]:
    body = b""
    for name, filename, data in parts:
        disp = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        body += f"--{boundary}\r\nContent-Disposition: {disp}\r\n\r\n".encode() + data + b"\r\n"
    return body + f"--{boundary}--\r\n".encode(), {"content-type": f"multipart/form-data; boundary={boundary}"}


def test_streamed_form_rejections_store_nothing(client, keys, asset, settings) -> None:
    aid, wav = asset["id"], synthetic_wav(0.0, 0)
    url = f"/api/v1/assets/{aid}/records"
    cases = [
        ([("file", "a.wav", wav), ("file", "b.wav", wav)], "more than one 'file'"),
        ([("file", "a.wav", wav), ("recorded_at", None, b"x" * 70_000)], "over 65536 bytes"),
        ([("file", "a.wav", wav), ("speed_rpm", None, b"\xff\xfe")], "not UTF-8"),
        ([("speed_rpm", None, b"1500")], "no 'file' field"),
    ]
    for parts, words in cases:
        body, headers = _multipart(parts)
        r = client.post(url, content=body, headers={**headers, **h(keys["write"])})
        assert r.status_code == 422 and r.headers["content-type"].startswith(PROBLEM), r.text
        assert words in r.json()["detail"], r.json()
    body, headers = _multipart([("file", "a.wav", wav)])
    truncated = client.post(url, content=body[: len(body) // 2], headers={**headers, **h(keys["write"])})
    assert truncated.status_code == 422 and "cut short" in truncated.json()["detail"]
    garbled = client.post(url, content=b"--gwtestboundary\r\nno headers at all" + b"\0" * 100, headers={**headers, **h(keys["write"])})
    assert garbled.status_code == 422 and "malformed" in garbled.json()["detail"], garbled.text
    as_json = client.post(url, json={"file": "abc"}, headers=h(keys["write"]))
    assert as_json.status_code == 422 and "multipart/form-data" in as_json.json()["detail"]
    assert records_stored(client, keys["read"], aid) == 0
    assert blob_files(settings) == []
    # the client's file name and the text fields arrive as sent
    body, headers = _multipart([("recorded_at", None, b"2026-05-01T12:00:00Z"), ("file", "run 7.wav", wav),
                                ("operating_hours", None, b"42.5")])
    ok = client.post(url, content=body, headers={**headers, **h(keys["write"])})
    assert ok.status_code == 201, ok.text
    rec = ok.json()
    assert rec["filename"] == "run 7.wav" and rec["operating_hours"] == 42.5
    assert rec["recorded_at"].startswith("2026-05-01T12:00:00")
    assert client.get(f"/api/v1/records/{rec['id']}/raw", headers=h(keys["read"])).content == wav


def test_too_large_is_413(settings, keys, asset) -> None:
    small = settings.model_copy(update={"max_upload_bytes": 10_000})
    with TestClient(create_app(small)) as c:
        r = upload(c, keys["write"], asset["id"], synthetic_wav(0.0, 0))
        assert r.status_code == 413 and r.headers["content-type"].startswith(PROBLEM)
        assert "10000-byte limit" in r.json()["detail"]
        assert records_stored(c, keys["read"], asset["id"]) == 0
        # a Content-Length far over the limit is refused before the body is read
        body, headers = _multipart([("file", "big.wav", b"\0" * 5_000_000)])
        early = c.post(f"/api/v1/assets/{asset['id']}/records", content=body, headers={**headers, **h(keys["write"])})
        assert early.status_code == 413 and "10000-byte limit" in early.json()["detail"]
    assert blob_files(small) == []


def test_baseline_recalibrates_the_asset(client, keys, asset) -> None:
    aid, w = asset["id"], keys["write"]
    worn = upload(client, w, aid, synthetic_wav(6.0, 3), recorded_at="2026-03-02T00:00:00Z").json()
    assert worn["analysis"]["wear"]["calibrated"] is False
    base = upload(client, w, aid, synthetic_wav(0.0, 0), recorded_at="2026-03-01T00:00:00Z").json()
    r = client.put(f"/api/v1/records/{base['id']}/baseline", json={"depth_um": 0}, headers=h(w))
    assert r.status_code == 200 and r.json()["reestimated"] == 2
    after = client.get(f"/api/v1/records/{worn['id']}", headers=h(keys["read"])).json()
    wear = after["analysis"]["wear"]
    assert wear["calibrated"] is True and abs(wear["depth_um"] - 6.0) < 1.2
    assert not any("not calibrated" in x for x in after["analysis"]["quality"]["warnings"])
    assert wear["ci95_um"][1] - wear["ci95_um"][0] < worn["analysis"]["wear"]["ci95_um"][1] - worn["analysis"]["wear"]["ci95_um"][0]
    listed = client.get(f"/api/v1/assets/{aid}/baselines", headers=h(keys["read"])).json()
    assert listed["count"] == 1 and listed["data"][0]["record_id"] == base["id"]
    conflict = client.put(f"/api/v1/records/{worn['id']}/baseline", json={"depth_um": 4}, headers=h(w))
    assert conflict.status_code == 422 and "one known wear state" in conflict.json()["detail"]
    assert client.put(f"/api/v1/records/{base['id']}/baseline", json={"depth_um": -1}, headers=h(w)).status_code == 422
    cleared = client.delete(f"/api/v1/assets/{aid}/baselines", headers=h(w))
    assert cleared.status_code == 200
    again = client.get(f"/api/v1/records/{worn['id']}", headers=h(keys["read"])).json()
    assert again["analysis"]["wear"]["calibrated"] is False


def test_a_given_torque_is_the_fits_prior_and_kept(client, keys, asset) -> None:
    """A record's torque_nm with torque_uncertainty_pct is a prior of the wear fit (source
    "given", an interval about as narrow as the prior), stored with the record and used again by a
    re-estimate; without them the torque is fitted."""
    aid, w = asset["id"], keys["write"]
    upload(client, w, aid, synthetic_wav(0.0, 0), baseline_depth_um=0)
    fitted = upload(client, w, aid, synthetic_wav(6.0, 4)).json()
    given = upload(client, w, aid, synthetic_wav(6.0, 5), torque_nm="491.7", torque_uncertainty_pct="2").json()
    assert given["torque_uncertainty_pct"] == 2.0
    op_f, op_g = fitted["analysis"]["wear"]["operating_point"], given["analysis"]["wear"]["operating_point"]
    assert op_f["source"] == "fitted" and op_g["source"] == "given"
    width = lambda op: op["torque_ci95_nm"][1] - op["torque_ci95_nm"][0]  # noqa: E731
    assert width(op_g) < 0.5 * width(op_f) and width(op_g) < 0.1 * 491.7, (op_f, op_g)
    assert client.delete(f"/api/v1/assets/{aid}/baselines", headers=h(w)).status_code == 200  # re-estimates all
    again = client.get(f"/api/v1/records/{given['id']}", headers=h(keys["read"])).json()["analysis"]["wear"]
    assert again["operating_point"]["source"] == "given" and width(again["operating_point"]) < 0.1 * 491.7


def test_records_queries_download_plot_delete(client, keys, asset) -> None:
    aid, w, rd = asset["id"], keys["write"], keys["read"]
    ids = []
    for i, depth in enumerate((0.0, 2.0, 4.0)):
        data = synthetic_wav(depth, 10 + i)
        r = upload(client, w, aid, data, f"r{i}.wav", recorded_at=f"2026-04-0{i + 1}T12:00:00+02:00",
                   baseline_depth_um=0 if i == 0 else "")
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    page = client.get(f"/api/v1/assets/{aid}/records", params={"limit": 2}, headers=h(rd)).json()
    assert page["count"] == 3 and [x["id"] for x in page["data"]] == ids[::-1][:2]
    asc = client.get(f"/api/v1/assets/{aid}/records", params={"order": "asc", "offset": 1}, headers=h(rd)).json()
    assert [x["id"] for x in asc["data"]] == ids[1:]
    ranged = client.get(f"/api/v1/assets/{aid}/records", headers=h(rd),
                        params={"from": "2026-04-02T00:00:00Z", "to": "2026-04-02T23:59:59Z"}).json()
    assert ranged["count"] == 1 and ranged["data"][0]["recorded_at"].startswith("2026-04-02T10:00:00")
    raw = client.get(f"/api/v1/records/{ids[1]}/raw", headers=h(rd))
    assert raw.status_code == 200 and raw.content == synthetic_wav(2.0, 11)
    plot = client.get(f"/api/v1/records/{ids[1]}/plot", headers=h(rd)).json()
    assert len(plot["tsa"]["amplitude"]) == len(plot["tsa"]["angle_rad"]) > 100
    orders = np.array(plot["order_spectrum"]["amplitude"])
    z = plot["teeth"]
    assert z == 59 and plot["order_spectrum"]["mesh_orders"][0] == z and orders[z] > 5 * np.median(orders[1:z])
    assert len(plot["spectrum"]["frequency_hz"]) == len(plot["spectrum"]["amplitude"]) <= 4096
    assert client.get("/api/v1/records/999", headers=h(rd)).status_code == 404
    assert client.delete(f"/api/v1/records/{ids[2]}", headers=h(w)).status_code == 403  # deleting needs admin
    assert client.delete(f"/api/v1/records/{ids[2]}", headers=h(keys["admin"])).status_code == 204
    assert records_stored(client, rd, aid) == 2
    points = client.get(f"/api/v1/assets/{aid}/trend", params={"bucket": "day"}, headers=h(rd)).json()["points"]
    assert len(points) == 2


def test_twin_curve_and_synthetic_record(client, keys, asset) -> None:
    rd = keys["read"]
    # building the (uncached) curve needs write; tests/security/test_access_curves.py has the rules
    curve = client.get(f"/api/v1/assets/{asset['id']}/twin/curve", headers=h(keys["write"])).json()
    amps = np.array(curve["amplitudes"])
    assert amps.shape == (64, len(curve["wear_depth_um"])) and curve["wear_depth_um"][0] == 0.0
    assert len(curve["alternatives"]["labels"]) == np.array(curve["alternatives"]["amplitudes"]).shape[0] == 6
    assert abs(curve["mesh_frequency_hz"] - curve["teeth"] * curve["speed_rpm"] / 60) < 1e-9
    r = client.post(f"/api/v1/assets/{asset['id']}/twin/synthetic", json={"depth_um": 4.0, "duration_s": 3, "fs": 12800},
                    headers=h(rd))
    assert r.status_code == 200 and r.headers["content-type"] == "audio/wav"
    assert abs(float(r.headers["x-gearwatch-wear-depth-um"]) - 4.0) < 1e-9
    fs, x = wavfile.read(io.BytesIO(r.content))
    assert fs == 12800 and x.shape == (3 * 12800, 2)
    bad = client.post(f"/api/v1/assets/{asset['id']}/twin/synthetic", json={"depth_um": 1, "hours": 2}, headers=h(rd))
    assert bad.status_code == 422 and "exactly one" in bad.json()["detail"]
    huge = client.post(f"/api/v1/assets/{asset['id']}/twin/synthetic", json={"depth_um": 1, "duration_s": 1e4},
                       headers=h(rd))
    assert huge.status_code == 422 and "duration_s" in huge.json()["detail"]
    # what the twin synthesises, the service reads back
    up = upload(client, keys["write"], asset["id"], r.content, "synthetic.wav")
    assert up.status_code == 201 and up.json()["analysis"]["mesh"]["found"]


def test_restart_keeps_everything(settings, keys) -> None:
    with TestClient(create_app(settings)) as c:
        a = c.post("/api/v1/assets", json={"name": "kept", "preset": PRESET}, headers=h(keys["write"])).json()
        rec = upload(c, keys["write"], a["id"], synthetic_wav(0.0, 0), baseline_depth_um=0).json()
        rep = c.post(f"/api/v1/assets/{a['id']}/reports", headers=h(keys["write"])).json()
        trend = c.get(f"/api/v1/assets/{a['id']}/trend", headers=h(keys["read"])).json()
    with TestClient(create_app(settings)) as c:
        assert [x["name"] for x in c.get("/api/v1/assets", headers=h(keys["read"])).json()["data"]] == ["kept"]
        again = c.get(f"/api/v1/records/{rec['id']}", headers=h(keys["read"])).json()
        assert again["analysis"] == rec["analysis"]
        assert c.get(f"/api/v1/records/{rec['id']}/raw", headers=h(keys["read"])).content == synthetic_wav(0.0, 0)
        assert c.get(f"/api/v1/assets/{a['id']}/trend", headers=h(keys["read"])).json() == trend
        assert c.get(f"/api/v1/reports/{rep['id']}", headers=h(keys["read"])).json()["id"] == rep["id"]
        assert c.get(f"/api/v1/assets/{a['id']}/baselines", headers=h(keys["read"])).json()["count"] == 1


def test_curve_cached_in_database_and_shared_near_the_operating_point(client, keys, asset, settings) -> None:
    from sqlalchemy import func, select

    from db.models import TwinCurveRow
    from service.records.documents import service_sessions
    from db.session import make_engine
    from service.analysis.twin_views import resolve

    nominal_rpm = resolve(PRESET).op.speed_rpm
    first = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0)).json()
    # 0.4 % off the nominal speed snaps to the nominal point of the 1 % grid: the same curve
    second = upload(client, keys["write"], asset["id"], synthetic_wav(2.0, 1), speed_rpm=nominal_rpm * 1.004).json()
    assert second["speed_rpm"] == pytest.approx(nominal_rpm * 1.004)
    assert first["analysis"]["curve"]["input_hash"] == second["analysis"]["curve"]["input_hash"]
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        assert s.scalar(select(func.count(TwinCurveRow.id))) == 1
    engine.dispose()

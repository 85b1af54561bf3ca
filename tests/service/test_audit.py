"""The audit trail: every state-changing route of the API and of the dashboard's forms,
enumerated from the application, leaves exactly one audit row naming its caller, its action, its
object and the object's fields before and after, in the transaction of the change; the trail pages
as the event log does, exports CSV, has its dashboard page, outlives the asset it names and is
trimmed by housekeeping past GEARWATCH_AUDIT_RETENTION_DAYS."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Any

from fastapi.routing import APIRoute, iter_route_contexts
from sqlalchemy import func, select

from db.models import Alarm, AlarmEvent, Asset, AuditEntry, InspectionChange
from service.access.keys import create_key
from tests.security.test_sessions_dashboard import sign_in
from tests.service.helpers import ORIGIN, PRESET, csrf, h, synthetic_wav, upload, variant

SAFE = {"GET", "HEAD", "OPTIONS"}
#: POST routes that change nothing (they compute an answer), so leave no row: checked below
NOT_CHANGING = {("POST", "/api/v1/assets/{asset_id}/twin/synthetic")}


@dataclass
class Step:
    """One call of a state-changing route and what its audit row must say."""

    method: str
    route: str
    call: Callable[[], Any]
    actor: str
    object_type: str
    #: a field of the object and its value after the change (None: it is gone, see ``before``)
    after: tuple[str, Any] | None = None
    before: tuple[str, Any] | None = None
    status: int | tuple[int, ...] = (200, 201, 202, 204, 303)


def _rows(sessions, after_id: int) -> list[AuditEntry]:
    with sessions() as s:
        return list(s.scalars(select(AuditEntry).where(AuditEntry.id > after_id).order_by(AuditEntry.id)))


def _last_id(sessions) -> int:
    with sessions() as s:
        return s.scalar(select(func.coalesce(func.max(AuditEntry.id), 0)))


def _routes(app) -> list[Any]:
    """Every route of the application (its included routers' too), with its full path."""
    return [r for r in iter_route_contexts(app.router.routes) if isinstance(r.original_route, APIRoute)]


def _changing_routes(app) -> set[tuple[str, str]]:
    return {(m, r.path) for r in _routes(app) for m in r.methods - SAFE}


def _plant_alarm(sessions, asset_id: int, rule: str) -> int:
    now = datetime.now(timezone.utc)
    with sessions() as s:
        a = Alarm(asset_id=asset_id, rule=rule, rule_path="", metric="wear_depth_um", level="alert", state="active",
                  value=9.0, raised_at=now)
        s.add(a)
        s.flush()
        s.add(AlarmEvent(alarm_id=a.id, asset_id=asset_id, kind="raised", key="raised", at=now, by=None,
                         level="alert", value=9.0))
        s.commit()
        return a.id


def test_every_state_changing_route_leaves_one_audit_row(client, keys, sessions, settings) -> None:
    wr, ad = h(keys["write"]), h(keys["admin"])
    ids: dict[str, Any] = {}
    later = (datetime.now(timezone.utc) + timedelta(days=2)).isoformat()

    def api(method: str, url: str, headers: dict, **kw) -> Callable[[], Any]:
        def call() -> Any:
            r = client.request(method, url.format(**ids), headers=headers, **kw)
            if r.status_code in (200, 201, 202) and r.content and r.headers.get("content-type", "").startswith(
                    "application/json"):
                return r.json()
            return r
        return call

    def remember(name: str, call: Callable[[], Any], field: str = "id") -> Callable[[], Any]:
        def wrapped() -> Any:
            out = call()
            ids[name] = out[field]
            return out
        return wrapped

    def form(url: str, data: dict, files: dict | None = None, page: str = "/") -> Callable[[], Any]:
        def call() -> Any:
            token = csrf(client.get(page.format(**ids)).text)
            r = client.post(url.format(**ids), data={"csrf_token": token, **data}, files=files, headers=ORIGIN,
                            follow_redirects=False)
            assert r.status_code == 303 and "error=" not in r.headers["location"], r.headers.get("location")
            return r
        return call

    def record(name: str, wav: bytes) -> Callable[[], Any]:
        def call() -> Any:
            r = upload(client, keys["write"], ids["asset"], wav, f"{name}.wav")
            assert r.status_code == 201, r.text
            ids[name] = r.json()["id"]
            return r
        return call

    def reports_ready() -> None:
        # an asset without records: its report draws no figure (seconds each on a loaded machine)
        r = client.post("/api/v1/assets", json={"name": "reported", "preset": PRESET}, headers=wr)
        ids["bare"] = r.json()["id"]

    def alarms() -> None:
        ids["alarm"] = _plant_alarm(sessions, ids["asset"], "wear-a")
        ids["alarm2"] = _plant_alarm(sessions, ids["asset"], "wear-b")

    def web_upload() -> Any:
        token = csrf(client.get(f"/assets/{ids['asset']}").text)
        r = client.post(f"/assets/{ids['asset']}/upload", data={"csrf_token": token},
                        files={"file": ("web.wav", variant(synthetic_wav(3.0, 7, duration_s=2.0), 5))},
                        headers=ORIGIN, follow_redirects=False)
        assert r.status_code == 303 and "error=" not in r.headers["location"], r.headers["location"]
        return r

    wav = synthetic_wav(3.0, 7, duration_s=2.0)
    steps = [
        Step("POST", "/api/v1/assets", remember("asset", api("POST", "/api/v1/assets", wr, json={
            "name": "audited", "preset": PRESET, "path": "site-a/line-1"})), "write-key", "asset", ("name", "audited")),
        Step("PATCH", "/api/v1/assets/{asset_id}", api("PATCH", "/api/v1/assets/{asset}", wr, json={"tags": ["north"]}),
             "write-key", "asset", ("tags", ["north"]), ("tags", [])),
        Step("POST", "/api/v1/assets/{asset_id}/twin/rebuild", api("POST", "/api/v1/assets/{asset}/twin/rebuild", ad),
             "admin-key", "asset"),
        Step("POST", "/api/v1/assets/{asset_id}/records", record("rec", wav), "write-key", "record",
             ("original_filename", "rec.wav")),
        Step("PATCH", "/api/v1/assets/{asset_id}/records/{record_id}",
             api("PATCH", "/api/v1/assets/{asset}/records/{rec}", wr, json={"operating_hours": 12.5}),
             "write-key", "record", ("operating_hours", 12.5)),
        Step("PUT", "/api/v1/records/{record_id}/baseline",
             api("PUT", "/api/v1/records/{rec}/baseline", wr, json={"depth_um": 0.0}), "write-key", "baseline",
             ("depth_um", 0.0)),
        Step("DELETE", "/api/v1/records/{record_id}/baseline", api("DELETE", "/api/v1/records/{rec}/baseline", wr),
             "write-key", "baseline", None, ("depth_um", 0.0)),
        Step("POST", "/assets/{asset_id}/upload", web_upload, "admin-key", "record",
             ("original_filename", "web.wav")),
        Step("POST", "/records/{record_id}/baseline", form("/records/{rec}/baseline", {"depth_um": "0", "confirm": "yes"},
                                                            page="/assets/{asset}"),
             "admin-key", "baseline", ("depth_um", 0.0)),
        Step("DELETE", "/api/v1/assets/{asset_id}/baselines", api("DELETE", "/api/v1/assets/{asset}/baselines", wr),
             "write-key", "baseline", None, ("depth_um", 0.0)),
        Step("DELETE", "/api/v1/records/{record_id}", api("DELETE", "/api/v1/records/{rec}", ad), "admin-key",
             "record", None, ("original_filename", "rec.wav")),
        Step("POST", "/api/v1/assets/{asset_id}/inspections", remember("insp", api(
            "POST", "/api/v1/assets/{asset}/inspections", ad, json={
                "inspected_at": "2026-11-01T08:00:00Z", "operating_hours": 100, "max_wear_depth_um": 2.0,
                "uncertainty_um": 0.5, "member": "driver", "method": "replica"})),
             "admin-key", "inspection", ("max_wear_depth_um", 2.0)),
        Step("PATCH", "/api/v1/assets/{asset_id}/inspections/{inspection_id}", api(
            "PATCH", "/api/v1/assets/{asset}/inspections/{insp}", ad, json={"note": "second look"}),
             "admin-key", "inspection", ("note", "second look"), ("note", None)),
        Step("DELETE", "/api/v1/assets/{asset_id}/inspections/{inspection_id}", api(
            "DELETE", "/api/v1/assets/{asset}/inspections/{insp}", ad), "admin-key", "inspection", None,
             ("note", "second look")),
        Step("POST", "/assets/{asset_id}/inspections", form("/assets/{asset}/inspections", {
            "inspected_at": "2026-11-02T08:00:00Z", "operating_hours": "150", "max_wear_depth_um": "2.5",
            "uncertainty_um": "0.5", "member": "driver", "method": "replica", "note": ""}, page="/assets/{asset}"),
             "admin-key", "inspection", ("max_wear_depth_um", 2.5)),
        Step("POST", "/assets/{asset_id}/settings", form("/assets/{asset}/settings", {
            "thresholds_um": "6, 12, 18", "wear_limit_um": "30", "path": "site-a/line-1"}, page="/assets/{asset}"),
             "admin-key", "asset", ("thresholds_um", [6.0, 12.0, 18.0])),
        Step("POST", "/api/v1/alarms/{alarm_id}/ack", api("POST", "/api/v1/alarms/{alarm}/ack", wr,
                                                           json={"comment": "seen"}),
             "write-key", "alarm", ("state", "acknowledged"), ("state", "active")),
        Step("POST", "/api/v1/alarms/{alarm_id}/shelve", api("POST", "/api/v1/alarms/{alarm}/shelve", wr,
                                                              json={"until": later}),
             "write-key", "alarm", ("state", "shelved"), ("state", "acknowledged")),
        Step("POST", "/alarms/{alarm_id}/ack", form("/alarms/{alarm2}/ack", {"comment": "web"}, page="/assets/{asset}"),
             "admin-key", "alarm", ("state", "acknowledged"), ("state", "active")),
        Step("POST", "/alarms/{alarm_id}/shelve", form("/alarms/{alarm2}/shelve", {"hours": "4"},
                                                       page="/assets/{asset}"),
             "admin-key", "alarm", ("state", "shelved"), ("state", "acknowledged")),
        Step("POST", "/api/v1/alarm-rules", remember("rule", api("POST", "/api/v1/alarm-rules", ad, json={
            "name": "deep", "path": "site-a/", "metric": "wear_depth_um", "comparison": ">", "alert": 80.0,
            "danger": 90.0})), "admin-key", "alarm_rule", ("alert", 80.0)),
        Step("PATCH", "/api/v1/alarm-rules/{rule_id}", api("PATCH", "/api/v1/alarm-rules/{rule}", ad,
                                                            json={"alert": 70.0}),
             "admin-key", "alarm_rule", ("alert", 70.0), ("alert", 80.0)),
        Step("DELETE", "/api/v1/alarm-rules/{rule_id}", api("DELETE", "/api/v1/alarm-rules/{rule}", ad), "admin-key",
             "alarm_rule", None, ("alert", 70.0)),
        Step("POST", "/api/v1/assets/{asset_id}/reports", api("POST", "/api/v1/assets/{bare}/reports", wr),
             "write-key", "report", ("asset_id", None)),
        Step("POST", "/assets/{asset_id}/reports", form("/assets/{bare}/reports", {}, page="/assets/{bare}"),
             "admin-key", "report", ("asset_id", None)),
        Step("POST", "/api/v1/fleet/reports", api("POST", "/api/v1/fleet/reports", wr), "write-key", "report",
             ("doc", ...)),  # the body lies in the object store, named by its digest
        Step("POST", "/api/v1/report-schedules", remember("sched", api("POST", "/api/v1/report-schedules", ad, json={
            "name": "weekly", "interval_s": 3600})), "admin-key", "report_schedule", ("name", "weekly")),
        Step("PATCH", "/api/v1/report-schedules/{schedule_id}", api("PATCH", "/api/v1/report-schedules/{sched}", ad,
                                                                     json={"enabled": False}),
             "admin-key", "report_schedule", ("enabled", False), ("enabled", True)),
        Step("DELETE", "/api/v1/report-schedules/{schedule_id}", api("DELETE", "/api/v1/report-schedules/{sched}", ad),
             "admin-key", "report_schedule", None, ("name", "weekly")),
        Step("POST", "/api/v1/subscriptions", remember("sub", api("POST", "/api/v1/subscriptions", ad, json={
            "path": "site-a/", "channel": "mqtt", "target": "plant/alarms"})), "admin-key", "subscription",
             ("target", "plant/alarms")),
        Step("DELETE", "/api/v1/subscriptions/{subscription_id}", api("DELETE", "/api/v1/subscriptions/{sub}", ad),
             "admin-key", "subscription", None, ("target", "plant/alarms")),
        Step("POST", "/api/v1/agents/{name}/heartbeat", api("POST", "/api/v1/agents/line-1/heartbeat", wr, json={
            "version": "1.0", "backlog": 3}), "write-key", "agent", ("backlog", 3)),
        Step("POST", "/api/v1/keys", api("POST", "/api/v1/keys", ad, json={"name": "temp", "scope": "read"}),
             "admin-key", "api_key", ("name", "temp")),
        Step("DELETE", "/api/v1/keys/{name}", api("DELETE", "/api/v1/keys/temp", ad), "admin-key", "api_key",
             ("revoked_at", ...), ("revoked_at", None)),
        Step("POST", "/api/v1/keys", remember("key2", api("POST", "/api/v1/keys", ad, json={
            "name": "temp2", "scope": "read"})), "admin-key", "api_key", ("name", "temp2")),
        Step("DELETE", "/api/v1/keys/id/{key_id}", api("DELETE", "/api/v1/keys/id/{key2}", ad), "admin-key",
             "api_key", ("revoked_at", ...), ("revoked_at", None)),
        Step("POST", "/assets/new", form("/assets/new", {"name": "from-form", "preset": PRESET},
                                         files={"gear_file": ("", b"")}),
             "admin-key", "asset", ("name", "from-form")),
        Step("DELETE", "/api/v1/assets/{asset_id}", api("DELETE", "/api/v1/assets/{asset}", ad), "admin-key", "asset",
             None, ("name", "audited")),
        Step("POST", "/logout", lambda: client.post("/logout", data={"csrf_token": csrf(client.get("/").text)},
                                                    headers=ORIGIN, follow_redirects=False),
             "admin-key", "web_session"),
        Step("POST", "/login", lambda: sign_in(client, keys["read"]), "read-key", "web_session"),
    ]
    by_route = {(s.method, s.route) for s in steps}
    missing = _changing_routes(client.app) - by_route - NOT_CHANGING
    assert not missing, f"state-changing routes without a step in this test (add one): {sorted(missing)}"

    sign_in(client, keys["admin"])
    for step in steps:
        if step.route == "/api/v1/alarms/{alarm_id}/ack":
            alarms()
        if step.route == "/api/v1/assets/{asset_id}/reports":
            reports_ready()
        start = _last_id(sessions)
        out = step.call()
        if hasattr(out, "status_code"):
            assert out.status_code in (step.status if isinstance(step.status, tuple) else (step.status,)), out.text
        rows = _rows(sessions, start)
        where = f"{step.method} {step.route}"
        assert len(rows) == 1, f"{where}: {len(rows)} audit rows {[(r.action, r.request) for r in rows]}"
        row = rows[0]
        route = next(r for r in _routes(client.app) if r.path == step.route and step.method in r.methods)
        assert row.action == (route.operation_id or route.name), where
        assert (row.actor_kind, row.actor_name) == ("key", step.actor), where
        assert row.object_type == step.object_type, f"{where}: {row.object_type} {row.changes}"
        assert row.client == "127.0.0.1" and row.request.startswith(step.method + " "), where
        if row.object_type in ("asset", "record", "alarm", "inspection", "baseline") and row.asset_id == ids["asset"]:
            assert row.path == "site-a/line-1", where  # where the object sits, for the per-site views
        if row.object_type in ("api_key", "web_session"):
            assert row.path is None and row.asset_id is None, where
        for side, want in (("after", step.after), ("before", step.before)):
            if want is None:
                continue
            got = getattr(row, side) or {}
            assert want[0] in got, f"{where}: {side} {got}"
            if want[1] is not ... and not (want[1] is None and side == "after"):
                assert got[want[0]] == want[1], f"{where}: {side} {got}"
        if step.after is None and step.before is not None:
            assert row.after == {}, where  # a deletion: nothing after
    # the POST that computes a record changes nothing, and says so by leaving no row
    start = _last_id(sessions)
    r = client.post("/api/v1/assets/1/twin/synthetic", json={"depth_um": 1.0, "duration_s": 0.5}, headers=wr)
    assert r.status_code == 404 and _rows(sessions, start) == []


def test_events_and_inspection_changes_point_to_their_audit_row(client, keys, asset, sessions) -> None:
    aid = asset["id"]
    alarm_id = _plant_alarm(sessions, aid, "wear")
    r = client.post(f"/api/v1/alarms/{alarm_id}/ack", json={"comment": "looked"}, headers=h(keys["write"]))
    assert r.status_code == 200, r.text
    r = client.post(f"/api/v1/assets/{aid}/inspections", headers=h(keys["admin"]), json={
        "inspected_at": "2026-11-01T08:00:00Z", "operating_hours": 100, "max_wear_depth_um": 2.0,
        "uncertainty_um": 0.5, "member": "driver", "method": "replica"})
    assert r.status_code == 201, r.text
    with sessions() as s:
        ack = s.scalar(select(AlarmEvent).where(AlarmEvent.alarm_id == alarm_id, AlarmEvent.kind == "acknowledged"))
        change = s.scalar(select(InspectionChange).where(InspectionChange.inspection_id == r.json()["id"]))
        ack_row, change_row = s.get(AuditEntry, ack.audit_id), s.get(AuditEntry, change.audit_id)
        raised = s.scalar(select(AlarmEvent).where(AlarmEvent.alarm_id == alarm_id, AlarmEvent.kind == "raised"))
    assert ack_row.actor_name == ack.by == "write-key" and ack_row.action == "acknowledgeAlarm"
    assert change_row.actor_name == change.by == "admin-key" and change_row.object_id == str(r.json()["id"])
    assert raised.audit_id is None  # the system raised it
    events = client.get("/api/v1/events", params={"alarm_id": alarm_id}, headers=h(keys["read"])).json()["data"]
    assert [(e["kind"], e["by"], e["audit_id"]) for e in events] == [("raised", None, None),
                                                                       ("acknowledged", "write-key", ack.audit_id)]
    history = client.get(f"/api/v1/assets/{aid}/inspections/history", headers=h(keys["read"])).json()["data"]
    assert [(c["action"], c["by"], c["audit_id"]) for c in history] == [("create", "admin-key", change.audit_id)]


def test_a_refused_change_leaves_no_row(client, keys, asset, sessions) -> None:
    start = _last_id(sessions)
    # refused before anything is written: unknown alarm, read key, duplicate name (rolled back)
    assert client.post("/api/v1/alarms/999/ack", json={}, headers=h(keys["write"])).status_code == 404
    assert client.patch(f"/api/v1/assets/{asset['id']}", json={"tags": ["x"]},
                        headers=h(keys["read"])).status_code == 403
    r = client.post("/api/v1/keys", json={"name": "write-key", "scope": "read"}, headers=h(keys["admin"]))
    assert r.status_code == 409
    assert _rows(sessions, start) == []


def test_a_rolled_back_transaction_takes_its_changes_out_of_the_row(sessions) -> None:
    """A request whose first transaction rolls back after its flush wrote the row, then commits
    another change: one row, of the committed change only."""
    from db.models import ApiKey
    from service.access.gate import PRINCIPAL
    from service.access.principal import Principal
    from service.audit import trail

    trail.install(sessions)
    scope = {"type": "http", "method": "POST", "path": "/api/v1/keys", "client": ("10.0.0.7", 4000),
             "state": {PRINCIPAL: Principal.key("ops", "admin")}}
    with trail.recording(scope) as rec:
        with sessions() as s:
            s.add(ApiKey(name="dropped", key_hash="a" * 64, scope="read"))
            s.flush()
            assert s.scalar(select(func.count()).select_from(AuditEntry)) == 1  # written with the change
            s.rollback()
        with sessions() as s:  # closed without a commit: as a rollback
            s.add(ApiKey(name="unsaved", key_hash="c" * 64, scope="read"))
            s.flush()
        with sessions() as s:
            s.add(ApiKey(name="kept", key_hash="b" * 64, scope="read"))
            s.commit()
    with sessions() as s:
        rows = list(s.scalars(select(AuditEntry)))
    assert len(rows) == 1 and rows[0].after["name"] == "kept" and rows[0].changes == []
    assert rec.entry_id == rows[0].id and [c.after["name"] for c in rec.changes.values()] == ["kept"]
    assert (rows[0].actor_name, rows[0].client, rows[0].object_type) == ("ops", "10.0.0.7", "api_key")
    assert "key_hash" not in rows[0].after  # secrets stay out


def _page_all(client, key, **params) -> list[dict]:
    out, cursor = [], None
    while True:
        page = client.get("/api/v1/audit", params={**params, "limit": 2, **({"cursor": cursor} if cursor else {})},
                          headers=h(key))
        assert page.status_code == 200, page.text
        body = page.json()
        out += body["data"]
        cursor = body["next_cursor"]
        if not body["has_more"]:
            return out


def test_audit_api_filters_pages_exports_and_outlives_the_asset(client, keys, settings, sessions) -> None:
    ad, wr = h(keys["admin"]), h(keys["write"])
    made = [client.post("/api/v1/assets", json={"name": f"gb-{i}", "preset": PRESET, "path": f"site-{i}/l1"},
                        headers=wr).json() for i in range(3)]
    assert client.patch(f"/api/v1/assets/{made[0]['id']}", json={"wear_limit_um": 25.0}, headers=ad).status_code == 200
    assert client.delete(f"/api/v1/assets/{made[0]['id']}", headers=ad).status_code == 204
    everything = _page_all(client, keys["admin"])
    assert [(r["action"], r["object"]["id"]) for r in everything] == [
        ("createAsset", str(a["id"])) for a in made] + [("updateAsset", str(made[0]["id"])),
                                                         ("deleteAsset", str(made[0]["id"]))]
    first = everything[0]
    assert set(first) >= {"at", "actor", "action", "object", "before", "after"}
    assert first["actor"] == {"kind": "key", "name": "write-key"} and first["object"]["type"] == "asset"
    assert everything[3]["before"]["wear_limit_um"] != 25.0 and everything[3]["after"] == {"wear_limit_um": 25.0}
    # kept after the asset went, findable by its object
    of_first = _page_all(client, keys["admin"], object_type="asset", object_id=str(made[0]["id"]))
    assert [r["action"] for r in of_first] == ["createAsset", "updateAsset", "deleteAsset"]
    assert [r["action"] for r in _page_all(client, keys["admin"], actor="admin-key")] == ["updateAsset", "deleteAsset"]
    assert len(_page_all(client, keys["admin"], action="createAsset")) == 3
    # by the subtree the object sat in, the deleted asset's too
    assert [r["action"] for r in _page_all(client, keys["admin"], path="site-0/")] == [
        "createAsset", "updateAsset", "deleteAsset"]
    assert [r["path"] for r in _page_all(client, keys["admin"], path="site-1")] == ["site-1/l1"]
    newest = client.get("/api/v1/audit", params={"order": "desc", "limit": 1}, headers=ad).json()
    assert newest["data"][0]["action"] == "deleteAsset" and newest["has_more"]
    older = client.get("/api/v1/audit", params={"order": "desc", "limit": 10, "cursor": newest["next_cursor"]},
                       headers=ad).json()
    assert [r["id"] for r in older["data"]] == [r["id"] for r in everything[-2::-1]]
    at = datetime.fromisoformat(everything[3]["at"])
    window = _page_all(client, keys["admin"], **{"from": at.isoformat(), "to": (at + timedelta(hours=1)).isoformat()})
    assert [r["id"] for r in window] == [r["id"] for r in everything[3:]]
    # bad input: 422 naming it; below admin: 403
    assert client.get("/api/v1/audit", params={"cursor": "x"}, headers=ad).status_code == 422
    r = client.get("/api/v1/audit", params={"from": "yesterday"}, headers=ad)
    assert r.status_code == 422 and "yesterday" in r.text
    assert client.get("/api/v1/audit", headers=wr).status_code == 403
    assert client.get("/api/v1/audit.csv", headers=wr).status_code == 403
    # CSV: the same rows, before and after as JSON
    r = client.get("/api/v1/audit.csv", params={"object_id": str(made[0]["id"]), "object_type": "asset"}, headers=ad)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    table = list(csv.DictReader(io.StringIO(r.text)))
    assert [t["action"] for t in table] == ["createAsset", "updateAsset", "deleteAsset"]
    assert '"wear_limit_um": 25.0' in table[1]["after"] and table[2]["actor_name"] == "admin-key"
    # the dashboard page, for admins
    sign_in(client, keys["admin"])
    page = client.get("/audit", params={"action": "deleteAsset"})
    assert page.status_code == 200 and "deleteAsset" in page.text and "createAsset" not in page.text
    table = list(csv.DictReader(io.StringIO(client.get("/audit.csv", params={"object_type": "asset"}).text)))
    assert [t["action"] for t in table] == ["deleteAsset", "updateAsset"] + ["createAsset"] * 3
    sign_in(client, keys["write"])
    assert client.get("/audit").status_code == 403


def test_housekeeping_trims_the_trail_past_its_retention(client, keys, settings, sessions) -> None:
    from service.jobs.housekeeping import housekeep

    wr = h(keys["write"])
    for i in range(2):
        assert client.post("/api/v1/assets", json={"name": f"r-{i}", "preset": PRESET}, headers=wr).status_code == 201
    with sessions() as s:
        old = s.scalars(select(AuditEntry).order_by(AuditEntry.id)).first()
        old.at = datetime.now(timezone.utc) - timedelta(days=40)
        s.commit()
    blobs = client.app.state.monitor.blobs
    assert housekeep(blobs, sessions, 3600, audit_retention_days=None).audit_expired == 0
    done = housekeep(blobs, sessions, 3600, audit_retention_days=30)
    assert done.audit_expired == 1
    with sessions() as s:
        assert [e.object_id for e in s.scalars(select(AuditEntry))] == [str(s.scalar(
            select(Asset.id).where(Asset.name == "r-1")))]


def test_changes_outside_a_request_leave_no_row(sessions) -> None:
    """The CLI's key creation runs on the host, not through a request: no caller to name, no row
    (the same sessions write one inside a request)."""
    from service.access.gate import PRINCIPAL
    from service.access.principal import Principal
    from service.audit import trail

    trail.install(sessions)
    with sessions() as s:
        create_key(s, "from-cli", "read")
        assert s.scalar(select(func.count()).select_from(AuditEntry)) == 0
    with trail.recording({"type": "http", "method": "POST", "path": "/api/v1/keys",
                          "state": {PRINCIPAL: Principal.key("ops", "admin")}}):
        with sessions() as s:
            create_key(s, "from-api", "read")
    with sessions() as s:
        assert [e.after["name"] for e in s.scalars(select(AuditEntry))] == ["from-api"]

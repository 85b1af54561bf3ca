"""Managing assets from the dashboard: create an asset from a preset or an uploaded gear
file, change its settings, mark a record as a baseline; each through the page's form with its CSRF
token, each refused without it (403, nothing changed) and for a key without the write scope."""

from __future__ import annotations

from tests.security.test_sessions_dashboard import sign_in
from tests.service.helpers import ORIGIN, csrf, h, synthetic_wav, upload

GEAR_TOML = b"""name = "from the browser"
[operating_point]
speed_rpm = 1500
torque_nm = 100
[[stages]]
normal_module_mm = 3
helix_angle_deg = 15
face_width_mm = 30
[stages.driver]
teeth = 23
[[stages.driver.bearings]]
balls = 9
ball_diameter_mm = 7.94
pitch_diameter_mm = 39.04
[stages.driven]
teeth = 67
"""


def _assets(client, keys) -> dict[str, dict]:
    return {a["name"]: a for a in client.get("/api/v1/assets", headers=h(keys["read"])).json()["data"]}


def test_create_an_asset_from_a_preset_or_a_gear_file(client, keys) -> None:
    sign_in(client, keys["write"])
    token = csrf(client.get("/").text)
    r = client.post("/assets/new", data={"csrf_token": token, "name": "wt-07", "preset": "paper-gb2-stage1",
                                         "path": "farm/wt-07"}, files={"gear_file": ("", b"")}, headers=ORIGIN,
                    follow_redirects=False)
    assert r.status_code == 303 and "created" in r.headers["location"], r.text
    made = _assets(client, keys)["wt-07"]
    assert made["preset"] == "paper-gb2-stage1" and made["path"] == "farm/wt-07"
    assert r.headers["location"].startswith(f"/assets/{made['id']}?message=")
    r = client.post("/assets/new", data={"csrf_token": token, "name": "lab", "preset": ""},
                    files={"gear_file": ("lab.toml", GEAR_TOML)}, headers=ORIGIN, follow_redirects=False)
    assert r.status_code == 303 and "created" in r.headers["location"]
    gearbox = _assets(client, keys)["lab"]["gearbox"]
    assert gearbox["stages"][0]["driver"]["bearings"][0]["balls"] == 9
    # a bad gear file comes back to the form naming the field; nothing made
    bad = GEAR_TOML.replace(b"balls = 9", b"balls = 1")
    r = client.post("/assets/new", data={"csrf_token": token, "name": "bad"}, files={"gear_file": ("b.toml", bad)},
                    headers=ORIGIN)
    assert r.status_code == 200 and "Asset not created" in r.text and "stages[1].driver.bearings[1].balls" in r.text
    # no token: refused before the route; a read key: told so
    r = client.post("/assets/new", data={"name": "forged", "preset": "paper-gb2-stage1"}, headers=ORIGIN)
    assert r.status_code == 403
    sign_in(client, keys["read"])
    token = csrf(client.get("/").text)
    r = client.post("/assets/new", data={"csrf_token": token, "name": "read-only", "preset": "paper-gb2-stage1"},
                    files={"gear_file": ("", b"")}, headers=ORIGIN)
    assert "Asset not created" in r.text and "write" in r.text
    assert {"bad", "forged", "read-only"}.isdisjoint(_assets(client, keys))


def test_edit_the_settings_and_the_page_says_which_zones(client, keys, asset) -> None:
    page = f"/assets/{asset['id']}"
    sign_in(client, keys["write"])
    html = client.get(page).text
    assert "ISO 20816-3, group 2 (15-300 kW), rigid foundation: A/B 1.4, B/C 2.8, C/D 4.5 mm/s" in html
    form = {"csrf_token": csrf(html), "thresholds_um": "4, 8, 16", "wear_limit_um": "18", "path": "site/hall/gb",
            "unit": "g", "iso20816_boundaries_mm_s": "2.3, 4.5, 7.1"}
    r = client.post(f"{page}/settings", data=form, headers=ORIGIN)
    assert r.status_code == 200 and "settings saved" in r.text
    got = client.get(f"/api/v1/assets/{asset['id']}", headers=h(keys["read"])).json()
    assert got["thresholds_um"] == [4.0, 8.0, 16.0] and got["wear_limit_um"] == 18.0 and got["path"] == "site/hall/gb"
    assert got["sensor"]["unit"] == "g" and got["sensor"]["iso20816_boundaries_mm_s"] == [2.3, 4.5, 7.1]
    assert "this asset&#39;s own boundaries: A/B 2.3, B/C 4.5, C/D 7.1 mm/s" in r.text
    # a bad value comes back naming the field; nothing changed
    r = client.post(f"{page}/settings", data={**form, "iso20816_boundaries_mm_s": "5, 4, 3", "wear_limit_um": "30"},
                    headers=ORIGIN)
    assert "Settings not saved" in r.text and "iso20816_boundaries_mm_s" in r.text
    assert client.get(f"/api/v1/assets/{asset['id']}", headers=h(keys["read"])).json()["wear_limit_um"] == 18.0
    r = client.post(f"{page}/settings", data={k: v for k, v in form.items() if k != "csrf_token"}, headers=ORIGIN)
    assert r.status_code == 403


def test_mark_a_record_as_baseline(client, keys, asset) -> None:
    first = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0)).json()
    assert client.get(f"/api/v1/assets/{asset['id']}/baselines", headers=h(keys["read"])).json()["count"] == 0
    sign_in(client, keys["write"])
    page = client.get(f"/assets/{asset['id']}").text
    assert f'action="/records/{first["id"]}/baseline"' in page
    r = client.post(f"/records/{first['id']}/baseline", data={"depth_um": "0"}, headers=ORIGIN)
    assert r.status_code == 403  # no token
    r = client.post(f"/records/{first['id']}/baseline", data={"csrf_token": csrf(page), "depth_um": "0",
                                                             "confirm": "yes"}, headers=ORIGIN)
    assert r.status_code == 200 and f"record {first['id']} is a baseline at 0 µm" in r.text
    listed = client.get(f"/api/v1/assets/{asset['id']}/baselines", headers=h(keys["read"])).json()
    assert listed["count"] == 1 and listed["data"][0]["record_id"] == first["id"]
    assert "baseline at 0 µm" in r.text

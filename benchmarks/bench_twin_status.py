"""Built or refused in seconds, and uploads that never wait for a curve (the service's side of the
twin's reach): the feasibility check's cost at asset creation (geometry and lubrication in the
request, the corner dynamics in a spawned process, then from its disk cache), the time to a 422 for
an upload without ``fs`` and to a stored ``curve_building`` record while the asset's curve builds,
and the time until ``twin.status`` is ``ready``. Gearboxes: the paper's (the baseline, its curve
cached) and a laboratory rig (spur 32/80, m 1.5 mm, b 12 mm, 1800 rpm) at 2.5, 5 and 50 N m,
whose curves are built for real in the background (under ``GEARWATCH_CURVE_BUILD_TIMEOUT_S``).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_twin_status.py [--timeout-s 300]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_section  # noqa: E402

RIG = {"stages": [{"driver": {"teeth": 32}, "driven": {"teeth": 80}, "normal_module_mm": 1.5, "helix_angle_deg": 0,
                   "face_width_mm": 12},
                  {"driver": {"teeth": 48}, "driven": {"teeth": 64}, "normal_module_mm": 1.5, "helix_angle_deg": 0,
                   "face_width_mm": 12}],
       "operating_point": {"speed_rpm": 1800, "torque_nm": 5}}
NO_FS = b"1.0\n2.0\n3.0\n" * 100


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--timeout-s", type=float, default=300.0, help="GEARWATCH_CURVE_BUILD_TIMEOUT_S of the run")
    ap.add_argument("--wait-s", type=float, default=900.0, help="how long to wait for each twin.status to settle")
    args = ap.parse_args()

    from fastapi.testclient import TestClient

    from db.migrate import upgrade
    from db.session import make_engine, session_factory
    from service.access.keys import create_key
    from service.app import create_app
    from service.settings import Settings
    from tests.service.helpers import synthetic_wav

    tmp = Path(tempfile.mkdtemp(prefix="bench-twin-"))
    # the tests' shared cache: the paper's curve is there (ready at once), the rig's are built here
    from tests.conftest import _curve_cache_dir

    cache = _curve_cache_dir()
    settings = Settings(data_dir=tmp / "data", cache_dir=cache, database_url=f"sqlite:///{tmp / 'g.db'}",
                        analysis_workers=0, allowed_hosts=["testserver"], curve_build_timeout_s=args.timeout_s)
    upgrade(settings.database)
    with session_factory(make_engine(settings.database))() as s:
        key = create_key(s, "bench", "admin")
    head = {"X-API-Key": key}
    rows = []
    wav = synthetic_wav(5.0, seed=11)
    with TestClient(create_app(settings)) as c:
        cases = [("paper-gb2-stage1 (baseline)", {"preset": "paper-gb2-stage1"})]
        for torque in (2.5, 5.0, 50.0):
            box = {**RIG, "operating_point": {"speed_rpm": 1800, "torque_nm": torque}}
            cases.append((f"rig 32/80 m1.5 b12, 1800 rpm, {torque:g} N m", {"gearbox": box}))
        for i, (label, spec) in enumerate(cases):
            t0 = time.perf_counter()
            r = c.post("/api/v1/assets", json={"name": f"a{i}", **spec}, headers=head)
            create_s = time.perf_counter() - t0
            if r.status_code != 201:
                rows.append(f"| {label} | {r.status_code} in {create_s:.2f} s: {r.json()['detail'][:160]} | | | | |")
                continue
            asset = r.json()
            t0 = time.perf_counter()
            again = c.post("/api/v1/assets", json={"name": f"a{i}-again", **spec}, headers=head)
            cached_s = time.perf_counter() - t0
            assert again.status_code == 201, again.text
            t0 = time.perf_counter()
            nofs = c.post(f"/api/v1/assets/{asset['id']}/records", files={"file": ("nofs.csv", NO_FS)}, headers=head)
            nofs_s = time.perf_counter() - t0
            status_then = c.get(f"/api/v1/assets/{asset['id']}", headers=head).json()["twin"]["status"]
            t0 = time.perf_counter()
            up = c.post(f"/api/v1/assets/{asset['id']}/records", files={"file": ("r.wav", wav)}, headers=head)
            up_s = time.perf_counter() - t0
            code = up.json()["analysis"]["wear"]["reason_code"] if up.status_code == 201 else up.status_code
            t_created = time.monotonic()
            twin = asset["twin"]
            while twin["status"] == "building" and time.monotonic() - t_created < args.wait_s:
                time.sleep(1.0)
                twin = c.get(f"/api/v1/assets/{asset['id']}", headers=head).json()["twin"]
            settled = time.monotonic() - t_created + up_s + nofs_s
            rows.append(f"| {label} | 201 in {create_s:.2f} s (again {cached_s:.3f} s) | {nofs.status_code} in "
                        f"{nofs_s * 1e3:.0f} ms (twin {status_then}) | {up.status_code} in {up_s:.2f} s, "
                        f"`{code}` | {twin['status']} after {settled:.0f} s | {(twin['reason'] or '')[:120]} |")
            print(rows[-1], flush=True)
            _write(args, rows, "(run in progress)")
        bad = {"stages": [{"driver": {"teeth": 12, "profile_shift": 0.0}, "driven": {"teeth": 40},
                           "normal_module_mm": 2.0, "helix_angle_deg": 0, "face_width_mm": 20}],
               "operating_point": {"speed_rpm": 1500, "torque_nm": 20}}
        t0 = time.perf_counter()
        r = c.post("/api/v1/assets", json={"name": "undercut", "gearbox": bad}, headers=head)
        refused = f"{r.status_code} in {(time.perf_counter() - t0) * 1e3:.0f} ms: {r.json()['detail'][:200]}"
    print(_write(args, rows, refused))


def _write(args: argparse.Namespace, rows: list[str], refused: str) -> str:
    body = f"""Command: `PYTHONPATH=. .venv/bin/python benchmarks/bench_twin_status.py --timeout-s {args.timeout_s:g}`
(the service in-process over SQLite, analyses in the request's thread, curve builds in their spawned process,
the curves and corner solves cached in the tests' `build/test-cache`: the paper's curve is there, the rig's are
built in the run; "again": a second asset of the same gearbox, its corner solves from the cache).

| gearbox | POST /assets (the same again: cached check) | upload without fs | first upload | twin.status | reason |
|---|---|---|---|---|---|
{chr(10).join(rows)}

A gearbox the twin cannot model (12 unshifted teeth at 20 deg): {refused}.

`None` as the first upload's code: a depth was estimated (no reason code). A 422 at creation quotes the check
that refused the gearbox (for the rig at a light load: the build's cost estimate, `twin.feasibility.estimate_build`,
over the 60 s CPU bound). Measured on 2 cores shared with other jobs: the times are this machine's under load.
"""
    write_section("Service: twin feasibility at creation, uploads while the curve builds (bench_twin_status.py)", body)
    return body


if __name__ == "__main__":
    main()

"""The API's answers for uploads one record-hour apart on one code tree (run by ``bench_scale.py
--storage-answers`` once with the previous storage layout's checkout and once with this one, the
tree's packages first on the path): the same analyses (``bench_scale`` makes them once, in this
tree, and hands them over as a pickle of plain values) go through the tree's own upload path
(``Monitor.upload``, the analysis step replaced, each upload's numbers scaled a little as
``benchmarks/_storage.py`` does), then every ``GET /api/v1/...`` route of the tree's app that
takes no more than the asset's and a record's id is asked for the asset and for a sample of its
records. Imports only what both layouts have. Prints the answers as JSON: request -> (status,
body).

    PYTHONPATH=<tree> python benchmarks/_storage_answers.py SEEDS.pickle UPLOADS SAMPLE
"""

from __future__ import annotations

import io
import json
import pickle
import sys
import tempfile
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np

#: path parameters the sampled routes may have (a route with any other is not asked)
IDS = {"asset_id", "record_id"}
#: routes not asked: the first prognosis request starts the build of the gearbox's wear-rate table
#: (minutes of a core) and answers 202 until it is done
NOT_ASKED = {"/api/v1/assets/{asset_id}/prognosis"}


def scaled(obj: Any, f: float) -> Any:
    """Every float of a JSON value times ``f`` (ints, flags, text and depth grids kept)."""
    if isinstance(obj, float):
        return obj * f
    if isinstance(obj, list):
        return [scaled(v, f) for v in obj]
    if isinstance(obj, dict):  # a depth grid stays the analysis's grid
        return {k: v if k == "depth_um" and isinstance(v, list) else scaled(v, f) for k, v in obj.items()}
    return obj


def scaled_views(data: bytes, f: float) -> bytes:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: (z[k] * f).astype(z[k].dtype) if z[k].dtype.kind == "f" else z[k] for k in z.files}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _routes(app: Any) -> list[str]:
    """The app's ``GET /api/v1`` paths (from its OpenAPI document) whose only path parameters are
    ids of :data:`IDS` and whose query parameters all have defaults."""
    out = []
    for path, ops in app.openapi()["paths"].items():
        params = (ops.get("get") or {}).get("parameters") if path.startswith("/api/v1/") else None
        if params is None and not (path.startswith("/api/v1/") and "get" in ops):
            continue
        params = params or []
        if any(p["in"] == "path" and p["name"] not in IDS for p in params):
            continue
        if any(p["in"] == "query" and p.get("required") for p in params) or path in NOT_ASKED:
            continue
        out.append(path)
    return sorted(out)


def answers(seeds: list[dict[str, Any]], n: int, sample: int) -> dict[str, Any]:
    from fastapi.testclient import TestClient

    from db.migrate import upgrade
    from service.access.keys import create_key
    from service.app import create_app
    from service.curves.keys import asset_context
    from service.fleet import assets as asset_logic
    from service.monitor import Monitor
    from service.records.analyse import AnalysisDone
    from service.records.meta import UploadMeta
    from service.settings import Settings
    from tests.conftest import _curve_cache_dir

    from _storage_sessions import sessions_of

    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-answers-"))
    # a curve built on a loaded machine may take longer than the default timeout: an analysis
    # without its curve answers differently, whatever the layout
    settings = Settings(data_dir=tmp, cache_dir=_curve_cache_dir(), analysis_workers=0, curve_build_timeout_s=3600.0)
    upgrade(settings.database)
    sessions = sessions_of(settings)
    with sessions() as s:
        asset = asset_logic.create_asset(s, name="answers", preset="paper-gb2-stage1")
        asset_id = asset.id
        key = create_key(s, "answers", "admin")
    monitor = Monitor(settings, sessions)
    monitor.curve(asset_context(asset))  # the twin curve stored before the first upload, on both layouts
    counter = {"i": 0}

    def fake(_job: Any) -> Any:
        i = counter["i"]
        counter["i"] += 1
        base = seeds[i % len(seeds)]
        f = 1.0 + 1e-4 * (i + 1)
        return AnalysisDone(**{**base, "payload": scaled(base["payload"], f), "measured": scaled(base["measured"], f),
                               "views": scaled_views(base["views"], f)})

    monitor.intake.run_analysis = fake
    t0 = datetime(2026, 3, 1, tzinfo=timezone.utc)
    ids = []
    for i in range(n):
        got = monitor.upload(asset_id, b"RIFF" + i.to_bytes(8, "little"), UploadMeta(
            recorded_at=t0 + timedelta(hours=i), operating_hours=float(i), baseline_depth_um=0.0 if i == 0 else None))
        ids.append(got.record.id)
    monitor.close()
    picked = sorted({ids[round(k * (n - 1) / max(1, sample - 1))] for k in range(sample)})
    out: dict[str, Any] = {}
    app = create_app(settings)
    # a Host the service answers (``testserver``, the test client's own, is refused with a 400)
    with TestClient(app, base_url="http://localhost", client=("127.0.0.1", 50000)) as c:
        for path in _routes(app):
            for record_id in (picked if "{record_id}" in path else [None]):
                url = path.replace("{asset_id}", str(asset_id)).replace("{record_id}", str(record_id))
                r = c.get(url, headers={"X-API-Key": key})
                try:
                    body: Any = r.json()
                except ValueError:  # a file (a CSV, a WAV): its bytes' length and start
                    body = {"content_type": r.headers.get("content-type"), "bytes": len(r.content),
                            "start": r.content[:64].decode("latin-1")}
                out[f"GET {path} record {'' if record_id is None else ids.index(record_id)}"] = [r.status_code, body]
    return {"answers": out, "tmp": str(tmp)}


if __name__ == "__main__":
    with open(sys.argv[1], "rb") as fh:
        seeded = pickle.load(fh)
    print(json.dumps(answers(seeded, int(sys.argv[2]), int(sys.argv[3]))))

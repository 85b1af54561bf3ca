"""A report's rendered body in the blob store: written with its row, answered as it was rendered,
kept by housekeeping (and by the analysis documents' retention) while its report names it, removed
once no report does (a report whose transaction rolled back)."""

from __future__ import annotations

import time
from datetime import datetime, timezone

from db.models import Report
from service.ingest.blobs import REPORTS, open_blob_store
from service.jobs.housekeeping import housekeep
from service.reports.figures import without_inline_style
from tests.service.helpers import h


def test_report_body_lives_in_the_blob_store_until_no_report_names_it(client, keys, asset, settings, sessions) -> None:
    r = client.post(f"/api/v1/assets/{asset['id']}/reports", json={"from": "2026-06-01T00:00:00Z",
                                                                   "to": "2026-06-03T00:00:00Z"}, headers=h(keys["write"]))
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    html = client.get(f"/api/v1/reports/{rid}", headers={**h(keys["read"]), "Accept": "text/html"})
    assert html.status_code == 200 and "gb2" in html.text
    with sessions() as s:
        report = s.get(Report, rid)
        doc, stored = report.doc, report.html
    assert html.text == without_inline_style(stored)
    blobs = open_blob_store(settings)
    assert doc is not None and blobs.exists(blobs.relpath(doc, REPORTS))
    now = datetime.now(timezone.utc)
    with sessions() as s:  # a report whose transaction rolls back leaves its body unreferenced
        orphan = Report(asset_id=asset["id"], period_start=now, period_end=now, summary={},
                        html="<p>rolled back</p>", pdf=b"%PDF-1.4 rolled back")
        s.add(orphan)
        s.flush()
        orphan_doc = orphan.doc
        s.rollback()
    assert orphan_doc not in (None, doc) and blobs.exists(blobs.relpath(orphan_doc, REPORTS))
    done = housekeep(blobs, sessions, settings.housekeeping_grace_s, now=time.time() + 7200, doc_retention_days=0.001)
    assert done.documents_removed == 1
    assert not blobs.exists(blobs.relpath(orphan_doc, REPORTS)) and blobs.exists(blobs.relpath(doc, REPORTS))
    again = client.get(f"/api/v1/reports/{rid}", headers={**h(keys["read"]), "Accept": "text/html"})
    assert again.text == html.text

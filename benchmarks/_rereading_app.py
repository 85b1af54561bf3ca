"""The baseline of bench_service.py's asset-page benchmark: the service as it was before analyses
stored their view data, every asset page (and report) reading the latest record's raw file again
and measuring it for its plot. The same app otherwise."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from sqlalchemy.orm import Session

from db.models import Asset, Record
from dsp.analysis import measure
from service.analysis import views
from service.app import create_app as create_service_app
from service.ingest.readers import read_bytes
from service.analysis.pipeline import analysis_options
from service.curves.keys import asset_context
from service.monitor import Monitor
from service.records.meta import meta_of
from service.settings import Settings


def plot_from_raw_file(s: Session, record: Record) -> dict[str, Any]:
    settings = Settings()
    monitor = Monitor(settings, None)  # for its blob store and reading options only
    asset = s.get(Asset, record.asset_id)
    meta = meta_of(record)
    rec = read_bytes(b"".join(monitor.blobs.chunks(record.blob)), meta.filename, monitor.read_options(asset, meta))
    ctx = asset_context(asset, record.speed_rpm)
    m = measure(rec, analysis_options(ctx, asset, meta.pulses_per_rev))
    return views.plot_from_bytes(record.id, views.view_bytes(m, ctx.pair.driver.teeth))


def create_app() -> FastAPI:
    views.plot_of = plot_from_raw_file
    return create_service_app()

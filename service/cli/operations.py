"""``gearwatch demo``, ``serve``, ``scheduler``, ``worker``, ``housekeeping`` and ``reanalyze``:
running the service and operating on its database and stored records."""

from __future__ import annotations

import contextlib
from typing import Annotated

import typer
from rich.table import Table

from service.units import micro
from service.cli.common import JsonOpt, cli_errors, emit_json, err, out, progress_bar
from service.cli.database import migrated_sessions
from service.cli.twin import twin_summary

#: The commands of this module sit at the top of ``gearwatch`` (``add_typer`` without a name).
operations_app = typer.Typer()


@operations_app.command("demo")
@cli_errors
def demo(host: Annotated[str, typer.Option("--host", help="Interface to serve on.")] = "127.0.0.1",
         port: Annotated[int, typer.Option("--port", help="Port to serve on.")] = 8000,
         no_serve: Annotated[bool, typer.Option("--no-serve", help="Exit after the run instead of serving.")] = False) -> None:
    """The main job: start the service, create the paper's gearbox as an asset, upload a simulated
    0-720 h run (baseline at 0 h) and show true against estimated wear; then keep serving (Ctrl-C
    or SIGTERM stops it, and the run's admin key is revoked with it)."""
    import signal
    import threading

    import httpx

    from service import demo as d
    from service.settings import Settings

    twin_summary()
    settings = Settings()
    key_name, key = d.demo_key(settings)
    # SIGTERM (a service manager, `kill`) stops the demo as Ctrl-C does: the server and its
    # analysis processes end, nothing is left running
    in_main_thread = threading.current_thread() is threading.main_thread()  # where signals can be handled
    if in_main_thread:
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    server = None
    try:
        server = d.start_server(settings, host, port)
        url = f"http://{host}:{port}"
        with httpx.Client(base_url=url, headers={"X-API-Key": key}, timeout=600) as client:
            asset_id = d.ensure_asset(client)
            with err.status("building the twin curve (once per asset and operating point) and uploading the run ...") \
                    if err.is_terminal else contextlib.nullcontext():
                rows = d.upload_run(client, asset_id)
            rate = client.get(f"/api/v1/assets/{asset_id}/wear-rate").json()
            fleet = client.get("/api/v1/fleet/health").json()
            report = client.post(f"/api/v1/assets/{asset_id}/reports").json()
        table = Table(title=f"closed loop through the service: {len(rows)} synthetic records (20 s, 25.6 kHz, SNR 20 dB, "
                            "1 % speed drift) through an unknown transfer path; the 0 h record is the baseline")
        for col in ("hours", "record", f"true wear {micro()}", f"estimate {micro()}", f"95 % interval {micro()}", "state"):
            table.add_column(col, justify="right")
        for r in rows:
            table.add_row(f"{r.hours:g}", f"{r.record_id}{' (again)' if r.duplicate else ''}", f"{r.true_um:.2f}",
                          "-" if r.estimate_um is None else f"{r.estimate_um:.2f}",
                          "-" if r.ci95_um is None else f"{r.ci95_um[0]:.2f}-{r.ci95_um[1]:.2f}", r.state or "-")
        out.print(table)
        if rate.get("rate_um_per_hour") is not None:
            lo_hi = rate["hours_to_limit_ci95"] or [None, None]
            out.print(f"wear rate {rate['rate_um_per_hour'] * 1000:.2f} nm/h; {rate['wear_limit_um']:g} um limit in about "
                      f"{rate['hours_to_limit'] or 0:.0f} operating hours (95 % "
                      f"{'-' if lo_hi[0] is None else f'{lo_hi[0]:.0f}'}-{'open' if lo_hi[1] is None else f'{lo_hi[1]:.0f}'} h)")
        out.print(f"fleet: {', '.join(f'{k} {v}' for k, v in fleet['counts'].items() if v)}")
        if no_serve:
            out.print(f"the run is stored (report {report['id']}); `gearwatch serve` shows it to a key of "
                      "`gearwatch keys create`", markup=False, highlight=False)
            return
        out.print(f"service at {url}  (docs {url}/docs)  API key: {key} (revoked when the demo stops)",
                  markup=False, highlight=False)
        out.print(f"report: curl -H 'X-API-Key: {key}' -H 'Accept: text/html' {url}/api/v1/reports/{report['id']}",
                  markup=False, highlight=False)
        out.print("serving; press Ctrl-C to stop")
        while server.thread.is_alive():
            server.thread.join(timeout=1.0)
    except KeyboardInterrupt:
        err.print("stopping")
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if server is not None:
            server.stop()
        d.revoke_demo_key(settings, key_name)


@operations_app.command("serve")
@cli_errors
def serve(host: Annotated[str, typer.Option("--host", help="Interface to listen on.")] = "127.0.0.1",
          port: Annotated[int, typer.Option("--port", help="Port.")] = 8000,
          with_scheduler: Annotated[bool, typer.Option("--with-scheduler", help="Run the report scheduler in this process.")] = False,
          workers: Annotated[int, typer.Option("--workers", min=1, max=64, help=(
              "uvicorn worker processes (their /metrics add up across them)."))] = 1) -> None:
    """Run the REST API (uvicorn); settings from GEARWATCH_DATABASE_URL and GEARWATCH_DATA_DIR."""
    import uvicorn

    from service.app import create_served_app
    from service.server import guarded_protocol
    from service.settings import Settings

    settings = Settings(bind_host=host)
    if workers == 1:
        uvicorn.run(create_served_app(settings, with_scheduler=with_scheduler), host=host, port=port,
                    http=guarded_protocol(settings))
        return
    from service.app import serve_workers

    serve_workers(settings, host, port, workers, with_scheduler)


@operations_app.command("scheduler")
@cli_errors
def scheduler_cmd(once: Annotated[bool, typer.Option(
        "--once", help="Build what is due now, step the asset alarm rules, deliver due notifications and exit.")] = False) -> None:
    """Run the scheduler as its own process (beside `gearwatch serve` without --with-scheduler): due
    reports, asset alarm rules, their webhooks (the outbox) and the blob store's housekeeping."""
    import signal
    import threading

    from service.jobs.scheduler import Scheduler
    from service.settings import Settings

    sessions = migrated_sessions()
    settings = Settings()
    if once:
        from service.notify.channels import senders
        from service.notify.outbox import Outbox
        from service.jobs.scheduler import ReportRunner

        from service.alarms.store import tick

        made = ReportRunner(sessions, settings.report_catchup_max).run_due()
        with sessions() as s:
            stepped = tick(s)
        drained = Outbox(sessions, settings.outbox_backoff_s, senders=senders(settings),
                         claim_lease_s=settings.outbox_claim_lease_s).drain()
        out.print(f"{len(made)} report(s) built; asset alarm rules stepped on {stepped} asset(s); "
                  f"{drained.delivered} notification(s) delivered"
                  + (f", {drained.failed} to be retried" if drained.failed else ""))
        return
    from service.jobs.queue import Queue

    sched = Scheduler(sessions, settings, Queue.of(settings) if settings.queue_url else None)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sched.start()
    err.print("scheduler running; Ctrl-C to stop")
    try:
        while not stop.wait(1.0):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        sched.shutdown()


@operations_app.command("worker")
@cli_errors
def worker_cmd(processes: Annotated[int, typer.Option("--processes", min=1, max=64, help="Worker processes.")] = 1,
               threads: Annotated[int, typer.Option("--threads", min=1, max=64, help="Job threads per process.")] = 1) -> None:
    """Run queue workers (GEARWATCH_QUEUE_URL): analyses of queued uploads, re-analyses, twin-curve
    builds, reports and the outbox; their metrics on GEARWATCH_WORKER_METRICS_PORT."""
    from service.jobs.queue import exec_worker
    from service.settings import Settings

    settings = Settings()
    migrated_sessions()  # the database migrated before any process takes a job
    exec_worker(settings, processes, threads)


@operations_app.command("housekeeping")
@cli_errors
def housekeeping_cmd(as_json: JsonOpt = False) -> None:
    """Expire the raw files of records past GEARWATCH_RAW_RETENTION_DAYS (or their asset's
    raw_retention_days), then remove staging files of unfinished uploads and blobs no unexpired
    record references, once older than GEARWATCH_HOUSEKEEPING_GRACE_S (safe while uploads run);
    expired upload claims too. Works on either blob store (GEARWATCH_BLOB_URL)."""
    from service.ingest.blobs import open_blob_store
    from service.jobs.housekeeping import housekeep
    from service.settings import Settings

    settings = Settings()
    done = housekeep(open_blob_store(settings), migrated_sessions(), settings.housekeeping_grace_s,
                     retention_days=settings.raw_retention_days, audit_retention_days=settings.audit_retention_days,
                     doc_retention_days=settings.analysis_doc_retention_days)
    if as_json:
        emit_json(done.to_dict())
    else:
        out.print(f"{done.raw_expired} record(s) past their raw-file retention; removed {done.staging_removed} "
                  f"staging file(s) and {done.blobs_removed} unreferenced blob(s), {done.bytes_freed} bytes; "
                  f"{done.claims_removed} expired upload claim(s), {done.audit_expired} audit row(s) past their retention")


@operations_app.command("reanalyze")
@cli_errors
def reanalyze(asset: Annotated[int | None, typer.Option("--asset", help="Only this asset id (default: every asset).")] = None,
              failed: Annotated[bool, typer.Option("--failed", help=(
                  "Queued mode: put the records whose analysis failed on the queue again."))] = False,
              as_json: JsonOpt = False) -> None:
    """Analyse stored records again from their raw files (after a code or twin-curve change), and
    store what pages plot of them (records stored before gearwatch kept it get it so); records whose
    raw file is gone keep their analysis."""
    from service.monitor import Monitor
    from service.settings import Settings

    if failed:
        from service.jobs.queued import requeue_failed
        from service.jobs.queue import Queue, QueueError

        settings = Settings()
        if settings.queue_url is None:
            raise QueueError("--failed needs GEARWATCH_QUEUE_URL: in embedded mode no analysis is left failed")
        queue = Queue.of(settings)
        try:
            n = requeue_failed(migrated_sessions(), queue, asset)
        finally:
            queue.close()
        if as_json:
            emit_json({"requeued": n})
        else:
            out.print(f"put {n} failed record(s) on the queue again")
        return

    monitor = Monitor(Settings(), migrated_sessions())
    try:
        with progress_bar("re-analysing") as bar:
            done = monitor.reanalyze(asset, progress=lambda done, total: bar(done / max(total, 1)))
    finally:
        monitor.close()
    if as_json:
        emit_json({"reanalyzed": done.reanalyzed, "raw_missing": done.raw_missing})
    else:
        out.print(f"re-analysed {done.reanalyzed} record(s)" +
                  (f"; {done.raw_missing} kept as they were (raw file gone)" if done.raw_missing else ""))

"""The build state of the assets' twin curves (``curve_builds`` rows): an accepted asset's curve is
built in the background, in a process of its own under ``GEARWATCH_CURVE_BUILD_TIMEOUT_S``, while
its uploads are stored and measured without a depth; a build that fails is remembered with its
reason and not started again by the next upload (a build of minutes per upload would hold the
build slots for nothing), only after a change of the asset or an explicit rebuild.

``twin`` of an asset's public form: ``status`` (building | ready | failed, or none before any build
was asked for), ``reason``, ``at`` (when the state was set) for the curve at its nominal speed,
and ``curves``: its other curves (one per 1 % speed step, :data:`~service.curves.keys.SPEED_GRID`)
with their states.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from db.models import Asset, CurveBuild, TwinCurveRow
from dsp.errors import DSPError
from dsp.wear import CurveArrays
from twin.errors import TwinError

from service.analysis.pipeline import analysis_curve, cached_curve
from service.analysis.twin_views import TwinContext
from service.curves.keys import asset_context, asset_no_twin, curve_key_of
from service.curves.store import CurveStore
from service.errors import Forbidden, ServiceError
from service.heavy import OverBudget, Stopped, run_in_process
from service.settings import Settings

log = logging.getLogger("gearwatch.monitor")

#: A ``building`` row older than the timeout by this much is a builder that died (a restart): the
#: next request starts the build again.
STALE_MARGIN_S = 120.0


def build_analysis_curve(ctx: TwinContext, cache_dir: Path) -> CurveArrays:
    """The analysis curve of ``ctx`` (:func:`~service.analysis.pipeline.analysis_curve`), the work
    of a build's spawned process (module level: picklable)."""
    return analysis_curve(ctx, cache_dir)[0]


class TwinBuilds:
    """Background builds of twin curves with their state in the database, for one process.

    ``on_ready(asset_id)`` runs after a curve was built and stored (the re-estimation that gives
    the records analysed meanwhile their depth); ``build`` is the spawned process's function."""

    def __init__(self, settings: Settings, sessions: sessionmaker[Session], curves: CurveStore,
                 on_ready: Callable[[int], object],
                 build: Callable[[TwinContext, Path], CurveArrays] = build_analysis_curve) -> None:
        self.settings = settings
        self.sessions = sessions
        self.curves = curves
        self.on_ready = on_ready
        self.build = build
        self._guard = threading.Lock()
        self._running: dict[str, threading.Thread] = {}
        self._closed = threading.Event()
        #: set in queued mode's API: a build goes to the workers (the queue's build job) instead of a thread here
        self.dispatch: Callable[[int, float | None], None] | None = None
        #: called after each curve this process stored first (a worker's build counter)
        self.on_built: Callable[[], object] | None = None

    def close(self) -> None:
        """The process stops: a build ended by the stop is not a failure of the asset (its row stays
        ``building`` and is started again once stale, :data:`STALE_MARGIN_S`)."""
        self._closed.set()

    # -- the curve, never built here ---------------------------------------------------------------------
    def available(self, ctx: TwinContext) -> tuple[CurveArrays, str] | None:
        """The analysis curve of ``ctx`` when it is held, stored or in the disk cache (read in
        milliseconds); None when it would have to be built."""
        try:
            return self.curves.curve(ctx, store=False, may_build=False)
        except Forbidden:
            pass
        key = curve_key_of(ctx)
        curve = cached_curve(key, self.settings.cache_dir)
        if curve is None:
            return None
        self._kept(key, curve)
        return curve, key

    def _kept(self, key: str, curve: CurveArrays) -> None:
        """Hold and store the curve; :attr:`on_built` when this process added its row."""
        if self.curves.keep(key, curve) and self.on_built is not None:
            self.on_built()

    # -- the state ---------------------------------------------------------------------------------------
    def request(self, asset: Asset, ctx: TwinContext, speed_rpm: float | None = None) -> CurveBuild:
        """The curve's build state for ``asset``, its build started in the background unless it is
        ready, running, or failed before (then the failure stands: :meth:`forget_failures`). The
        ``building`` row is the build's claim: of processes asking together one inserts it and
        builds; a ``building`` row gone stale (its builder died) is taken over by an update."""
        key = curve_key_of(ctx)
        now = datetime.now(timezone.utc)
        with self.sessions() as s:
            row = s.get(CurveBuild, (asset.id, key))
            if row is not None and row.state == "failed":
                return self._detached(s, row)
            # stored, or in the disk cache (then stored now; in queued mode's API the worker looks)
            if s.scalar(select(TwinCurveRow.id).where(TwinCurveRow.key == key)) is not None or \
                    (self.dispatch is None and self.available(ctx) is not None):
                return self._set(s, asset.id, key, speed_rpm, "ready", None)
            stale = now - timedelta(seconds=self.settings.curve_build_timeout_s + STALE_MARGIN_S)
            if row is None:
                s.add(CurveBuild(asset_id=asset.id, key=key, speed_rpm=speed_rpm, state="building", at=now))
                try:
                    s.commit()
                except IntegrityError:  # another process claimed it first
                    s.rollback()
                    return self._detached(s, s.get(CurveBuild, (asset.id, key)))
            elif row.state == "building" and (row.at > stale or self._runs(key)):
                return self._detached(s, row)
            else:  # a stale build, or a ready curve no longer stored
                won = s.execute(update(CurveBuild).where(CurveBuild.asset_id == asset.id, CurveBuild.key == key,
                                                         CurveBuild.at == row.at)
                                .values(state="building", reason=None, at=now, speed_rpm=speed_rpm)).rowcount == 1
                s.commit()
                if not won:
                    return self._detached(s, s.get(CurveBuild, (asset.id, key)))
            row = self._detached(s, s.get(CurveBuild, (asset.id, key)))
        self._start(asset.id, key, ctx, speed_rpm)
        return row

    def build_now(self, asset: Asset, ctx: TwinContext, speed_rpm: float | None = None) -> str:
        """The build of a queue worker's job, in this thread: the API that sent it holds the
        ``building`` row, so the job builds unless the curve is stored or its build failed; the
        state afterwards."""
        key = curve_key_of(ctx)
        with self.sessions() as s:
            row = s.get(CurveBuild, (asset.id, key))
            if row is not None and row.state == "failed":
                return "failed"
            if s.scalar(select(TwinCurveRow.id).where(TwinCurveRow.key == key)) is not None or \
                    self.available(ctx) is not None:
                self._set(s, asset.id, key, speed_rpm, "ready", None)
                return "ready"
            self._set(s, asset.id, key, speed_rpm, "building", None)
        self._run(asset.id, key, ctx, speed_rpm)
        with self.sessions() as s:
            return s.get(CurveBuild, (asset.id, key)).state

    @staticmethod
    def _detached(s: Session, row: CurveBuild) -> CurveBuild:
        s.refresh(row)
        s.expunge(row)
        return row

    def _set(self, s: Session, asset_id: int, key: str, speed_rpm: float | None, state: str,
             reason: str | None) -> CurveBuild:
        row = s.get(CurveBuild, (asset_id, key))
        if row is None:
            row = CurveBuild(asset_id=asset_id, key=key)
            s.add(row)
        row.speed_rpm, row.state, row.reason, row.at = speed_rpm, state, reason, datetime.now(timezone.utc)
        s.commit()
        return self._detached(s, row)

    def forget_failures(self, asset_id: int) -> None:
        """Forget the asset's failed builds (the asset changed, or a rebuild was asked for)."""
        with self.sessions() as s:
            s.execute(delete(CurveBuild).where(CurveBuild.asset_id == asset_id, CurveBuild.state == "failed"))
            s.commit()

    def request_nominal(self, asset: Asset) -> CurveBuild | None:
        """:meth:`request` of the asset's curve at its nominal speed; None for an asset described by
        its kinematics alone (no twin, nothing to build)."""
        if asset_no_twin(asset) is not None:
            return None
        return self.request(asset, asset_context(asset))

    def status(self, s: Session, asset: Asset) -> dict[str, Any]:
        """The asset's ``twin``: the nominal curve's state, and its other curves'; ``none`` with the
        reason for an asset described by its kinematics alone."""
        return self.statuses(s, [asset])[asset.id]

    def statuses(self, s: Session, assets: list[Asset]) -> dict[int, dict[str, Any]]:
        """:meth:`status` of each asset by id, in two queries for all of them (a fleet's list)."""
        out: dict[int, dict[str, Any]] = {}
        keys: dict[int, str] = {}
        for asset in assets:
            no_twin = asset_no_twin(asset)
            if no_twin is not None:
                out[asset.id] = {"status": "none", "reason": no_twin, "at": None, "key": None, "curves": []}
            else:
                keys[asset.id] = curve_key_of(asset_context(asset))
        if not keys:
            return out
        rows = s.scalars(select(CurveBuild).where(CurveBuild.asset_id.in_(list(keys)))
                         .order_by(CurveBuild.asset_id, CurveBuild.speed_rpm)).all()
        wanted = {r.key for r in rows} | set(keys.values())
        stored = set(s.scalars(select(TwinCurveRow.key).where(TwinCurveRow.key.in_(wanted))))

        def entry(row: CurveBuild | None, k: str, asset_id: int) -> dict[str, Any]:
            if k in stored:
                return {"status": "ready", "reason": None, "at": None if row is None else row.at}
            if row is None:
                return {"status": "none", "reason": "no build was asked for yet (an upload or POST "
                                                    f"/api/v1/assets/{asset_id}/twin/rebuild starts one)", "at": None}
            return {"status": row.state, "reason": row.reason, "at": row.at}

        for asset_id, key in keys.items():
            mine = [r for r in rows if r.asset_id == asset_id]
            nominal = next((r for r in mine if r.key == key), None)
            others = [{"speed_rpm": r.speed_rpm, "key": r.key, **entry(r, r.key, asset_id)} for r in mine if r.key != key]
            out[asset_id] = {**entry(nominal, key, asset_id), "key": key, "curves": others}
        return out

    def without_curve(self, asset: Asset, ctx: TwinContext, speed_rpm: float | None) -> tuple[str, str]:
        """(reason, reason code) of an analysis made while the curve of ``ctx`` is not available:
        its build requested (:meth:`request`), ``curve_building``, or ``no_curve`` after a failure."""
        row = self.request(asset, ctx, speed_rpm)
        at = f"speed_rpm={ctx.op.speed_rpm:.6g}"
        if row.state == "failed":
            return (f"{row.reason} (at {at}, {row.at:%Y-%m-%d %H:%M} UTC); POST /api/v1/assets/{asset.id}/twin/rebuild "
                    "builds it again", "no_curve")
        if row.state == "ready":  # stored between the look and the request
            return f"the twin curve at {at} was built meanwhile; the depth follows with the re-estimate", "curve_building"
        return (f"the twin curve at {at} is being built (since {row.at:%Y-%m-%d %H:%M:%S} UTC); the record is stored and "
                "measured, and its depth follows when the curve is ready", "curve_building")

    # -- the build ---------------------------------------------------------------------------------------
    def _runs(self, key: str) -> bool:
        with self._guard:
            thread = self._running.get(key)
            return thread is not None and thread.is_alive()

    def _start(self, asset_id: int, key: str, ctx: TwinContext, speed_rpm: float | None) -> None:
        if self.dispatch is not None:
            try:
                self.dispatch(asset_id, speed_rpm)
            except Exception as exc:  # the row stays building; once stale, the next request sends it again
                log.warning("the twin curve build %s was not put on the queue: %s", key, exc)
            return
        with self._guard:
            if key in self._running and self._running[key].is_alive():
                return
            thread = threading.Thread(target=self._run, args=(asset_id, key, ctx, speed_rpm),
                                      name=f"gearwatch-twin-{key[:12]}", daemon=True)
            self._running[key] = thread
        thread.start()

    def _run(self, asset_id: int, key: str, ctx: TwinContext, speed_rpm: float | None) -> None:
        """Build, store, and record the state (every asset waiting on ``key``); then re-estimate."""
        timeout = self.settings.curve_build_timeout_s
        reason = None
        try:
            curve = self.curves.in_build_slot(
                lambda: run_in_process(self.build, ctx, self.settings.cache_dir, budget_s=timeout, stop=self._closed),
                wait=True)
            self._kept(key, curve)
        except Stopped:  # the service stops: the row stays ``building`` and is taken up again once stale
            log.info("the twin curve build %s was stopped with the service", key)
            return
        except OverBudget:
            reason = (f"the twin curve's build passed GEARWATCH_CURVE_BUILD_TIMEOUT_S={timeout:g} s and was stopped "
                      f"(speed_rpm={ctx.op.speed_rpm:.6g}, torque_nm {ctx.torque_range_nm}); a narrower "
                      "operating_range or POST .../twin/rebuild after raising the timeout may help")
        except (ServiceError, TwinError, DSPError) as exc:
            reason = f"the twin curve's build failed: {exc}"
        except EOFError:  # its process was ended from outside (a stop, the OOM killer): not remembered
            log.warning("the twin curve build %s ended without an answer; it is started again later", key)
            return
        except Exception as exc:  # the build's own failure, whatever it is, is the asset's state
            log.exception("the twin curve build %s failed", key)
            reason = f"the twin curve's build failed: {type(exc).__name__}: {exc}"
        finally:
            with self._guard:
                self._running.pop(key, None)
        if reason is not None and self._closed.is_set():
            log.info("the twin curve build %s was stopped with the service", key)
            return
        with self.sessions() as s:
            speeds = {r.asset_id: r.speed_rpm for r in s.scalars(select(CurveBuild).where(CurveBuild.key == key))}
            speeds.setdefault(asset_id, speed_rpm)
            ids = sorted(speeds)
            for aid in ids:
                if s.get(Asset, aid) is not None:  # (deleted while its curve was built)
                    self._set(s, aid, key, speeds[aid], "failed" if reason else "ready", reason)
        if reason is not None:
            log.warning("asset %d: %s", asset_id, reason)
            return
        for aid in ids:
            try:
                self.on_ready(aid)
            except Exception:  # one asset's re-estimate does not stop the others'
                log.exception("re-estimating asset %d after its twin curve was built failed", aid)

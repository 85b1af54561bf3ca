"""Alarms in the database: rules, their evaluation on new analyses (in the transaction that stores
the analysis), re-evaluation after a recalibration, re-analysis or rule change, the scheduler's tick
for asset metrics, acknowledgement and shelving, and the event log.

A new analysis advances each record rule's stored :class:`service.alarms.rules.State` by one step; an
analysis older than the asset's newest, a recalibration, a re-analysis or a rule change replays the
asset's analyses from the start and reconciles the alarms with the result: an open alarm whose
episode (the record that raised it) the replay no longer finds is cleared with the cause
("recalibration", ...); an episode open at the end of the replay that has no alarm is raised; an
alarm that the replay finds again is left alone. Event keys are unique per alarm ("raised",
"escalated", "cleared"), so nothing is logged twice.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from datetime import datetime, timedelta, timezone
from typing import Any

from sqlalchemy import ColumnElement, and_, bindparam, case, func, select, update
from sqlalchemy.orm import Session

from db.models import Alarm, AlarmEvent, AlarmRule, AlarmState, Analysis, Asset, AssetLatest, ImplicitRuleStart, Record

from service.notify import subscriptions as notifications
from service.alarms.rules import ASSET_METRICS, Rule, Sample, State, Transition, check_rule, default_rules, effective, run, step
from service.errors import Conflict, InvalidInput, NotFound
from service.fleet.hierarchy import check_path, in_subtree, prefixes, under
from service.storage import commit_unique, get_or_404
from service.units import METRIC_UNITS
from service.params import DB_INT_MAX

ALARM_STATES = ("active", "acknowledged", "shelved", "cleared")
EVENT_KINDS = ("raised", "escalated", "acknowledged", "shelved", "cleared")
MAX_SHELVE = timedelta(days=30)
RULE_FIELDS = ("name", "path", "metric", "comparison", "alert", "danger", "deadband", "delay_records", "delay_hours",
               "speed_rpm_range", "torque_nm_range", "basis", "enabled")


def _now() -> datetime:
    return datetime.now(timezone.utc)


# -- rules ------------------------------------------------------------------------------------------
def rule_of(row: Any) -> Rule:
    """A rule from its row (an ORM object or a Core row: the same attribute names)."""
    return Rule(name=row.name, path=row.path, metric=row.metric, comparison=row.comparison, alert=row.alert,
                danger=row.danger, deadband=row.deadband, delay_records=row.delay_records, delay_hours=row.delay_hours,
                speed_rpm_range=None if row.speed_rpm_range is None else tuple(row.speed_rpm_range),
                torque_nm_range=None if row.torque_nm_range is None else tuple(row.torque_nm_range),
                basis=row.basis, enabled=row.enabled, id=row.id)


def rule_starts(s: Session) -> dict[str, datetime]:
    """When each implicit rule that an upgrade added began to judge records (by name)."""
    return {name: at for name, at in s.execute(select(ImplicitRuleStart.name, ImplicitRuleStart.judges_from))}


def rules_for(s: Session, path: str) -> dict[str, Rule]:
    """The rules that apply to an asset at ``path``, by name."""
    # Core rows, not ORM objects: every upload reads these, and mapping 50 objects costs more than
    # evaluating them
    rows = s.execute(select(*AlarmRule.__table__.c).where(AlarmRule.path.in_(prefixes(path))))
    return effective((rule_of(r) for r in rows), rule_starts(s))


class RuleCache:
    """The rules of one database held in memory for the uploads, checked against a version (count,
    newest change and highest id of the rules: one index-only query) on every use, so a change by
    any process is seen at the next upload. Reading and mapping 50 rules costs several times what
    evaluating them does."""

    def __init__(self) -> None:
        self._version: tuple[Any, ...] | None = None
        self._rules: list[Rule] = []
        self._starts: dict[str, datetime] = {}
        self._by_path: dict[str, dict[str, Rule]] = {}

    def rules_for(self, s: Session, path: str) -> dict[str, Rule]:
        version = tuple(s.execute(select(func.count(), func.max(AlarmRule.updated_at), func.max(AlarmRule.id))).one())
        if version != self._version:
            rules = [rule_of(r) for r in s.execute(select(*AlarmRule.__table__.c))]
            # the starts change only with a migration, which a restart follows: read with the rules
            self._rules, self._starts, self._by_path, self._version = rules, rule_starts(s), {}, version
        found = self._by_path.get(path)
        if found is None:
            found = self._by_path[path] = effective((r for r in self._rules if under(path, r.path)), self._starts)
        return found


def rule_public(rule: Rule, thresholds_um: list[float] | None = None) -> dict[str, Any]:
    out = {"id": rule.id, "implicit": rule.id is None, **{f: getattr(rule, f) for f in RULE_FIELDS},
           "judges_from": None if rule.judges_from is None else rule.judges_from.isoformat()}
    for f in ("speed_rpm_range", "torque_nm_range"):
        out[f] = None if out[f] is None else list(out[f])
    if thresholds_um is not None:
        levels = rule.levels(thresholds_um)
        out["levels"] = {"alert": levels.alert, "danger": levels.danger}
    return out


def list_rules(s: Session, path: str | None = None) -> list[dict[str, Any]]:
    """The explicit rules (in the subtree of ``path``, when given) and the root's implicit defaults."""
    q = select(AlarmRule).order_by(AlarmRule.path, AlarmRule.name)
    if path is not None:
        q = q.where(in_subtree(AlarmRule.path, check_path(path)))
    explicit = [rule_of(r) for r in s.scalars(q)]
    overridden = {r.name for r in explicit if r.path == ""}
    defaults = [r for r in default_rules(rule_starts(s)) if r.name not in overridden]
    return [rule_public(r) for r in defaults + explicit]


def create_rule(s: Session, fields: dict[str, Any]) -> dict[str, Any]:
    rule = check_rule(fields)
    row = AlarmRule(**{f: getattr(rule, f) for f in RULE_FIELDS})
    s.add(row)
    commit_unique(s, f"a rule named {rule.name!r} exists at path {rule.path!r} already; PATCH it or choose another name")
    reevaluate_subtree(s, rule.path, "rule changed")
    s.commit()
    return rule_public(rule_of(row))


def get_rule(s: Session, rule_id: int) -> dict[str, Any]:
    return rule_public(rule_of(get_or_404(s, AlarmRule, rule_id)))


def update_rule(s: Session, rule_id: int, changes: dict[str, Any]) -> dict[str, Any]:
    row = get_or_404(s, AlarmRule, rule_id)
    old_path = row.path
    current = rule_public(rule_of(row))
    rule = check_rule({**{f: current[f] for f in RULE_FIELDS}, **changes, "id": rule_id})
    for f in RULE_FIELDS:
        setattr(row, f, getattr(rule, f))
    commit_unique(s, f"a rule named {rule.name!r} exists at path {rule.path!r} already")
    for path in {old_path, rule.path}:
        reevaluate_subtree(s, path, "rule changed")
    s.commit()
    return rule_public(rule_of(row))


def delete_rule(s: Session, rule_id: int) -> None:
    row = get_or_404(s, AlarmRule, rule_id)
    path = row.path
    s.delete(row)
    s.flush()
    reevaluate_subtree(s, path, "rule deleted")
    s.commit()


# -- samples ----------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Observation:
    """What the record rules read of one analysis."""

    at: datetime
    record_id: int
    metrics: dict[str, list[float]]
    speed_rpm: float | None
    torque_nm: float | None
    change_p_value: float | None
    #: when the record came in (its upload; a re-analysis keeps it)
    received_at: datetime | None = None


def observation(analysis: Analysis, record: Record) -> Observation:
    speed = record.speed_rpm
    if speed is None:  # not given with the upload: the analysis measured it
        speed = analysis.speed_rpm
    return Observation(analysis.recorded_at, record.id, analysis.metrics or {}, speed, record.torque_nm,
                       analysis.change_p_value, record.created_at)


def sample_of(rule: Rule, obs: Observation) -> Sample:
    if not rule.in_band(obs.speed_rpm, obs.torque_nm):
        return Sample(obs.at, None, obs.record_id)
    if rule.judges_from is not None and obs.received_at is not None and obs.received_at < rule.judges_from:
        return Sample(obs.at, None, obs.record_id)  # came before the rule: not judged by it
    if rule.metric == "change_p_value":
        v = obs.change_p_value
        return Sample(obs.at, rule.pick(v, v, v), obs.record_id)
    triple = obs.metrics.get(rule.metric)
    if triple is None or triple[0] is None:  # no value (a wear estimate without a depth): no bound either
        return Sample(obs.at, None, obs.record_id)
    return Sample(obs.at, rule.pick(*triple), obs.record_id)


def _observations(s: Session, asset_id: int) -> list[Observation]:
    rows = s.execute(select(Analysis, Record).join(Record, Record.id == Analysis.record_id)
                     .where(Analysis.asset_id == asset_id).order_by(Analysis.recorded_at, Analysis.record_id))
    return [observation(a, r) for a, r in rows]


# -- applying transitions ---------------------------------------------------------------------------
def _event(s: Session, alarm: Alarm, kind: str, at: datetime, *, key: str | None = None, by: str | None = None,
           cause: str | None = None, value: float | None = None, record_id: int | None = None,
           comment: str | None = None) -> None:
    event = AlarmEvent(alarm_id=alarm.id, asset_id=alarm.asset_id, kind=kind, key=key or kind, at=at, by=by,
                       cause=cause, level=alarm.level, value=value, record_id=record_id, comment=comment)
    s.add(event)
    s.flush()  # its id: the notifications name it
    asset = s.get(Asset, alarm.asset_id)  # in the session already (locked or read by the caller)
    notifications.on_event(s, asset, alarm, event, event_public(event, alarm.rule, alarm.metric),
                           alarm_public(alarm, alarm.state, asset.name, asset.path))


_T = AlarmState.__table__  # the states are written through Core in bulk
_STATE_INSERT = _T.insert().values(asset_id=bindparam("a"), rule=bindparam("r"), state=bindparam("st"),
                                   last_sample=bindparam("last"))
_STATE_UPDATE = _T.update().where(_T.c.asset_id == bindparam("a"), _T.c.rule == bindparam("r")) \
    .values(state=bindparam("st"), last_sample=bindparam("last"))
_STATE_DELETE = _T.delete().where(_T.c.asset_id == bindparam("a"), _T.c.rule == bindparam("r"))


class _Ledger:
    """One asset's rule states and open alarms during an evaluation. States are read in one query
    and written back at the end, only those that changed; a rule at rest (``State()``) has no row.
    Open alarms are read when the first transition needs them. A ledger ends with :meth:`write`."""

    def __init__(self, s: Session, asset_id: int) -> None:
        self.s, self.asset_id = s, asset_id
        t = AlarmState.__table__.c
        rows = s.execute(select(t.rule, t.state, t.last_sample).where(t.asset_id == asset_id))
        self.stored = {r.rule: (State.from_json(r.state), r.last_sample) for r in rows}
        self.changed: dict[str, tuple[State, str | None]] = {}
        self._opened: dict[str, Alarm] | None = None

    @property
    def opened(self) -> dict[str, Alarm]:
        if self._opened is None:
            self._opened = {a.rule: a for a in self.s.scalars(
                select(Alarm).where(Alarm.asset_id == self.asset_id, Alarm.state != "cleared"))}
        return self._opened

    def state(self, name: str) -> tuple[State, str | None]:
        return self.changed.get(name) or self.stored.get(name) or (State(), None)

    def set(self, name: str, state: State, last_sample: str | None = None) -> None:
        if (state, last_sample) != self.state(name):
            self.changed[name] = (state, last_sample)

    def drop_except(self, names: set[str]) -> None:
        """Forget the states of rules that no longer apply."""
        for name in set(self.stored) - names:
            self.changed[name] = (State(), None)

    def apply(self, rule: Rule, tr: Transition, cause: str) -> None:
        opened = self.opened
        alarm = opened.get(rule.name)
        if tr.kind == "raised":
            alarm = Alarm(asset_id=self.asset_id, rule=rule.name, rule_path=rule.path, metric=rule.metric,
                          level=tr.level, state="active", value=tr.value, raised_at=tr.at, raised_record_id=tr.record_id)
            self.s.add(alarm)
            self.s.flush()
            opened[rule.name] = alarm
        elif alarm is None:  # a state whose alarm was deleted with its rows: nothing to move
            return
        elif tr.kind == "escalated":
            alarm.level, alarm.value = tr.level, tr.value
            # a new level needs a new acknowledgement (a shelved alarm stays shelved)
            alarm.acknowledged_by, alarm.acknowledged_at = None, None
            if alarm.state == "acknowledged":
                alarm.state = "active"
        else:
            alarm.state, alarm.cleared_at = "cleared", tr.at
            del opened[rule.name]
        _event(self.s, alarm, tr.kind, tr.at, cause=cause, value=tr.value, record_id=tr.record_id)

    def close(self, name: str, cause: str, now: datetime) -> None:
        alarm = self.opened.pop(name)
        alarm.state, alarm.cleared_at = "cleared", now
        _event(self.s, alarm, "cleared", now, cause=cause)

    def write(self) -> None:
        """The changed states in at most three statements (executemany)."""
        new, moved, gone = [], [], []
        for name, (state, last) in self.changed.items():
            row = {"a": self.asset_id, "r": name, "st": state.to_json(), "last": last}
            if state == State() and last is None:
                if name in self.stored:
                    gone.append(row)
            else:
                (moved if name in self.stored else new).append(row)
        for stmt, rows in ((_STATE_INSERT, new), (_STATE_UPDATE, moved), (_STATE_DELETE, gone)):
            if rows:
                self.s.execute(stmt, rows)


def _lock(s: Session, asset_id: int) -> Asset:
    """The asset, its row locked on PostgreSQL (SQLite has one writer anyway): uploads of one asset
    evaluate its rules one after the other, never from the same stored state. FOR NO KEY UPDATE,
    not FOR UPDATE: each upload's record insert already holds the row's KEY SHARE lock (its foreign
    key), which FOR UPDATE conflicts with, so two uploads each waited for the other (a deadlock)."""
    if s.get_bind().dialect.name == "sqlite":
        # SQLite ignores FOR UPDATE and begins a transaction as a reader: two evaluations would both
        # read "no open alarm" and both insert one (the second a UNIQUE violation, a 500). A write as
        # the first step takes the database's one write lock, so evaluations follow one another
        # (updated_at set to itself, so that its onupdate does not pretend the asset changed).
        s.execute(update(Asset).where(Asset.id == asset_id).values(updated_at=Asset.updated_at))
    asset = s.scalar(select(Asset).where(Asset.id == asset_id).with_for_update(key_share=True))
    if asset is None:
        raise NotFound(f"no asset with id {asset_id}")
    return asset


# -- evaluation -------------------------------------------------------------------------------------
def on_analysis(s: Session, asset_id: int, record: Record, analysis: Analysis, cache: RuleCache | None = None) -> None:
    """Evaluate the record rules for a new analysis, in the caller's transaction (before the asset's
    latest-analysis pointer moves to it); ``cache`` holds the rules between uploads."""
    asset = _lock(s, asset_id)
    newest = s.scalar(select(AssetLatest.recorded_at).where(AssetLatest.asset_id == asset_id))
    if newest is not None and newest > analysis.recorded_at:  # out of order: the sequence changed
        _replay(s, asset, "value")
        return
    applying = rules_for(s, asset.path) if cache is None else cache.rules_for(s, asset.path)
    rules = [r for r in applying.values() if not r.asset_level]
    if not rules:
        return
    book = _Ledger(s, asset_id)
    obs = observation(analysis, record)
    for rule in rules:
        sample = sample_of(rule, obs)
        if sample.value is None:
            continue
        before, _ = book.state(rule.name)
        after, transitions = step(rule.levels(asset.thresholds_um), before, sample)
        for tr in transitions:
            book.apply(rule, tr, "value")
        book.set(rule.name, after)
    book.write()


def reevaluate(s: Session, asset_id: int, cause: str, now: datetime | None = None) -> None:
    """Replay the asset's record rules and step its asset rules (after a recalibration, a
    re-analysis, a rule or path change); transitions it causes carry ``cause``."""
    asset = _lock(s, asset_id)
    _replay(s, asset, cause, now)
    _step_asset(s, asset, rules_for(s, asset.path), now or _now(), cause)


def reevaluate_subtree(s: Session, path: str, cause: str) -> None:
    for asset_id in s.scalars(select(Asset.id).where(in_subtree(Asset.path, path)).order_by(Asset.id)):
        reevaluate(s, asset_id, cause)


def _replay(s: Session, asset: Asset, cause: str, now: datetime | None = None) -> None:
    now = now or _now()
    rules = rules_for(s, asset.path)
    record_rules = [r for r in rules.values() if not r.asset_level]
    book = _Ledger(s, asset.id)
    observations = _observations(s, asset.id) if record_rules else []
    for rule in record_rules:
        final, transitions = run(rule.levels(asset.thresholds_um), (sample_of(rule, o) for o in observations))
        alarm = book.opened.get(rule.name)
        if alarm is not None and (final.level is None or alarm.raised_record_id != final.raised_record):
            book.close(rule.name, cause, now)
            alarm = None
        if final.level is not None:
            start = max(i for i, tr in enumerate(transitions) if tr.kind == "raised")
            episode = transitions[start:]
            if alarm is None:
                for tr in episode:
                    book.apply(rule, tr, cause)
            elif alarm.level == "alert" and final.level == "danger":
                # the same episode reached danger: by an escalation, or raised there at once now
                tr = next(tr for tr in episode if tr.level == "danger")
                book.apply(rule, Transition("escalated", "danger", tr.value, tr.at, tr.record_id), cause)
        book.set(rule.name, final, book.state(rule.name)[1])
    for name in list(book.opened):
        if name not in rules:  # its rule was deleted or moved away from the asset
            book.close(name, cause, now)
    book.drop_except(set(rules))
    book.write()


def _asset_values(s: Session, asset: Asset, now: datetime) -> tuple[dict[str, tuple[Any, ...]], str | None, int | None]:
    """The asset metrics as (value, lo, hi), the identity of the analysis they come from, and the
    latest record."""
    from service.fleet.trends import wear_rate

    latest = s.execute(select(Analysis.id, Analysis.created_at, Analysis.recorded_at, Analysis.record_id)
                       .join(AssetLatest, AssetLatest.analysis_id == Analysis.id)
                       .where(AssetLatest.asset_id == asset.id)).first()
    age_from = asset.created_at if latest is None else latest.recorded_at
    values: dict[str, tuple[Any, ...]] = {"data_age_h": ((now - age_from).total_seconds() / 3600,) * 3}
    if latest is None:
        return values, None, None
    rate = wear_rate(s, asset.id)
    if rate["rate_um_per_hour"] is not None:
        values["rate_um_per_hour"] = (rate["rate_um_per_hour"], *rate["rate_ci95"])
    if rate["hours_to_limit"] is not None:
        lo, hi = rate["hours_to_limit_ci95"]
        values["hours_to_limit"] = (rate["hours_to_limit"], lo, math.inf if hi is None else hi)
    return values, f"{latest.id}@{latest.created_at.isoformat()}", latest.record_id


def _step_asset(s: Session, asset: Asset, rules: dict[str, Rule], now: datetime, cause: str) -> None:
    """One step of each asset rule: ``data_age_h`` every tick, the wear-rate metrics when the
    asset's latest analysis changed since the rule's last step (so delays count records)."""
    asset_rules = [r for r in rules.values() if r.asset_level]
    if not asset_rules:
        return
    values, identity, record_id = _asset_values(s, asset, now)
    book = _Ledger(s, asset.id)
    for rule in asset_rules:
        before, last = book.state(rule.name)
        sample_key = None if rule.metric == "data_age_h" else identity
        if sample_key is not None and last == sample_key:
            continue
        triple = values.get(rule.metric)
        sample = Sample(now, None if triple is None else rule.pick(*triple), record_id)
        after, transitions = step(rule.levels(asset.thresholds_um), before, sample)
        for tr in transitions:
            book.apply(rule, tr, cause)
        book.set(rule.name, after, sample_key)
    book.write()


def tick(s: Session, now: datetime | None = None) -> int:
    """The scheduler's step of every asset rule; the number of assets stepped."""
    now = now or _now()
    rules = [rule_of(r) for r in s.scalars(select(AlarmRule))]
    if not any(r.asset_level for r in rules):  # the defaults are record rules: nothing to do
        return 0
    by_path: dict[str, dict[str, Rule]] = {}
    stepped = 0
    assets = s.execute(select(Asset.id, Asset.path).order_by(Asset.id)).all()
    s.commit()  # end the read: each asset's step below starts with its lock (see _lock)
    for asset_id, path in assets:
        if path not in by_path:
            by_path[path] = effective(r for r in rules if under(path, r.path))
        if any(r.asset_level for r in by_path[path].values()):
            _step_asset(s, _lock(s, asset_id), by_path[path], now, "value")
            s.commit()
            stepped += 1
    return stepped


# -- alarms and events: reading, acknowledging, shelving --------------------------------------------
def effective_state(now: datetime) -> Any:
    """SQL: the alarm's state, a shelf past its time read as active (or acknowledged) again."""
    back = case((Alarm.acknowledged_at.is_not(None), "acknowledged"), else_="active")
    return case((and_(Alarm.state == "shelved", Alarm.shelved_until <= now), back), else_=Alarm.state)


def alarm_public(alarm: Alarm, state: str, asset: str, path: str) -> dict[str, Any]:
    return {"id": alarm.id, "asset_id": alarm.asset_id, "asset": asset, "path": path, "rule": alarm.rule,
            "rule_path": alarm.rule_path, "metric": alarm.metric, "level": alarm.level, "state": state,
            "value": alarm.value, "raised_at": alarm.raised_at.isoformat(), "raised_record_id": alarm.raised_record_id,
            "acknowledged_by": alarm.acknowledged_by,
            "acknowledged_at": None if alarm.acknowledged_at is None else alarm.acknowledged_at.isoformat(),
            "comment": alarm.comment,
            "shelved_until": None if alarm.shelved_until is None else alarm.shelved_until.isoformat(),
            "cleared_at": None if alarm.cleared_at is None else alarm.cleared_at.isoformat()}


def list_alarms(s: Session, *, state: str | None = None, path: str | None = None, asset_id: int | None = None,
                limit: int = 100, offset: int = 0, open_only: bool = False,
                now: datetime | None = None, within: ColumnElement[bool] | None = None) -> tuple[list[dict[str, Any]], int]:
    """Alarms (``open_only``: not cleared), standing ones first (danger before alert), then newest
    first; ``within``: of the assets the caller may see."""
    now = now or _now()
    eff = effective_state(now).label("eff")
    cond = [Alarm.state != "cleared"] if open_only else []
    if state is not None:
        if state not in ALARM_STATES:
            raise InvalidInput(f"state={state!r}: choose one of {', '.join(ALARM_STATES)}")
        cond.append(eff == state)
    if path is not None:
        cond.append(in_subtree(Asset.path, check_path(path)))
    if asset_id is not None:
        cond.append(Alarm.asset_id == asset_id)
    if within is not None:
        cond.append(within)
    base = select(Alarm, eff, Asset.name, Asset.path).join(Asset, Asset.id == Alarm.asset_id).where(*cond)
    standing = case((eff.in_(("active", "acknowledged")), 0), else_=1)
    rows = s.execute(base.order_by(standing, case((Alarm.level == "danger", 0), else_=1), Alarm.raised_at.desc(),
                                   Alarm.id.desc()).limit(limit).offset(offset)).all()
    # a page that is not full ends the list: its length gives the count without a second query
    count = offset + len(rows) if len(rows) < limit and (rows or offset == 0) else \
        s.scalar(select(func.count()).select_from(base.subquery())) or 0
    return [alarm_public(a, e, name, p) for a, e, name, p in rows], int(count)


def current_values(s: Session, alarms: list[dict[str, Any]], now: datetime | None = None) -> None:
    """Add to each alarm (``alarm_public``) its metric's ``unit``, what its rule compares now
    (``current_value``, of ``current_at``: the asset's latest analysis for a record metric, this
    moment for an asset metric; None where the rule is gone or the metric no longer measured), and
    both times of its raising: the raising record's recording time (``raised_record_at``) and the
    service's clock when it raised the alarm (``raised_clock_at``; a replay keeps the first)."""
    now = now or _now()
    if not alarms:
        return
    ids = {a["asset_id"] for a in alarms}
    assets = {a.id: a for a in s.scalars(select(Asset).where(Asset.id.in_(ids)))}
    latest = {a.asset_id: observation(a, r) for a, r in s.execute(
        select(Analysis, Record).join(AssetLatest, AssetLatest.analysis_id == Analysis.id)
        .join(Record, Record.id == Analysis.record_id).where(AssetLatest.asset_id.in_(ids)))}
    raised_ids = {a["raised_record_id"] for a in alarms if a["raised_record_id"] is not None}
    recorded = dict(s.execute(select(Record.id, Record.recorded_at).where(Record.id.in_(raised_ids))).all()) \
        if raised_ids else {}
    clock = dict(s.execute(select(AlarmEvent.alarm_id, func.min(AlarmEvent.created_at))
                           .where(AlarmEvent.alarm_id.in_([a["id"] for a in alarms]), AlarmEvent.kind == "raised")
                           .group_by(AlarmEvent.alarm_id)).all())
    rules: dict[int, dict[str, Rule]] = {}
    asset_values: dict[int, dict[str, tuple[Any, ...]]] = {}
    for a in alarms:
        asset = assets[a["asset_id"]]
        rule = rules.setdefault(asset.id, rules_for(s, asset.path)).get(a["rule"])
        value = at = None
        if rule is not None and rule.asset_level:
            if asset.id not in asset_values:
                asset_values[asset.id] = _asset_values(s, asset, now)[0]
            triple = asset_values[asset.id].get(rule.metric)
            value, at = (None if triple is None else rule.pick(*triple)), now
        elif rule is not None and asset.id in latest:
            obs = latest[asset.id]
            # the value itself, also where the latest record is outside the rule's speed or load band
            value = sample_of(replace(rule, speed_rpm_range=None, torque_nm_range=None, judges_from=None), obs).value
            at = obs.at
        at_raise = recorded.get(a["raised_record_id"])
        raised_clock = clock.get(a["id"])
        a.update(unit=METRIC_UNITS.get(a["metric"]), current_value=value,
                 current_at=None if at is None else at.isoformat(), current_of="clock" if a["metric"] in ASSET_METRICS else "record",
                 raised_record_at=None if at_raise is None else at_raise.isoformat(),
                 raised_clock_at=None if raised_clock is None else raised_clock.isoformat())


def _alarm_for_action(s: Session, alarm_id: int, action: str, now: datetime) -> tuple[Alarm, str]:
    alarm = get_or_404(s, Alarm, alarm_id)
    state = s.scalar(select(effective_state(now)).where(Alarm.id == alarm_id))
    if state == "cleared":
        raise Conflict(f"alarm {alarm_id} was cleared at {alarm.cleared_at.isoformat()}; a cleared alarm cannot be "
                       f"{action}")
    return alarm, state


def acknowledge(s: Session, alarm_id: int, by: str, comment: str | None, now: datetime | None = None) -> dict[str, Any]:
    """Acknowledge an alarm (it stays until its value clears it); 409 when cleared or acknowledged."""
    now = now or _now()
    alarm, state = _alarm_for_action(s, alarm_id, "acknowledged", now)
    if alarm.acknowledged_at is not None:
        raise Conflict(f"alarm {alarm_id} was acknowledged by {alarm.acknowledged_by!r} at "
                       f"{alarm.acknowledged_at.isoformat()} already")
    alarm.acknowledged_by, alarm.acknowledged_at, alarm.comment = by, now, comment
    if state != "shelved":
        alarm.state = "acknowledged"
    _event(s, alarm, "acknowledged", now, key=f"acknowledged:{now.isoformat()}", by=by, comment=comment)
    s.commit()
    return _one(s, alarm_id, now)


def shelve(s: Session, alarm_id: int, by: str, until: datetime, comment: str | None,
           now: datetime | None = None) -> dict[str, Any]:
    """Shelve an alarm until ``until`` (at most :data:`MAX_SHELVE` ahead); 409 when cleared."""
    now = now or _now()
    if until.tzinfo is None:
        until = until.replace(tzinfo=timezone.utc)
    if not now < until <= now + MAX_SHELVE:
        raise InvalidInput(f"until={until.isoformat()}: give a time after now and at most {MAX_SHELVE.days} days ahead")
    alarm, _ = _alarm_for_action(s, alarm_id, "shelved", now)
    alarm.state, alarm.shelved_until, alarm.comment = "shelved", until, comment
    _event(s, alarm, "shelved", now, key=f"shelved:{now.isoformat()}", by=by, comment=comment)
    s.commit()
    return _one(s, alarm_id, now)


def _one(s: Session, alarm_id: int, now: datetime) -> dict[str, Any]:
    a, e, name, p = s.execute(select(Alarm, effective_state(now), Asset.name, Asset.path)
                              .join(Asset, Asset.id == Alarm.asset_id).where(Alarm.id == alarm_id)).one()
    return alarm_public(a, e, name, p)


def event_public(e: AlarmEvent, rule: str | None = None, metric: str | None = None) -> dict[str, Any]:
    """An event as the API gives it, with its alarm's metric and that metric's unit (a value is
    read in the unit it is in: 452.1 h of data age, not 452.1 of something)."""
    return {"id": e.id, "alarm_id": e.alarm_id, "asset_id": e.asset_id, "rule": rule, "kind": e.kind,
            "at": e.at.isoformat(), "by": e.by, "cause": e.cause, "level": e.level, "value": e.value,
            "record_id": e.record_id, "comment": e.comment, "audit_id": e.audit_id, "metric": metric,
            "unit": None if metric is None else METRIC_UNITS.get(metric)}


def list_events(s: Session, *, cursor: str | None = None, limit: int = 100, order: str = "asc",
                asset_id: int | None = None, alarm_id: int | None = None, kind: str | None = None,
                path: str | None = None, within: ColumnElement[bool] | None = None) -> dict[str, Any]:
    """Events by id (``asc``: after ``cursor``, oldest first; ``desc``: before it, newest first).
    ``next_cursor`` continues where this page ends (the same cursor again when it was empty, so a
    poller can keep asking)."""
    after: int | None = None
    if cursor not in (None, ""):
        # an event id: the ids are 32-bit (PostgreSQL INTEGER), beyond them the driver overflows
        if not (cursor.isascii() and cursor.isdigit() and int(cursor) <= DB_INT_MAX):
            raise InvalidInput(f"cursor={cursor!r} is not a cursor of this API (give the next_cursor of a page, "
                               f"an event id from 0 to {DB_INT_MAX})")
        after = int(cursor)
    if kind is not None and kind not in EVENT_KINDS:
        raise InvalidInput(f"kind={kind!r}: choose one of {', '.join(EVENT_KINDS)}")
    q = select(AlarmEvent, Alarm.rule, Alarm.metric).join(Alarm, Alarm.id == AlarmEvent.alarm_id)
    if after is not None:
        q = q.where(AlarmEvent.id > after if order == "asc" else AlarmEvent.id < after)
    if asset_id is not None:
        q = q.where(AlarmEvent.asset_id == asset_id)
    if alarm_id is not None:
        q = q.where(AlarmEvent.alarm_id == alarm_id)
    if kind is not None:
        q = q.where(AlarmEvent.kind == kind)
    if path is not None or within is not None:
        q = q.join(Asset, Asset.id == AlarmEvent.asset_id)
    if path is not None:
        q = q.where(in_subtree(Asset.path, check_path(path)))
    if within is not None:
        q = q.where(within)
    q = q.order_by(AlarmEvent.id.asc() if order == "asc" else AlarmEvent.id.desc()).limit(limit + 1)
    rows = s.execute(q).all()
    more = len(rows) > limit
    data = [event_public(e, rule, metric) for e, rule, metric in rows[:limit]]
    return {"data": data, "next_cursor": str(data[-1]["id"]) if data else cursor, "has_more": more}


# -- what fleet views and metrics show ----------------------------------------------------------------
def standing_levels(s: Session, now: datetime | None = None) -> dict[int, str]:
    """Per asset, the highest level of its standing alarms (active or acknowledged, not shelved)."""
    eff = effective_state(now or _now())
    rows = s.execute(select(Alarm.asset_id, Alarm.level).where(Alarm.state != "cleared",
                                                               eff.in_(("active", "acknowledged"))))
    out: dict[int, str] = {}
    for asset_id, level in rows:
        if out.get(asset_id) != "danger":
            out[asset_id] = level
    return out


def standing_counts(s: Session, now: datetime | None = None) -> dict[str, int]:
    """Standing alarms (active or acknowledged, not shelved) by level."""
    eff = effective_state(now or _now())
    rows = s.execute(select(Alarm.level, func.count()).where(Alarm.state != "cleared", eff.in_(("active", "acknowledged")))
                     .group_by(Alarm.level))
    return {"alert": 0, "danger": 0} | {level: int(n) for level, n in rows}


#: An asset's data are stale past this age where no ``data_age_h`` rule applies: a week without a
#: record says that its sensor, collector or uploads have stopped, and its last estimate may no
#: longer be the machine's.
DEFAULT_STALE_H = 7 * 24.0


def annotate(s: Session, items: Iterable[dict[str, Any]], now: datetime | None = None) -> None:
    """Add ``alarm_level`` (the highest standing alarm, or None) and ``stale`` (see
    :func:`mark_stale`) to fleet items (dicts with ``id``, ``path``, ``last_record_at``)."""
    now = now or _now()
    items = list(items)
    levels = standing_levels(s, now)
    for item in items:
        item["alarm_level"] = levels.get(item["id"])
    mark_stale(s, items, now)


def mark_stale(s: Session, items: Iterable[dict[str, Any]], now: datetime | None = None) -> None:
    """Add ``stale`` to fleet items (dicts with ``id``, ``path``, ``last_record_at``): the last
    record, or the asset's creation without one, is older than the lowest level of its
    ``data_age_h`` rule, or than :data:`DEFAULT_STALE_H` without one."""
    now = now or _now()
    items = list(items)
    rules = [rule_of(r) for r in s.scalars(select(AlarmRule).where(AlarmRule.metric == "data_age_h"))]
    never = [item["id"] for item in items if not item["last_record_at"]]
    created = dict(s.execute(select(Asset.id, Asset.created_at).where(Asset.id.in_(never))).all()) if never else {}
    limit_at: dict[str, float] = {}
    for item in items:
        path = item["path"]
        if path not in limit_at:
            limit = _age_limit(rules, path) if rules else None
            limit_at[path] = DEFAULT_STALE_H if limit is None else limit
        last = datetime.fromisoformat(item["last_record_at"]) if item["last_record_at"] else created.get(item["id"])
        if last is not None and last.tzinfo is None:
            last = last.replace(tzinfo=timezone.utc)
        item["stale"] = last is not None and (now - last).total_seconds() / 3600 > limit_at[path]


def _age_limit(rules: list[Rule], path: str) -> float | None:
    """The lowest level of the ``data_age_h`` rules that apply at ``path`` (a threshold level has no
    meaning in hours, so it is not one)."""
    levels = []
    for rule in effective(r for r in rules if under(path, r.path)).values():
        if rule.metric == "data_age_h":
            levels += [lv for lv in (rule.alert, rule.danger) if isinstance(lv, (int, float))]
    return min(levels) if levels else None

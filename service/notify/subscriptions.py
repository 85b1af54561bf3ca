"""Subscriptions to alarm events, and their fan-out into the outbox.

A subscription hears the events of the assets at its ``path`` and below whose level is at least
``min_level`` (alert < danger) and whose kind is one of ``kinds`` (all when null), by ``channel``:

- ``webhook``: the target URL gets the JSON of the event with its alarm and asset, signed with the
  subscription's secret (``X-Gearwatch-Signature``); the URL passes the outbound policy
  (``service.notify.outbound``) when saved and at every delivery;
- ``email``: the target address gets a plain-text and an HTML message (``service.notify.channels``);
- ``mqtt``: the target is a topic prefix; each event goes to ``<prefix>/<path>/<asset_id>/events``,
  and every event of an asset under the path (whatever its kind or level: the state is a mirror,
  not a notice) updates the retained ``<prefix>/<path>/<asset_id>/state`` with the asset's current
  wear state and standing alarm level (``<prefix>/<asset_id>/...`` for an asset at the root).

Every notification is an outbox row written by :func:`on_event` in the transaction that writes the
event (``service.alarms.store``), so an event is announced exactly when it is stored; its payload is
fixed there, so every attempt of a delivery sends the same bytes. A newer state of a topic
supersedes an older one still waiting (so a retry cannot publish an old state over a new one).
"""

from __future__ import annotations

import re
from datetime import datetime, timezone
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from db.models import Alarm, AlarmEvent, Analysis, Asset, OutboxMessage, Subscription

from service.errors import InvalidInput
from service.fleet.hierarchy import check_path, under
from service.notify.outbound import OutboundPolicy
from service.notify.outbox import CHANNELS, abandon_waiting, enqueue
from service.storage import get_or_404

LEVELS = ("alert", "danger")
EVENT_KINDS = ("raised", "escalated", "acknowledged", "shelved", "cleared")
MAX_TARGET = 500
_ADDRESS = re.compile(r"[A-Za-z0-9.!#$%&'*+/=?^_`{|}~-]+@[A-Za-z0-9](?:[A-Za-z0-9-]*[A-Za-z0-9])?"
                      r"(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]*[A-Za-z0-9])?)*")


# -- checking ---------------------------------------------------------------------------------------
def check_target(channel: str, target: str, policy: OutboundPolicy) -> str:
    """The target as stored; 422 quoting it when it is no URL that ``policy`` admits (webhook),
    no address (email) or no topic prefix (mqtt: no wildcards ``#``/``+``, no empty level, not
    ``$``-reserved)."""
    if not isinstance(target, str) or not target or len(target) > MAX_TARGET:
        raise InvalidInput(f"target={str(target)[:40]!r}: give 1 to {MAX_TARGET} characters")
    if channel == "webhook":
        return policy.admit(target, field="target")
    if channel == "email":
        if not _ADDRESS.fullmatch(target):
            raise InvalidInput(f"target={target!r} is not an e-mail address like 'ops@example.com'")
        return target
    if "#" in target or "+" in target:
        raise InvalidInput(f"target={target!r}: an MQTT topic prefix takes no wildcards ('#', '+'); "
                           "give the prefix to publish under, e.g. 'gearwatch' or 'plant-1/gearwatch'")
    prefix = target[:-1] if target.endswith("/") else target
    if prefix.startswith("$") or "\x00" in prefix or prefix == "" or "" in prefix.split("/"):
        raise InvalidInput(f"target={target!r} is not an MQTT topic prefix: levels must not be empty or start "
                           "with '$'; e.g. 'gearwatch'")
    return prefix


def check_subscription(fields: dict[str, Any], policy: OutboundPolicy) -> dict[str, Any]:
    """The fields of a new subscription as stored, or 422 naming the bad one."""
    channel = fields.get("channel")
    if channel not in CHANNELS:
        raise InvalidInput(f"channel={channel!r} is unknown: choose one of {', '.join(CHANNELS)}")
    level = fields.get("min_level", "alert")
    if level not in LEVELS:
        raise InvalidInput(f"min_level={level!r}: choose one of {', '.join(LEVELS)}")
    kinds = fields.get("kinds")
    if kinds is not None:
        bad = [k for k in kinds if k not in EVENT_KINDS]
        if bad or not kinds:
            raise InvalidInput(f"kinds={kinds!r}: give event kinds out of {', '.join(EVENT_KINDS)} (or null for all)")
        kinds = sorted(set(kinds), key=EVENT_KINDS.index)
    secret = fields.get("secret")
    if secret is not None and channel != "webhook":
        raise InvalidInput(f"secret is for webhooks only, not channel={channel!r}")
    return {"path": check_path(fields.get("path", "")), "min_level": level, "kinds": kinds, "channel": channel,
            "target": check_target(channel, fields.get("target"), policy), "secret": secret}


# -- the API's operations ---------------------------------------------------------------------------
def subscription_public(sub: Subscription) -> dict[str, Any]:
    return {"id": sub.id, "path": sub.path, "min_level": sub.min_level, "kinds": sub.kinds, "channel": sub.channel,
            "target": sub.target, "has_secret": bool(sub.secret), "created_by": sub.created_by,
            "created_at": sub.created_at.isoformat(), "outbound_refused": sub.outbound_refused is not None,
            "outbound_refused_reason": sub.outbound_refused}


def create_subscription(s: Session, fields: dict[str, Any], by: str | None = None, *,
                        policy: OutboundPolicy) -> dict[str, Any]:
    sub = Subscription(**check_subscription(fields, policy), created_by=by, created_at=datetime.now(timezone.utc))
    s.add(sub)
    s.commit()
    return subscription_public(sub)


def list_subscriptions(s: Session, *, outbound_refused: bool | None = None) -> list[dict[str, Any]]:
    """Every subscription; ``outbound_refused``: only those whose target the outbound policy
    refuses (True) or admits (False)."""
    q = select(Subscription).order_by(Subscription.id)
    if outbound_refused is not None:
        q = q.where(Subscription.outbound_refused.is_not(None) if outbound_refused
                    else Subscription.outbound_refused.is_(None))
    return [subscription_public(sub) for sub in s.scalars(q)]


def get_subscription(s: Session, sub_id: int) -> dict[str, Any]:
    return subscription_public(get_or_404(s, Subscription, sub_id))


def delete_subscription(s: Session, sub_id: int) -> None:
    """Delete a subscription; its waiting deliveries are given up (the delivery log stays)."""
    sub = get_or_404(s, Subscription, sub_id)
    abandon_waiting(s, f"subscription {sub_id} was deleted", subscription_id=sub_id)
    s.delete(sub)
    s.commit()


def delivery_public(m: OutboxMessage) -> dict[str, Any]:
    status = "delivered" if m.delivered_at else "abandoned" if m.abandoned_at else "pending"
    iso = lambda t: None if t is None else t.isoformat()  # noqa: E731
    return {"id": m.id, "event_id": m.event_id, "channel": m.channel, "target": m.target, "status": status,
            "attempts": m.attempts, "last_error": m.last_error, "created_at": iso(m.created_at),
            "next_attempt_at": None if status != "pending" else iso(m.next_attempt_at),
            "delivered_at": iso(m.delivered_at), "abandoned_at": iso(m.abandoned_at)}


def list_deliveries(s: Session, sub_id: int, *, limit: int = 100, offset: int = 0) -> dict[str, Any]:
    """A subscription's deliveries, newest first, with attempts and the last error."""
    get_or_404(s, Subscription, sub_id)
    o = OutboxMessage
    count = s.scalar(select(func.count()).where(o.subscription_id == sub_id)) or 0
    rows = s.scalars(select(o).where(o.subscription_id == sub_id).order_by(o.id.desc()).limit(limit).offset(offset))
    return {"data": [delivery_public(m) for m in rows], "count": int(count)}


# -- fan-out ----------------------------------------------------------------------------------------
def topic_base(prefix: str, asset: Asset) -> str:
    """``<prefix>/<path>/<asset_id>`` (``<prefix>/<asset_id>`` at the root)."""
    return "/".join(p for p in (prefix, asset.path, str(asset.id)) if p)


def _reaches(sub: Subscription, kind: str, level: str | None) -> bool:
    if sub.kinds is not None and kind not in sub.kinds:
        return False
    return level in LEVELS and LEVELS.index(level) >= LEVELS.index(sub.min_level)


def _interval(s: Session, metric: str, record_id: int | None) -> list[float] | None:
    """The 95 % interval of the metric at the event's record, when its analysis has one."""
    if record_id is None:
        return None
    metrics = s.scalar(select(Analysis.metrics).where(Analysis.record_id == record_id))
    triple = (metrics or {}).get(metric)
    if not triple or len(triple) < 3 or triple[1] is None or triple[2] is None:
        return None
    return [triple[1], triple[2]]


def state_payload(s: Session, asset: Asset, event: AlarmEvent) -> dict[str, Any]:
    """The asset's current state as of ``event``: its newest analysis's wear state and the highest
    level of its standing alarms (open and not shelved past now), with the open alarms."""
    latest = s.execute(select(Analysis.state, Analysis.wear_depth_um, Analysis.wear_lo_um, Analysis.wear_hi_um,
                              Analysis.recorded_at).where(Analysis.asset_id == asset.id)
                       .order_by(Analysis.recorded_at.desc(), Analysis.id.desc()).limit(1)).first()
    now = datetime.now(timezone.utc)
    alarms = s.scalars(select(Alarm).where(Alarm.asset_id == asset.id, Alarm.state != "cleared")
                       .order_by(Alarm.id)).all()
    standing = [a.level for a in alarms
                if a.state != "shelved" or (a.shelved_until is not None and a.shelved_until <= now)]
    return {"asset_id": asset.id, "asset": asset.name, "path": asset.path,
            "state": None if latest is None else latest.state,
            "wear_depth_um": None if latest is None else latest.wear_depth_um,
            "wear_ci95_um": None if latest is None else [latest.wear_lo_um, latest.wear_hi_um],
            "last_record_at": None if latest is None else latest.recorded_at.isoformat(),
            "alarm_level": "danger" if "danger" in standing else "alert" if standing else None,
            "alarms": [{"id": a.id, "rule": a.rule, "level": a.level, "state": a.state} for a in alarms],
            "event_id": event.id, "at": event.at.isoformat()}


def on_event(s: Session, asset: Asset, alarm: Alarm, event: AlarmEvent, event_json: dict[str, Any],
             alarm_json: dict[str, Any]) -> int:
    """Write the outbox rows of a new event (flushed, so it has its id) for every subscription it
    reaches, in the caller's transaction; the number of rows written."""
    subs = [sub for sub in s.scalars(select(Subscription).order_by(Subscription.id)) if under(asset.path, sub.path)]
    if not subs:
        return 0
    notice = {"event": event_json, "alarm": alarm_json,
              "asset": {"id": asset.id, "name": asset.name, "path": asset.path},
              "interval": _interval(s, alarm.metric, event.record_id)}
    state: dict[str, Any] | None = None
    written = 0
    for sub in subs:
        if _reaches(sub, event.kind, event.level):
            target = topic_base(sub.target, asset) + "/events" if sub.channel == "mqtt" else sub.target
            enqueue(s, sub.channel, target, {**notice, "subscription_id": sub.id}, subscription_id=sub.id,
                    event_id=event.id)
            written += 1
        if sub.channel == "mqtt":
            state = state or state_payload(s, asset, event)
            topic = topic_base(sub.target, asset) + "/state"
            o = OutboxMessage
            s.execute(update(o).where(o.channel == "mqtt", o.target == topic, o.delivered_at.is_(None),
                                      o.abandoned_at.is_(None))
                      .values(abandoned_at=datetime.now(timezone.utc), last_error=f"superseded by event {event.id}"))
            enqueue(s, "mqtt", topic, state, subscription_id=sub.id, event_id=event.id)
            written += 1
    return written

"""The outbox: notifications written in the same transaction as what they announce, delivered
afterwards, at least once, by whichever process drains it (the scheduler today).

A row names its ``channel`` (the sender: ``webhook``, ``email``, ``mqtt``: ``service.notify.channels``), its
``target`` (the channel's address: a URL, an address, a topic) and its ``payload`` (JSON, sent byte for byte the same on
every attempt, with the row's id as the delivery id, so a receiver can deduplicate). A drainer
claims a due row with one conditional UPDATE (``claimed_until`` moved into the future where it is
past or unset: plain SQL, the same on SQLite and PostgreSQL), so of several drainers exactly one
delivers it; then marks it delivered, or schedules the next attempt with exponential backoff
(``GEARWATCH_OUTBOX_BACKOFF_S``, doubled per attempt up to ``MAX_BACKOFF_S``), or gives it up after
``MAX_ATTEMPTS`` (``abandoned_at``, with the last error kept). Everything is in the database, so a
drainer killed during its backoff or in the middle of a delivery loses nothing: the next one
delivers what is due (a delivery cut short after the receiver had it is sent again, with the same
id and payload).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Any

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session, sessionmaker

from db.models import OutboxMessage, ReportSchedule, Subscription

from service.errors import ServiceError
from service.notify.outbound import TIMEOUT_S

log = logging.getLogger("gearwatch.outbox")

DELIVERY_HEADER = "X-Gearwatch-Delivery"
SIGNATURE_HEADER = "X-Gearwatch-Signature"
#: A claimed row is another drainer's again after this (a drainer killed mid-delivery); longer
#: than any one delivery takes.
CLAIM_LEASE_S = 6 * TIMEOUT_S
MAX_ATTEMPTS = 20
#: With the default 30 s first backoff: 7 attempts within an hour, then one an hour (~14 h in all).
MAX_BACKOFF_S = 3600.0
#: Rows one drain claims at most (the next drain goes on).
DRAIN_BATCH = 100


class DeliveryFailed(ServiceError):
    """One attempt of a delivery failed; the message says why (kept as the row's ``last_error``).
    ``server_down``: the server was not reached at all (refused, timed out), so the drain leaves the
    rest of that server's messages for the next drain instead of waiting out each of them."""

    def __init__(self, message: str, *, server_down: bool = False) -> None:
        super().__init__(message)
        self.server_down = server_down


#: The channels a message may name (their senders: ``service.notify.channels.senders``).
CHANNELS = ("webhook", "email", "mqtt")


@dataclass(frozen=True, slots=True)
class Delivery:
    """One attempt's view of a message: what a sender needs. ``body`` is the same bytes on every
    attempt; ``secret`` signs a webhook: its subscription's or its report schedule's (None: unsigned)."""

    id: int
    channel: str
    target: str
    body: bytes
    created_at: datetime
    secret: str | None = None
    subscription_id: int | None = None


#: A channel's sender: delivers one message, or raises :class:`DeliveryFailed`. A sender may have
#: ``server_of(target) -> str`` (by default the target itself): after a ``server_down`` failure the
#: drain leaves the rest of that server's messages for the next drain.
Sender = Callable[[Delivery], None]


def signature(secret: str, body: bytes) -> str:
    """``X-Gearwatch-Signature``: ``sha256=`` and the hex HMAC-SHA256 of the body keyed by the secret."""
    return "sha256=" + hmac.new(secret.encode(), body, hashlib.sha256).hexdigest()


def body_of(payload: dict[str, Any]) -> bytes:
    """The bytes sent for a payload: canonical JSON, so every attempt sends the same."""
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), default=str).encode()


def enqueue(s: Session, channel: str, target: str, payload: dict[str, Any], *, subscription_id: int | None = None,
            event_id: int | None = None, schedule_id: int | None = None) -> OutboxMessage:
    """Add a notification to the session's transaction (it is sent once that commits)."""
    if channel not in CHANNELS:
        raise ServiceError(f"outbox channel {channel!r} is unknown; channels: {', '.join(CHANNELS)}")
    msg = OutboxMessage(channel=channel, target=target, payload=payload, attempts=0,
                        next_attempt_at=datetime.now(timezone.utc), subscription_id=subscription_id,
                        event_id=event_id, schedule_id=schedule_id)
    s.add(msg)
    return msg


def abandon_waiting(s: Session, reason: str, *, subscription_id: int | None = None,
                    schedule_id: int | None = None) -> None:
    """Give up the messages still waiting of a subscription or a report schedule being deleted (in
    the caller's transaction): their secret goes with it, and the delivery log stays."""
    o = OutboxMessage
    of = o.subscription_id == subscription_id if subscription_id is not None else o.schedule_id == schedule_id
    s.execute(update(o).where(of, o.delivered_at.is_(None), o.abandoned_at.is_(None))
              .values(abandoned_at=datetime.now(timezone.utc), last_error=reason))


@dataclass(frozen=True, slots=True)
class Drained:
    """What one drain did: deliveries made, attempts failed (to be retried), messages given up."""

    delivered: int
    failed: int
    abandoned: int


class Outbox:
    """Drains the outbox of one database with the given senders (one per channel)."""

    def __init__(self, sessions: sessionmaker[Session], backoff_s: float = 30.0, *,
                 senders: Mapping[str, Sender], claim_lease_s: float = CLAIM_LEASE_S) -> None:
        self.sessions = sessions
        self.backoff_s = backoff_s
        self.senders = senders
        self.claim_lease_s = claim_lease_s

    def backoff(self, attempts: int) -> timedelta:
        """The wait after the ``attempts``-th failed attempt."""
        return timedelta(seconds=min(self.backoff_s * 2 ** (attempts - 1), MAX_BACKOFF_S))

    def drain(self) -> Drained:
        """Deliver every due message this drainer can claim: each channel in a thread of its own, so
        a channel whose server is down or slow never holds up another."""
        now = datetime.now(timezone.utc)
        o = OutboxMessage
        with self.sessions() as s:
            due = s.execute(select(o.id, o.channel, o.target).where(
                o.delivered_at.is_(None), o.abandoned_at.is_(None), o.next_attempt_at <= now,
                o.channel.in_(list(self.senders)), or_(o.claimed_until.is_(None), o.claimed_until < now))
                .order_by(o.next_attempt_at, o.id).limit(DRAIN_BATCH)).all()
        by_channel: dict[str, list[tuple[int, str]]] = {}
        for msg_id, channel, target in due:
            by_channel.setdefault(channel, []).append((msg_id, target))
        if len(by_channel) <= 1:
            results = [self._drain_channel(ch, ids) for ch, ids in by_channel.items()]
        else:
            with ThreadPoolExecutor(len(by_channel), thread_name_prefix="outbox") as pool:
                results = list(pool.map(lambda item: self._drain_channel(*item), by_channel.items()))
        return Drained(*(sum(r[i] for r in results) for i in range(3)))

    def _drain_channel(self, channel: str, due: list[tuple[int, str]]) -> tuple[int, int, int]:
        sender = self.senders[channel]
        server_of = getattr(sender, "server_of", lambda target: target)
        down: set[str] = set()  # servers that failed in this drain: their other messages wait for the next
        delivered = failed = abandoned = 0
        for msg_id, target in due:
            if server_of(target) in down:
                continue
            msg = self._claim(msg_id)
            if msg is None:
                continue  # another drainer has it
            try:
                sender(self._delivery(msg))
            except DeliveryFailed as exc:
                if exc.server_down:
                    down.add(server_of(msg.target))
                gave_up = msg.attempts >= MAX_ATTEMPTS
                self._finish(msg.id, last_error=str(exc)[:2000], abandoned=gave_up,
                             next_attempt_at=datetime.now(timezone.utc) + self.backoff(msg.attempts))
                log.log(logging.ERROR if gave_up else logging.WARNING, "%s delivery %d attempt %d failed%s: %s",
                        msg.channel, msg.id, msg.attempts, ", given up" if gave_up else "", exc)
                abandoned += gave_up
                failed += not gave_up
            else:
                self._finish(msg.id, delivered=True)
                delivered += 1
        return delivered, failed, abandoned

    def _delivery(self, msg: OutboxMessage) -> Delivery:
        secret = None
        if msg.subscription_id is not None or msg.schedule_id is not None:
            with self.sessions() as s:
                secret = s.scalar(select(Subscription.secret).where(Subscription.id == msg.subscription_id)
                                  if msg.subscription_id is not None else
                                  select(ReportSchedule.secret).where(ReportSchedule.id == msg.schedule_id))
        return Delivery(msg.id, msg.channel, msg.target, body_of(msg.payload), msg.created_at, secret,
                        msg.subscription_id)

    def _claim(self, msg_id: int) -> OutboxMessage | None:
        """Claim one message for one attempt (counted now, so a drainer killed mid-attempt counts
        it); None when another drainer claimed it first or it is no longer pending."""
        now = datetime.now(timezone.utc)
        o = OutboxMessage
        with self.sessions() as s:
            claimed = s.execute(update(o).where(o.id == msg_id, o.delivered_at.is_(None), o.abandoned_at.is_(None),
                                                or_(o.claimed_until.is_(None), o.claimed_until < now))
                                .values(claimed_until=now + timedelta(seconds=self.claim_lease_s),
                                                        attempts=o.attempts + 1)
                                ).rowcount == 1
            s.commit()
            return s.get(o, msg_id) if claimed else None

    def _finish(self, msg_id: int, *, delivered: bool = False, abandoned: bool = False, last_error: str | None = None,
                next_attempt_at: datetime | None = None) -> None:
        now = datetime.now(timezone.utc)
        values: dict[str, Any] = {"claimed_until": None, "last_error": last_error}
        if delivered:
            values["delivered_at"] = now
        elif abandoned:
            values["abandoned_at"] = now
        else:
            values["next_attempt_at"] = next_attempt_at
        with self.sessions() as s:
            s.execute(update(OutboxMessage).where(OutboxMessage.id == msg_id).values(**values))
            s.commit()

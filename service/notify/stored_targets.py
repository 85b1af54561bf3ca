"""The webhook targets already stored, checked against the outbound policy at the service's start.

Targets saved before the policy existed, or before the operator narrowed ``GEARWATCH_OUTBOUND_ALLOW``,
may point where the policy now refuses to send. They are kept (deleting a subscription or a
schedule is its owner's decision), marked with the reason (``outbound_refused``, shown in their
answers and a filter of their lists) and logged, so an admin finds them; nothing is delivered to
them, as every delivery is checked again (``service.notify.outbound``). A target the policy admits
again, or one changed through the API, loses its mark.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from db.models import ReportSchedule, Subscription

from service.errors import InvalidInput
from service.notify.outbound import NOT_HTTP, OutboundPolicy, OutboundRefused, Unresolved

log = logging.getLogger("gearwatch.outbound")


@dataclass(frozen=True, slots=True)
class Refused:
    """The ids of the subscriptions and report schedules whose webhook target the policy refuses."""

    subscriptions: tuple[int, ...]
    schedules: tuple[int, ...]


def _refusal(policy: OutboundPolicy, url: str, previous: str | None) -> str | None:
    """Why ``policy`` refuses ``url``; a host that does not resolve now keeps its previous mark."""
    try:
        policy.check(url)
    except OutboundRefused as exc:
        return exc.reason
    except InvalidInput:
        return NOT_HTTP
    except Unresolved:
        return previous
    return None


def recheck(s: Session, policy: OutboundPolicy) -> Refused:
    """Mark (and unmark) the stored webhook targets by ``policy``, commit, and log those refused."""
    subs: list[int] = []
    for sub in s.scalars(select(Subscription).where(Subscription.channel == "webhook").order_by(Subscription.id)):
        sub.outbound_refused = _refusal(policy, sub.target, sub.outbound_refused)
        if sub.outbound_refused is not None:
            subs.append(sub.id)
    schedules: list[int] = []
    for sched in s.scalars(select(ReportSchedule).where(ReportSchedule.webhook_url.is_not(None))
                           .order_by(ReportSchedule.id)):
        sched.outbound_refused = _refusal(policy, sched.webhook_url or "", sched.outbound_refused)
        if sched.outbound_refused is not None:
            schedules.append(sched.id)
    s.commit()
    if subs or schedules:
        log.warning("the outbound policy refuses the webhook targets of subscriptions %s and report schedules %s: "
                    "kept and marked outbound_refused (GET /api/v1/subscriptions?outbound_refused=true, "
                    "/api/v1/report-schedules?outbound_refused=true), nothing is sent to them until "
                    "GEARWATCH_OUTBOUND_ALLOW admits them or their targets change",
                    list(subs) or "none", list(schedules) or "none")
    return Refused(tuple(subs), tuple(schedules))

"""Subscriptions to alarm events (admin scope): create, list, read, delete, and each one's delivery
log. The logic is :mod:`service.notify.subscriptions`."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Query, Response
from pydantic import BaseModel, ConfigDict, Field

from service.notify import subscriptions as notifications
from service.api.deps import CallerDep, OutboundDep, SessionDep, scope
from service.fleet.hierarchy import check_path
from service.access.principal import Principal
from service.params import DbInt

router = APIRouter(prefix="/api/v1", tags=["subscriptions"], dependencies=[scope("admin")])


class SubscriptionCreate(BaseModel):
    """Checked by ``service.notify.subscriptions.check_subscription`` (422 naming the field)."""

    model_config = ConfigDict(extra="forbid")
    path: str = Field(default="", max_length=500, description="the subtree whose events it hears; '' is every asset")
    min_level: str = Field(default="alert", description="'alert' (alert and danger) or 'danger'")
    kinds: list[str] | None = Field(default=None, max_length=5, description="event kinds (raised, escalated, "
                                    "acknowledged, shelved, cleared); null: all")
    channel: str = Field(description="'webhook', 'email' or 'mqtt'")
    target: str = Field(max_length=500, description="a URL (webhook: http or https, no credentials, to an address "
                        "the outbound policy admits), an e-mail address, or an MQTT topic prefix (no '#' or '+')")
    secret: str | None = Field(default=None, min_length=16, max_length=500, description="webhook only, write-only: "
                               "signs each body, X-Gearwatch-Signature: sha256=<hex HMAC-SHA256>")


class SubscriptionPublic(BaseModel):
    id: int
    path: str
    min_level: str
    kinds: list[str] | None
    channel: str
    target: str
    has_secret: bool
    created_by: str | None
    created_at: datetime
    outbound_refused: bool = Field(description="the outbound policy refuses the webhook's target (found at the "
                                   "service's start): nothing is delivered to it until the policy allows it")
    outbound_refused_reason: str | None = Field(description="why, when refused")


class SubscriptionsPublic(BaseModel):
    data: list[SubscriptionPublic]
    count: int


class DeliveryPublic(BaseModel):
    id: int = Field(description="the delivery id (X-Gearwatch-Delivery)")
    event_id: int | None
    channel: str
    target: str = Field(description="where it goes: the URL, the address, the MQTT topic")
    status: str = Field(description="pending, delivered or abandoned")
    attempts: int
    last_error: str | None
    created_at: datetime
    next_attempt_at: datetime | None
    delivered_at: datetime | None
    abandoned_at: datetime | None


class DeliveriesPublic(BaseModel):
    data: list[DeliveryPublic]
    count: int


@router.post("/subscriptions", status_code=201, response_model=SubscriptionPublic, operation_id="createSubscription")
def create_subscription(body: SubscriptionCreate, session: SessionDep, policy: OutboundDep,
                        who: Annotated[Principal, scope("admin")]) -> Any:
    """Subscribe a channel to the alarm events of a subtree; the secret is never shown again. A
    webhook target the outbound policy refuses is a 422. The caller must be an admin of the subtree."""
    who.require_at(check_path(body.path), "admin", "a subscription")
    return notifications.create_subscription(session, body.model_dump(), who.name, policy=policy)


@router.get("/subscriptions", response_model=SubscriptionsPublic, operation_id="listSubscriptions")
def list_subscriptions(session: SessionDep, who: CallerDep, outbound_refused: Annotated[bool | None, Query(
        description="true: only those whose target the outbound policy refuses; false: the others")] = None) -> Any:
    data = [sub for sub in notifications.list_subscriptions(session, outbound_refused=outbound_refused)
            if who.role_on(sub["path"]) == "admin"]
    return {"data": data, "count": len(data)}


@router.get("/subscriptions/{subscription_id}", response_model=SubscriptionPublic, operation_id="getSubscription")
def get_subscription(subscription_id: DbInt, session: SessionDep) -> Any:
    return notifications.get_subscription(session, subscription_id)


@router.delete("/subscriptions/{subscription_id}", status_code=204, operation_id="deleteSubscription")
def delete_subscription(subscription_id: DbInt, session: SessionDep) -> Response:
    """Delete a subscription; its deliveries still waiting are given up."""
    notifications.delete_subscription(session, subscription_id)
    return Response(status_code=204)


@router.get("/subscriptions/{subscription_id}/deliveries", response_model=DeliveriesPublic,
            operation_id="listSubscriptionDeliveries")
def list_deliveries(subscription_id: DbInt, session: SessionDep, limit: Annotated[DbInt, Query(ge=1, le=1000)] = 100,
                    offset: Annotated[DbInt, Query(ge=0)] = 0) -> Any:
    """The subscription's deliveries, newest first: status, attempts and the last error."""
    return notifications.list_deliveries(session, subscription_id, limit=limit, offset=offset)

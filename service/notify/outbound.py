"""The outbound policy: the one way the service sends an HTTP request to a target that a user of the
API gave it (a subscription's webhook, a report schedule's ``webhook_url``). Those targets come from
admin and write keys, so without a policy they would reach what only the service's host can reach:
the cloud's instance metadata at 169.254.169.254, the database and broker on loopback, the plant's
private network (server-side request forgery).

A target is an ``http://`` or ``https://`` URL without credentials. Its host is resolved
(``socket.getaddrinfo``, which also reads the decimal, octal and hex forms of an IPv4 address such as
``http://2130706433/``) and **every** address it resolves to is checked, when the target is saved
(:meth:`OutboundPolicy.check`: a 422 naming the policy) and again at each delivery
(:meth:`OutboundPolicy.post`). The request then goes to an address that was checked, never through a
second lookup that DNS could answer differently (rebinding): the connection is made to the IP, the
original ``Host`` header is sent, and for ``https`` the host name is the TLS server name (SNI) and
the name the certificate is checked against. Redirects are not followed (the receiver's 3xx is a
failed delivery), no proxy from the environment is used.

Refused unless allowed: every address that is not globally routable (loopback, link-local,
unspecified, multicast, reserved, private, shared CGNAT space, documentation and benchmarking
ranges, unique-local IPv6, ...) and the IPv6 forms that carry an IPv4 address (mapped, compatible,
NAT64, 6to4, Teredo), through which a refused IPv4 address could be reached. ``GEARWATCH_OUTBOUND_ALLOW``
(comma-separated CIDRs and host names, set by the operator in the environment, never by the API)
opens exactly those: an address inside one of its networks, or a target whose host is one of its names.

A failed request is told in coarse classes only (:data:`FailureKind`), never with the socket's
error text: a delivery log that said "connection refused" on one port and "HTTP 401" on another
would let its reader scan the service's network through it.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import re
import socket
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Literal
from urllib.parse import urlsplit

import httpx

from service.errors import InvalidInput, ServiceError

log = logging.getLogger("gearwatch.outbound")

IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address
IPNetwork = ipaddress.IPv4Network | ipaddress.IPv6Network

#: How a request failed: the policy refused its target (before any connection), no connection or
#: no answer, no answer in time, an answer other than 2xx (with its status code).
FailureKind = Literal["refused_by_policy", "unreachable", "timeout", "http_status"]

SETTING = "GEARWATCH_OUTBOUND_ALLOW"
TIMEOUT_S = 10.0
#: The whole request's deadline, in per-read timeouts: each read of a trickling answer may keep
#: within the timeout, so the request as a whole is bounded too (the outbox's claim lease is longer).
DEADLINE_FACTOR = 3.0
#: why a stored target that is no http(s) URL with a host is refused (the API never saves one)
NOT_HTTP = "not an http or https URL with a host"
_DEFAULT_PORTS = {"http": 80, "https": 443}
_HOST_NAME = re.compile(r"[a-z0-9_](?:[a-z0-9_-]{0,62})(?:\.[a-z0-9_](?:[a-z0-9_-]{0,62}))*\.?")


def _nets(*cidrs: str) -> tuple[IPNetwork, ...]:
    return tuple(ipaddress.ip_network(c) for c in cidrs)


#: The refused ranges, each with what a refusal calls them (RFC 6890's special-purpose registries,
#: IANA's IPv4 and IPv6 ones); the first that holds an address names it. Anything else that Python
#: does not call global is refused too ("not globally routable").
REFUSED: tuple[tuple[str, tuple[IPNetwork, ...]], ...] = (
    ("an unspecified address", _nets("0.0.0.0/8", "::/128")),
    ("a loopback address", _nets("127.0.0.0/8", "::1/128")),
    ("a private address (RFC 1918)", _nets("10.0.0.0/8", "172.16.0.0/12", "192.168.0.0/16")),
    ("a shared CGNAT address (RFC 6598)", _nets("100.64.0.0/10")),
    ("a link-local address", _nets("169.254.0.0/16", "fe80::/10")),
    ("an IETF protocol address", _nets("192.0.0.0/24", "2001::/23")),
    ("a documentation address", _nets("192.0.2.0/24", "198.51.100.0/24", "203.0.113.0/24", "2001:db8::/32")),
    ("a benchmarking address", _nets("198.18.0.0/15")),
    ("a multicast address", _nets("224.0.0.0/4", "ff00::/8")),
    ("a reserved address", _nets("240.0.0.0/4", "fec0::/10", "100::/64")),
    ("a unique-local address (ULA)", _nets("fc00::/7")),
    ("an IPv4-mapped IPv6 address", _nets("::ffff:0:0/96", "::ffff:0:0:0/96")),
    ("an IPv4-compatible IPv6 address", _nets("::/96")),
    ("a NAT64 address", _nets("64:ff9b::/96", "64:ff9b:1::/48")),
    ("a 6to4 address", _nets("2002::/16")),
)


def refusal(addr: IPAddress) -> str | None:
    """What the policy refuses ``addr`` as ("a loopback address": the words of :data:`REFUSED`);
    None when it is globally routable."""
    plain = addr if not isinstance(addr, ipaddress.IPv6Address) or addr.scope_id is None \
        else ipaddress.IPv6Address(addr.compressed.split("%")[0])
    for words, nets in REFUSED:
        if any(plain.version == n.version and plain in n for n in nets):
            return words
    return None if plain.is_global else "an address that is not globally routable"


class OutboundRefused(InvalidInput):
    """A target the outbound policy refuses (422 when it is being saved); ``reason`` says why in
    words with no address in them."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


class Unresolved(ServiceError):
    """The target's host does not resolve (now): nothing to check, nothing to connect to."""


class OutboundFailed(ServiceError):
    """A request that failed, by :data:`FailureKind` (and the status of an ``http_status``); the
    message is just that, e.g. ``http_status 302``, ``unreachable``,
    ``refused_by_policy: a loopback address``."""

    def __init__(self, kind: FailureKind, *, status: int | None = None, reason: str | None = None) -> None:
        text = f"{kind} {status}" if status is not None else f"{kind}: {reason}" if reason else kind
        super().__init__(text)
        self.kind, self.status = kind, status


@dataclass(frozen=True, slots=True)
class Target:
    """A target URL's parts and (once the policy admitted it) the addresses checked, in the resolver's order."""

    url: str
    scheme: str
    host: str
    port: int
    #: the URL's path and query as sent ("/" for none); the fragment is the client's own
    path: str
    #: the ``Host`` header: the host (IDNA-encoded, IPv6 in brackets) and the port when the URL gave one
    host_header: str
    addresses: tuple[IPAddress, ...]


def _shown(url: str) -> str:
    """``url`` for a message: credentials in it masked (the answer is logged by proxies)."""
    return re.sub(r"^([A-Za-z][A-Za-z0-9+.-]*://)[^/?#]*@", r"\1***@", url)


def _allow_list(text: str) -> tuple[tuple[IPNetwork, ...], frozenset[str]]:
    nets: list[IPNetwork] = []
    names: set[str] = set()
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            continue
        try:
            nets.append(ipaddress.ip_network(entry, strict=False))
            continue
        except ValueError:
            pass
        name = entry.lower().rstrip(".")
        if not _HOST_NAME.fullmatch(name):
            raise ServiceError(f"{SETTING}: {entry!r} is neither a CIDR (e.g. '10.20.0.0/16', 'fd00:1::/64') "
                               "nor a host name (e.g. 'hooks.plant.internal')")
        names.add(name)
    return tuple(nets), frozenset(names)


def parse_target(url: str, *, field: str = "url") -> Target:
    """The parts of ``url`` (no addresses yet); :class:`InvalidInput` (422) naming ``field`` when it
    is no http(s) URL with a host, :class:`OutboundRefused` when it carries credentials."""
    example = "e.g. 'https://ops.example.com/gearwatch-hook'"
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:
        parts, port = None, None
    if parts is None or parts.scheme not in _DEFAULT_PORTS or not parts.hostname \
            or any(c.isspace() or ord(c) < 32 or c == "\\" for c in url) or port == 0:
        raise InvalidInput(f"{field}={_shown(url)!r} is not an http:// or https:// URL with a host (the outbound "
                           f"policy sends to http and https only), {example}")
    if "@" in parts.netloc:
        raise OutboundRefused(f"{field}={_shown(url)!r} is refused by the outbound policy: a URL with credentials "
                              "(user:password@) is not sent; give the URL without them (a webhook is signed "
                              "with its secret instead)", "credentials in the URL")
    host = parts.hostname.rstrip(".") if ":" not in parts.hostname else parts.hostname
    if ":" in host:
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise InvalidInput(f"{field}={_shown(url)!r}: [{host}] is not an IPv6 address, {example}") from None
        header_host = f"[{host}]"
    else:
        try:
            header_host = host.encode("idna").decode("ascii").lower()
        except UnicodeError:
            header_host = ""
        if not _HOST_NAME.fullmatch(header_host):
            raise InvalidInput(f"{field}={_shown(url)!r}: {host!r} is not a host name, {example}")
        host = header_host
    path = (parts.path or "/") + (f"?{parts.query}" if parts.query else "")
    return Target(url, parts.scheme, host, port or _DEFAULT_PORTS[parts.scheme], path,
                  header_host + (f":{port}" if port is not None else ""), ())


@dataclass(frozen=True, slots=True)
class OutboundPolicy:
    """What outbound requests may reach beyond the globally routable addresses: ``networks`` and
    ``hosts`` (lower-case names) of ``GEARWATCH_OUTBOUND_ALLOW``. The default refuses every
    address of :data:`REFUSED`."""

    networks: tuple[IPNetwork, ...] = ()
    hosts: frozenset[str] = frozenset()

    @classmethod
    def parse(cls, allow: str) -> OutboundPolicy:
        """The policy of an allow list (``"10.20.0.0/16, hooks.plant.internal"``); a
        :class:`ServiceError` quoting an entry that is neither a CIDR nor a host name."""
        nets, names = _allow_list(allow)
        return cls(nets, names)

    def allows(self, addr: IPAddress) -> bool:
        """Whether a request may go to ``addr``: globally routable, or in an allowed network."""
        return any(addr.version == n.version and addr in n for n in self.networks) or refusal(addr) is None

    # -- checking -------------------------------------------------------------------------------
    def check(self, url: str, *, field: str = "url") -> Target:
        """The target of ``url`` with its host resolved and every address checked;
        :class:`InvalidInput` / :class:`OutboundRefused` (422, naming ``field`` and the policy), or
        :class:`Unresolved` when the host does not resolve."""
        target = parse_target(url, field=field)
        host = target.host
        try:
            infos = socket.getaddrinfo(host, target.port, type=socket.SOCK_STREAM)
        except (OSError, UnicodeError):
            raise Unresolved(f"{field}: the host {host!r} does not resolve") from None
        addresses = tuple(dict.fromkeys(ipaddress.ip_address(str(info[4][0])) for info in infos))
        if host not in self.hosts:
            literal = _is_literal(host)
            for addr in addresses:
                if not self.allows(addr):
                    words = refusal(addr) or ""
                    said = f"{host} is {words}" if literal else f"{host} resolves to {words}"
                    raise OutboundRefused(f"{field}={_shown(url)!r} is refused by the outbound policy: {said}; "
                                          f"the operator may open it with {SETTING} (CIDRs and host names)", words)
        return replace(target, addresses=addresses)

    def admit(self, url: str, *, field: str = "url") -> str:
        """``url`` as stored when the policy admits it now (:meth:`check`); a host that does not
        resolve yet is taken, as each delivery checks it again."""
        try:
            self.check(url, field=field)
        except Unresolved:
            pass
        return url

    # -- sending --------------------------------------------------------------------------------
    def post(self, url: str, body: bytes, headers: Mapping[str, str], *, timeout_s: float = TIMEOUT_S) -> int:
        """POST ``body`` to ``url`` after :meth:`check`, to an address that was checked; the 2xx
        status, or :class:`OutboundFailed` (no redirect is followed: a 3xx is ``http_status``)."""
        try:
            target = self.check(url)
        except OutboundRefused as exc:
            raise OutboundFailed("refused_by_policy", reason=exc.reason) from None
        except InvalidInput:
            raise OutboundFailed("refused_by_policy", reason=NOT_HTTP) from None
        except Unresolved:
            raise OutboundFailed("unreachable") from None
        try:
            return asyncio.run(asyncio.wait_for(self._send(target, body, headers, timeout_s),
                                                timeout_s * DEADLINE_FACTOR))
        except (TimeoutError, asyncio.TimeoutError):
            raise OutboundFailed("timeout") from None

    @staticmethod
    async def _send(target: Target, body: bytes, headers: Mapping[str, str], timeout_s: float) -> int:
        """The POST itself, address after address of the target (run under the whole request's
        deadline by :meth:`post`: a receiver that sends its answer a byte at a time, each within the
        per-read timeout, is cut off all the same)."""
        sent = {**headers, "Host": target.host_header}
        extensions = {"sni_hostname": target.host} if target.scheme == "https" else {}
        async with httpx.AsyncClient(timeout=timeout_s, follow_redirects=False, trust_env=False) as client:
            for i, addr in enumerate(target.addresses):
                ip = f"[{addr.compressed}]" if addr.version == 6 else addr.compressed
                request = client.build_request("POST", f"{target.scheme}://{ip}:{target.port}{target.path}",
                                               content=body, headers=sent, extensions=extensions)
                try:
                    response = await client.send(request, stream=True)
                except (httpx.ConnectError, httpx.ConnectTimeout) as exc:
                    log.info("POST to %s (%s) did not connect: %r", target.host, addr, exc)
                    if i + 1 < len(target.addresses):
                        continue  # the host's next address, as a resolving client would
                    raise OutboundFailed("timeout" if isinstance(exc, httpx.ConnectTimeout) else "unreachable") from None
                except httpx.TimeoutException:
                    raise OutboundFailed("timeout") from None
                except httpx.HTTPError as exc:
                    log.info("POST to %s (%s) failed: %r", target.host, addr, exc)
                    raise OutboundFailed("unreachable") from None
                await response.aclose()  # the status is the answer; the body is the receiver's business
                if not 200 <= response.status_code < 300:
                    raise OutboundFailed("http_status", status=response.status_code)
                return response.status_code
        raise OutboundFailed("unreachable")  # resolved to no address at all


def _is_literal(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True

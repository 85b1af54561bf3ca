"""Sign-in through an OpenID Connect provider (Microsoft Entra ID, Keycloak, Okta, Google): the
authorization code flow with PKCE, by authlib's client.

:meth:`OidcClient.begin` makes the provider's authorization URL with a fresh ``state``, ``nonce``
and PKCE verifier (S256), which the browser keeps in a signed, short-lived cookie until the
callback; :meth:`OidcClient.finish` checks the state, exchanges the code (with the verifier: a
code intercepted on its way back is useless without it; a code already used is refused by the
provider) and verifies the ID token: its signature by a key of the issuer's JWKS, its issuer,
audience (this client), expiry and nonce (a token issued for another sign-in is refused). The
groups of the token's ``GEARWATCH_OIDC_GROUPS_CLAIM`` map to grants by ``GEARWATCH_OIDC_ROLE_MAP``.
"""

from __future__ import annotations

import threading
from typing import Any

import requests
from authlib.common.security import generate_token
from authlib.integrations.requests_client import OAuth2Session
from authlib.oidc.core import CodeIDToken
from joserfc import jwt
from joserfc.errors import JoseError
from joserfc.jwk import KeySet
from joserfc.jws import JWSRegistry

from service.access.identity import Identity, Pending, SignInRefused, grants_of
from service.errors import ServiceError
from service.settings import Settings

#: seconds a clock may be off between the provider and the service
LEEWAY_S = 60
TIMEOUT_S = 10.0
CALLBACK_PATH = "/auth/oidc/callback"


class OidcClient:
    """The relying party of one provider (``GEARWATCH_OIDC_*``); the provider's metadata and keys
    are fetched on first use and the keys again when a token names a key id not yet known (the
    provider rotated them)."""

    def __init__(self, settings: Settings) -> None:
        if not (settings.oidc_issuer and settings.oidc_client_id):
            raise ServiceError("OpenID Connect needs GEARWATCH_OIDC_ISSUER and GEARWATCH_OIDC_CLIENT_ID")
        self.issuer = settings.oidc_issuer.rstrip("/")
        self.client_id = settings.oidc_client_id
        self.secret = settings.oidc_client_secret.get_secret_value() if settings.oidc_client_secret else None
        self.scopes = settings.oidc_scopes
        self.groups_claim = settings.oidc_groups_claim
        self.role_map = dict(settings.oidc_role_map)
        self.redirect_url = settings.oidc_redirect_url or settings.public_url.rstrip("/") + CALLBACK_PATH
        self._metadata: dict[str, Any] | None = None
        self._keys: dict[str, Any] | None = None
        self._lock = threading.Lock()

    def _session(self) -> OAuth2Session:
        return OAuth2Session(self.client_id, self.secret, scope=self.scopes, redirect_uri=self.redirect_url,
                             code_challenge_method="S256",
                             token_endpoint_auth_method="client_secret_basic" if self.secret else "none")

    def _get(self, url: str) -> dict[str, Any]:
        try:
            response = requests.get(url, timeout=TIMEOUT_S)
            response.raise_for_status()
            return response.json()
        except (requests.RequestException, ValueError) as exc:
            raise SignInRefused(f"the identity provider did not answer {url} ({type(exc).__name__}): "
                                "try again later, or sign in with an API key") from None

    def metadata(self) -> dict[str, Any]:
        with self._lock:
            if self._metadata is None:
                found = self._get(self.issuer + "/.well-known/openid-configuration")
                if found.get("issuer", "").rstrip("/") != self.issuer:
                    raise SignInRefused(f"the provider's metadata names the issuer {found.get('issuer')!r}, "
                                        f"not GEARWATCH_OIDC_ISSUER={self.issuer!r}")
                self._metadata = found
            return self._metadata

    def _key_set(self, refresh: bool = False) -> KeySet:
        """The issuer's signing keys (fetched again with ``refresh``: the provider rotated them)."""
        keys = self._keys
        if keys is None or refresh:
            keys = self._get(self.metadata()["jwks_uri"])
            with self._lock:
                self._keys = keys
        return KeySet.import_key_set(keys)

    def begin(self, next_url: str) -> tuple[str, Pending]:
        """The provider's authorization URL, and what the callback must match."""
        pending = Pending(state=generate_token(32), nonce=generate_token(32), verifier=generate_token(64),
                          next_url=next_url)
        url, _ = self._session().create_authorization_url(
            self.metadata()["authorization_endpoint"], state=pending.state, nonce=pending.nonce,
            code_verifier=pending.verifier)
        return url, pending

    def finish(self, pending: Pending | None, params: dict[str, str]) -> Identity:
        """The identity of a callback's ``params`` (``code``, ``state``, or ``error``): the code
        exchanged and the ID token verified. :class:`SignInRefused` naming the failure."""
        if "error" in params:
            raise SignInRefused(f"the identity provider refused the sign-in: {params['error']} "
                                f"{params.get('error_description', '')}".strip())
        if pending is None or params.get("state") != pending.state:
            raise SignInRefused("the sign-in's state does not match this browser's (an old or forged link): "
                                "start the sign-in again")
        code = params.get("code")
        if not code:
            raise SignInRefused("the identity provider sent no authorization code")
        try:
            token = self._session().fetch_token(self.metadata()["token_endpoint"], code=code,
                                                code_verifier=pending.verifier, timeout=TIMEOUT_S)
        except Exception as exc:  # authlib's OAuthError, or the provider unreachable: nobody signs in
            raise SignInRefused(f"the identity provider refused the authorization code ({exc}): "
                                "start the sign-in again") from None
        if "id_token" not in token:
            raise SignInRefused("the identity provider sent no ID token (is 'openid' among GEARWATCH_OIDC_SCOPES?)")
        claims = self.verify(token["id_token"], pending.nonce, token.get("access_token"))
        name = str(claims.get("preferred_username") or claims.get("email") or claims["sub"])[:200]
        return Identity(self.issuer, str(claims["sub"]), name,
                        grants_of(claims.get(self.groups_claim), self.role_map))

    def verify(self, id_token: str, nonce: str, access_token: str | None = None) -> dict[str, Any]:
        """The claims of ``id_token`` when it is signed by a key of the issuer's JWKS and its
        issuer, audience, expiry and nonce hold (and ``at_hash``, when given, matches the access
        token); :class:`SignInRefused` otherwise."""
        algorithms = self.metadata().get("id_token_signing_alg_values_supported") or ["RS256"]
        registry = JWSRegistry(algorithms=[a for a in algorithms if a != "none"])
        try:
            try:
                decoded = jwt.decode(id_token, self._key_set(), registry=registry)
            except JoseError:  # a key the provider added since: fetch its keys once more
                decoded = jwt.decode(id_token, self._key_set(refresh=True), registry=registry)
            params = {"nonce": nonce, "client_id": self.client_id}
            if access_token:
                params["access_token"] = access_token
            claims = CodeIDToken(decoded.claims, decoded.header, {"iss": {"values": [self.issuer]}}, params)
            claims.validate(leeway=LEEWAY_S)
        except (JoseError, ValueError) as exc:
            raise SignInRefused(f"the ID token is refused ({type(exc).__name__}: {exc})") from None
        return dict(claims)

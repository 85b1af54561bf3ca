"""A real OpenID Connect provider for the sign-in tests: authlib's authorization server (the code
grant with PKCE and the OpenID Connect extension) on Flask, served over HTTP on 127.0.0.1 by
werkzeug in a thread, with its discovery document and JWKS.

It signs in ``user`` without a login form of its own (the tests are about the service, not the
provider's UI). ``mode`` makes it misbehave the way an attacker in the middle or a broken provider
would: its ID token ``tampered`` with after signing, ``expired``, signed by a key not in its JWKS
(``wrong-key``), or carrying another sign-in's nonce (``wrong-nonce``)."""

from __future__ import annotations

import base64
import json
import secrets
import threading
import time
from dataclasses import dataclass, field

from authlib.integrations.flask_oauth2 import AuthorizationServer
from authlib.oauth2.rfc6749 import ClientMixin, grants
from authlib.oauth2.rfc7636 import CodeChallenge
from authlib.oidc.core import UserInfo
from authlib.oidc.core.grants import OpenIDCode
from flask import Flask, jsonify
from joserfc import jwt
from joserfc.jwk import RSAKey
from werkzeug.serving import make_server

SCOPES = "openid profile email"


@dataclass
class Client(ClientMixin):
    client_id: str
    client_secret: str
    redirect_uri: str

    def get_client_id(self) -> str:
        return self.client_id

    def get_default_redirect_uri(self) -> str:
        return self.redirect_uri

    def get_allowed_scope(self, scope: str) -> str:
        return " ".join(s for s in (scope or "").split() if s in SCOPES.split())

    def check_redirect_uri(self, redirect_uri: str) -> bool:
        return redirect_uri == self.redirect_uri

    def check_client_secret(self, client_secret: str) -> bool:
        return secrets.compare_digest(client_secret, self.client_secret)

    def check_endpoint_auth_method(self, method: str, endpoint: str) -> bool:
        return method == "client_secret_basic"

    def check_response_type(self, response_type: str) -> bool:
        return response_type == "code"

    def check_grant_type(self, grant_type: str) -> bool:
        return grant_type == "authorization_code"


@dataclass
class Code:
    code: str
    client_id: str
    redirect_uri: str
    scope: str
    user: dict
    nonce: str | None
    code_challenge: str | None
    code_challenge_method: str | None
    auth_time: int = field(default_factory=lambda: int(time.time()))

    def get_redirect_uri(self) -> str:
        return self.redirect_uri

    def get_scope(self) -> str:
        return self.scope

    def get_nonce(self) -> str | None:
        return self.nonce

    def get_auth_time(self) -> int:
        return self.auth_time

    def get_acr(self) -> None:
        return None

    def get_amr(self) -> None:
        return None


class Provider:
    """The provider; :attr:`issuer` is its URL once :meth:`start` has run."""

    def __init__(self, client_id: str, client_secret: str, redirect_uri: str) -> None:
        self.key = RSAKey.generate_key(2048, parameters={"kid": "signing-1", "use": "sig", "alg": "RS256"})
        # another key under the same kid: a signature the JWKS cannot verify
        self.forger = RSAKey.generate_key(2048, parameters={"kid": "signing-1", "use": "sig", "alg": "RS256"})
        self.client = Client(client_id, client_secret, redirect_uri)
        self.codes: dict[str, Code] = {}
        self.user: dict = {"sub": "u-1", "preferred_username": "tech", "groups": []}
        self.mode = "good"
        self.issuer = ""
        self.token_requests = 0
        self._server = None
        self.app = self._build()

    def _build(self) -> Flask:
        app = Flask("oidc-provider")
        provider = self

        class CodeGrant(grants.AuthorizationCodeGrant):
            TOKEN_ENDPOINT_AUTH_METHODS = ["client_secret_basic"]

            def save_authorization_code(self, code, req):  # noqa: ANN001, ANN202 - authlib's hooks
                provider.codes[code] = Code(code, req.client.client_id, req.payload.redirect_uri, req.scope,
                                            dict(req.user), req.payload.data.get("nonce"),
                                            req.payload.data.get("code_challenge"),
                                            req.payload.data.get("code_challenge_method"))

            def query_authorization_code(self, code, client):  # noqa: ANN001, ANN202
                found = provider.codes.get(code)
                return found if found is not None and found.client_id == client.client_id else None

            def delete_authorization_code(self, authorization_code):  # noqa: ANN001, ANN202
                provider.codes.pop(authorization_code.code, None)  # a code is good once

            def authenticate_user(self, authorization_code):  # noqa: ANN001, ANN202
                return authorization_code.user

        class IdToken(OpenIDCode):
            def resolve_client_private_key(self, client):  # noqa: ANN001, ANN202
                return provider.key

            def get_client_claims(self, client):  # noqa: ANN001, ANN202
                return {"iss": provider.issuer, "aud": [client.client_id]}

            def exists_nonce(self, nonce, req):  # noqa: ANN001, ANN202
                return any(c.nonce == nonce for c in provider.codes.values())

            def generate_user_info(self, user, scope):  # noqa: ANN001, ANN202
                return UserInfo(user)

        server = AuthorizationServer(app, query_client=lambda cid: self.client if cid == self.client.client_id else None,
                                     save_token=lambda token, req: None)
        server.register_grant(CodeGrant, [IdToken(require_nonce=True), CodeChallenge(required=True)])

        @app.get("/.well-known/openid-configuration")
        def discovery():  # noqa: ANN202
            return jsonify({"issuer": self.issuer, "authorization_endpoint": f"{self.issuer}/authorize",
                            "token_endpoint": f"{self.issuer}/token", "jwks_uri": f"{self.issuer}/jwks",
                            "response_types_supported": ["code"], "subject_types_supported": ["public"],
                            "id_token_signing_alg_values_supported": ["RS256"],
                            "code_challenge_methods_supported": ["S256"]})

        @app.get("/jwks")
        def jwks():  # noqa: ANN202
            return jsonify({"keys": [self.key.as_dict(private=False)]})

        @app.get("/authorize")
        def authorize():  # noqa: ANN202
            return server.create_authorization_response(grant_user=dict(self.user))

        @app.post("/token")
        def token():  # noqa: ANN202
            self.token_requests += 1
            response = server.create_token_response()
            if response.status_code == 200 and self.mode != "good":
                body = response.get_json()
                body["id_token"] = self._spoil(body["id_token"])
                response.set_data(json.dumps(body))
            return response

        return app

    def _spoil(self, id_token: str) -> str:
        header, payload, signature = id_token.split(".")
        claims = json.loads(base64.urlsafe_b64decode(payload + "=" * (-len(payload) % 4)))
        if self.mode == "tampered":  # a group added after signing: the signature no longer holds
            claims["groups"] = [*claims.get("groups", []), "site-b-admins"]
            forged = base64.urlsafe_b64encode(json.dumps(claims).encode()).rstrip(b"=").decode()
            return f"{header}.{forged}.{signature}"
        key = self.key
        if self.mode == "expired":
            claims["iat"], claims["exp"] = int(time.time()) - 7200, int(time.time()) - 3600
        elif self.mode == "wrong-key":
            key = self.forger
        elif self.mode == "wrong-nonce":
            claims["nonce"] = "another-sign-in"
        else:
            raise ValueError(f"mode={self.mode!r}")
        return jwt.encode({"alg": "RS256", "kid": "signing-1"}, claims, key)

    def start(self) -> Provider:
        self._server = make_server("127.0.0.1", 0, self.app, threaded=True)
        self.issuer = f"http://127.0.0.1:{self._server.server_port}"
        threading.Thread(target=self._server.serve_forever, daemon=True).start()
        return self

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()

"""Sign-in through an OpenID Connect provider, against a real one started here on 127.0.0.1
(:mod:`tests.service.oidc_provider`: authlib's authorization server, code grant with PKCE): the
whole HTTP flow, group claims mapped to a role on one site, ID tokens tampered with, expired,
wrongly signed or of another sign-in refused, a replayed code refused, sign-out ending the session."""

from __future__ import annotations

import shutil
import socket
import tempfile
from urllib.parse import parse_qs, urlsplit

import pytest
import requests
from fastapi.testclient import TestClient

from db.models import User
from service.app import create_app
from service.demo import ServerThread
from service.web.guard import SESSION_COOKIE
from service.web.oidc import PENDING_COOKIE
from tests.service.helpers import ORIGIN, PRESET, csrf, h
from tests.service.oidc_provider import Provider

CALLBACK = "http://testserver/auth/oidc/callback"
ROLE_MAP = {"site-a-techs": {"role": "write", "path": "site-a/"}, "readers": [{"role": "read", "path": "site-b"}]}


@pytest.fixture(scope="module")
def running_provider():
    p = Provider("gearwatch", "client-secret-1", CALLBACK).start()
    yield p
    p.stop()


@pytest.fixture
def provider(running_provider):
    """The provider (its keys made once per module: RSA keys take a while), behaving again."""
    running_provider.mode = "good"
    running_provider.client.redirect_uri = CALLBACK
    running_provider.codes.clear()
    return running_provider


@pytest.fixture
def sso(settings, keys, provider):
    configured = type(settings)(**settings.model_dump() | {
        "oidc_issuer": provider.issuer, "oidc_client_id": "gearwatch", "oidc_client_secret": "client-secret-1",
        "oidc_role_map": ROLE_MAP, "oidc_redirect_url": CALLBACK})
    with TestClient(create_app(configured)) as client:
        ids = {}
        for site in ("site-a", "site-b"):
            r = client.post("/api/v1/assets", json={"name": f"gb-{site}", "preset": PRESET, "path": f"{site}/m1"},
                            headers=h(keys["admin"]))
            assert r.status_code == 201, r.text
            ids[site] = r.json()["id"]
        yield client, ids


def _to_provider(client: TestClient, next_url: str = "/") -> str:
    """Start a sign-in: the provider's authorization URL the service sends the browser to."""
    r = client.get(f"/auth/oidc/login?next={next_url}", follow_redirects=False)
    assert r.status_code == 303, r.text
    assert PENDING_COOKIE in client.cookies
    return r.headers["location"]


def _back_from_provider(url: str) -> str:
    """The provider signs its user in and sends the browser back: the callback URL with the code."""
    r = requests.get(url, allow_redirects=False, timeout=10)
    assert r.status_code == 302, r.text
    assert r.headers["location"].startswith(CALLBACK)
    return r.headers["location"]


def test_sign_in_maps_groups_to_a_site_role_and_sign_out_ends_it(sso, provider, sessions) -> None:
    client, ids = sso
    login = client.get("/login")
    assert 'href="/auth/oidc/login?next=/"' in login.text
    provider.user = {"sub": "u-1", "preferred_username": "ana", "groups": ["site-a-techs", "unmapped"]}
    url = _to_provider(client, f"/assets/{ids['site-a']}")
    query = parse_qs(urlsplit(url).query)
    # the authorization request carries the PKCE challenge (S256), a state and a nonce
    assert query["code_challenge_method"] == ["S256"] and query["code_challenge"][0]
    assert query["state"][0] and query["nonce"][0] and query["client_id"] == ["gearwatch"]
    done = client.get(_back_from_provider(url), follow_redirects=False)
    assert done.status_code == 200 and f"url=/assets/{ids['site-a']}" in done.text, done.text
    assert SESSION_COOKIE in client.cookies and PENDING_COOKIE not in client.cookies
    with sessions() as s:
        user = s.query(User).one()
        assert (user.name, user.subject, user.issuer) == ("ana", "u-1", provider.issuer)
        assert user.grants == [{"path": "site-a", "role": "write"}]
    # the user's site, and only it: the other site's asset is not found
    page = client.get(f"/assets/{ids['site-a']}")
    assert page.status_code == 200 and "ana" in page.text
    assert client.get(f"/assets/{ids['site-b']}").status_code == 404
    fleet = client.get("/")
    assert "gb-site-a" in fleet.text and "gb-site-b" not in fleet.text
    # sign-out ends the session: the same cookie is refused afterwards
    cookie = client.cookies[SESSION_COOKIE]
    out = client.post("/logout", data={"csrf_token": csrf(fleet.text)}, headers=ORIGIN, follow_redirects=False)
    assert out.status_code == 303
    client.cookies.set(SESSION_COOKIE, cookie)
    again = client.get("/", follow_redirects=False)
    assert again.status_code == 303 and again.headers["location"].startswith("/login")


def test_a_replayed_code_is_refused(sso, provider) -> None:
    client, _ = sso
    # a user whose groups map to no role is not signed in
    provider.user = {"sub": "u-4", "preferred_username": "zoe", "groups": ["visitors"]}
    r = client.get(_back_from_provider(_to_provider(client)), follow_redirects=False)
    assert r.status_code == 401 and "maps to a role" in r.text and SESSION_COOKIE not in client.cookies
    provider.user = {"sub": "u-2", "preferred_username": "ben", "groups": ["readers"]}
    callback = _back_from_provider(_to_provider(client))
    pending = client.cookies[PENDING_COOKIE]
    assert client.get(callback, follow_redirects=False).status_code == 200
    client.cookies.delete(SESSION_COOKIE)
    # the same callback again, the browser's pending sign-in put back: the provider refuses the code
    client.cookies.set(PENDING_COOKIE, pending, path="/auth/oidc/")
    before = provider.token_requests
    replay = client.get(callback, follow_redirects=False)
    assert replay.status_code == 401 and "authorization code" in replay.text, replay.text
    assert provider.token_requests == before + 1 and SESSION_COOKIE not in client.cookies
    # and without the pending sign-in (another browser) the state does not match
    client.cookies.delete(PENDING_COOKIE, path="/auth/oidc/")
    stranger = client.get(callback, follow_redirects=False)
    assert stranger.status_code == 401 and "state" in stranger.text


def test_a_bad_id_token_signs_nobody_in(sso, provider, sessions) -> None:
    client, _ = sso
    provider.user = {"sub": "u-3", "preferred_username": "eve", "groups": ["site-a-techs"]}
    for mode, words in (("tampered", "ID token is refused"), ("expired", "exp"), ("wrong-key", "ID token is refused"),
                        ("wrong-nonce", "nonce")):
        provider.mode = mode
        r = client.get(_back_from_provider(_to_provider(client)), follow_redirects=False)
        assert r.status_code == 401 and words in r.text, (mode, r.text[-800:])
        assert SESSION_COOKIE not in client.cookies
    with sessions() as s:
        assert s.query(User).count() == 0
    provider.mode = "good"  # the same provider and user, the token intact: signed in
    assert client.get(_back_from_provider(_to_provider(client)), follow_redirects=False).status_code == 200
    assert SESSION_COOKIE in client.cookies




CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                    reason="browser test: Debian's chromium and chromium-driver are not installed")
def test_sign_in_through_the_provider_in_chromium(settings, keys, provider) -> None:
    """A person's sign-in: the sign-in page's link, the provider, back to the page asked for, on
    the service served over HTTP; the other site's asset is not found; signing out ends it."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    base = f"http://127.0.0.1:{port}"
    provider.client.redirect_uri = base + "/auth/oidc/callback"
    provider.user = {"sub": "u-9", "preferred_username": "ana", "groups": ["site-a-techs"]}
    configured = type(settings)(**settings.model_dump() | {
        "oidc_issuer": provider.issuer, "oidc_client_id": "gearwatch", "oidc_client_secret": "client-secret-1",
        "oidc_role_map": ROLE_MAP, "public_url": base})
    app = create_app(configured)
    server = ServerThread(app, "127.0.0.1", port)
    server.start()
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="gearwatch-chromium-")
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-dev-shm-usage",
                 "--disable-background-networking", f"--user-data-dir={profile}"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    driver.set_page_load_timeout(60)
    try:
        ids = {}
        for site in ("site-a", "site-b"):
            r = requests.post(base + "/api/v1/assets", json={"name": f"gb-{site}", "preset": PRESET,
                                                              "path": f"{site}/m1"}, headers=h(keys["admin"]), timeout=30)
            assert r.status_code == 201, r.text
            ids[site] = r.json()["id"]
        driver.get(f"{base}/assets/{ids['site-a']}")
        WebDriverWait(driver, 60).until(EC.presence_of_element_located((By.ID, "oidc-sign-in"))).click()
        WebDriverWait(driver, 60).until(EC.url_to_be(f"{base}/assets/{ids['site-a']}"))
        assert driver.find_element(By.TAG_NAME, "h1").text.startswith("gb-site-a")
        assert "ana" in driver.page_source
        driver.get(f"{base}/assets/{ids['site-b']}")
        assert "not found" in driver.page_source.lower()
        driver.get(base + "/")
        assert "gb-site-a" in driver.page_source and "gb-site-b" not in driver.page_source
        driver.find_element(By.CSS_SELECTOR, "form[action='/logout'] button").click()
        WebDriverWait(driver, 60).until(EC.url_contains("/login"))
        driver.get(f"{base}/assets/{ids['site-a']}")
        WebDriverWait(driver, 60).until(EC.url_contains("/login"))
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
        server.stop()

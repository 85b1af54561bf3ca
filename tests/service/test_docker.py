"""The docker files run only commands the CLI has, install as the README does, and run as non-root.
(No Docker engine runs on the CI machine, so the images are not built here.)"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from service.cli import app

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"


def compose_commands() -> list[list[str]]:
    spec = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    cmds = []
    for name, service in spec["services"].items():
        if "command" in service:
            cmds.append(list(service["command"]))
    return cmds


def dockerfile_command() -> list[str]:
    text = (DOCKER / "Dockerfile").read_text()
    entry = re.search(r'^ENTRYPOINT \[(.*)\]', text, re.M).group(1)
    cmd = re.search(r'^CMD \[(.*)\]', text, re.M).group(1)
    assert [x.strip().strip('"') for x in entry.split(",")] == ["gearwatch"]
    return [x.strip().strip('"') for x in cmd.split(",")]


@pytest.mark.contract
def test_every_docker_command_exists() -> None:
    commands = compose_commands() + [dockerfile_command()]
    assert ["serve", "--host", "0.0.0.0", "--port", "8000"] in commands and ["scheduler"] in commands
    for argv in commands:
        sub = [a for a in argv if not a.startswith("-")]
        sub = sub[:2] if sub and sub[0] in ("db", "keys", "twin") else sub[:1]
        code, out, err = _invoke(sub + ["--help"])
        assert code == 0, (argv, err)
        options = {a for a in argv if a.startswith("--")}
        for opt in options:
            assert opt in out, (argv, opt)


def _invoke(argv: list[str]):
    from typer.testing import CliRunner

    r = CliRunner().invoke(app, argv)
    return r.exit_code, r.stdout, r.stderr


def test_dockerfile_is_multistage_nonroot_with_healthcheck() -> None:
    text = (DOCKER / "Dockerfile").read_text()
    assert len(re.findall(r"^FROM ", text, re.M)) >= 2
    assert re.search(r"^USER (?!root)\w+", text, re.M)
    assert "HEALTHCHECK" in text and "/healthz" in text
    # installs as the README does: a venv and pip install of the project
    assert "python -m venv" in text and "pip install" in text
    spec = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert "gearwatch-data" in spec["volumes"]
    assert {"api", "scheduler"} <= set(spec["services"])


def test_prometheus_and_grafana_provisioning() -> None:
    """The scrape target is the compose API service; every metric the dashboard queries is one the
    app exports (checked against a live /metrics of a fresh app)."""
    import json

    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.settings import Settings

    prom = yaml.safe_load((DOCKER / "prometheus" / "prometheus.yml").read_text())
    job = prom["scrape_configs"][0]
    assert job["metrics_path"] == "/metrics" and job["static_configs"][0]["targets"] == ["api:8000"]
    ds = yaml.safe_load((DOCKER / "grafana" / "provisioning" / "datasources" / "prometheus.yaml").read_text())
    uid = ds["datasources"][0]["uid"]
    assert ds["datasources"][0]["url"] == "http://prometheus:9090"
    dash = json.loads((DOCKER / "grafana" / "dashboards" / "gearwatch.json").read_text())
    used = set()
    for panel in dash["panels"]:
        assert panel["datasource"]["uid"] == uid
        for target in panel["targets"]:
            used |= set(re.findall(r"gearwatch_[a-z0-9_]+", target["expr"]))
    spec = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert {"prometheus", "grafana"} <= set(spec["services"])
    import tempfile
    from pathlib import Path as P

    token = "t" * 32
    with tempfile.TemporaryDirectory() as tmp, \
            TestClient(create_app(Settings(data_dir=P(tmp), cache_dir=P(tmp), metrics_token=token))) as c:
        c.get("/healthz")
        exported = c.get("/metrics", headers={"Authorization": f"Bearer {token}"}).text
    for name in used:
        base = re.sub(r"_(bucket|count|sum|total)$", "", name)
        assert f"# TYPE {base} " in exported or f"# TYPE {name} " in exported, name
    assert {"gearwatch_wear_depth_um", "gearwatch_asset_state"} <= used


def test_metrics_scraped_with_the_compose_token(tmp_path) -> None:
    """compose gives the API a metrics token and Prometheus the same one (a secret from the same
    variable) as Bearer credentials; the app refuses /metrics without it."""
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.settings import Settings

    spec = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    api_env = spec["x-gearwatch"]["environment"]
    assert re.fullmatch(r"\$\{GEARWATCH_METRICS_TOKEN:\?.+\}", api_env["GEARWATCH_METRICS_TOKEN"])
    assert spec["services"]["api"]["environment"]["GEARWATCH_METRICS_TOKEN"] == api_env["GEARWATCH_METRICS_TOKEN"]
    assert spec["secrets"]["metrics_token"] == {"environment": "GEARWATCH_METRICS_TOKEN"}
    assert "metrics_token" in spec["services"]["prometheus"]["secrets"]
    job = yaml.safe_load((DOCKER / "prometheus" / "prometheus.yml").read_text())["scrape_configs"][0]
    assert job["authorization"] == {"type": "Bearer", "credentials_file": "/run/secrets/metrics_token"}
    token = "s3cret-token-of-the-deployment"
    with TestClient(create_app(Settings(data_dir=tmp_path, cache_dir=tmp_path, metrics_token=token))) as c:
        assert c.get("/metrics").status_code == 401
        assert c.get("/metrics", headers={"Authorization": "Bearer wrong-token-of-32-characters"}).status_code == 401
        ok = c.get("/metrics", headers={"Authorization": f"Bearer {token}"})
        assert ok.status_code == 200 and "# TYPE gearwatch_wear_depth_um gauge" in ok.text

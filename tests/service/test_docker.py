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
            TestClient(create_app(Settings(data_dir=P(tmp), cache_dir=P(tmp), metrics_token=token, allowed_hosts=["testserver"]))) as c:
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
    with TestClient(create_app(Settings(data_dir=tmp_path, cache_dir=tmp_path, metrics_token=token, allowed_hosts=["testserver"]))) as c:
        assert c.get("/metrics").status_code == 401
        assert c.get("/metrics", headers={"Authorization": "Bearer wrong-token-of-32-characters"}).status_code == 401
        ok = c.get("/metrics", headers={"Authorization": f"Bearer {token}"})
        assert ok.status_code == 200 and "# TYPE gearwatch_wear_depth_um gauge" in ok.text


SCALED = DOCKER / "compose.scaled.yaml"


def _gearwatch_services(spec: dict) -> dict[str, dict]:
    return {name: svc for name, svc in spec["services"].items() if svc.get("image") == "gearwatch:latest"}


@pytest.mark.contract
def test_the_scaled_compose_runs_the_parts_with_commands_and_settings_that_exist() -> None:
    """compose.scaled.yaml: PostgreSQL, Redis, 2 API replicas behind one port, 2 workers,
    the scheduler, Prometheus, Grafana and an S3-compatible store; every gearwatch command and
    option it runs is the CLI's, every GEARWATCH_ variable it sets or reads is a setting, the image's
    extras are the project's."""
    import tomllib

    from service.settings import Settings

    text = SCALED.read_text()
    spec = yaml.safe_load(text)
    services = spec["services"]
    images = {name: svc.get("image", "") for name, svc in services.items()}
    assert images["postgres"].startswith("postgres:") and images["redis"].startswith("redis:")
    assert images["minio"].startswith("minio/minio") and images["prometheus"].startswith("prom/prometheus")
    assert images["grafana"].startswith("grafana/grafana") and images["proxy"].startswith("nginx:")
    ours = _gearwatch_services(spec)
    apis = [n for n, s in ours.items() if s.get("command", [None])[0] == "serve"]
    workers = [n for n, s in ours.items() if s.get("command", [None])[0] == "worker"]
    assert len(apis) == 2 and "ports" not in services[apis[0]] and services["proxy"]["ports"] == ["8000:8000"]
    assert sum(services[n].get("deploy", {}).get("replicas", 1) for n in workers) == 2
    assert [n for n, s in ours.items() if s.get("command") == ["scheduler"]] == ["scheduler"]
    # the proxy balances over exactly the API replicas, Prometheus scrapes them and the workers
    conf = (DOCKER / "nginx" / "nginx.conf").read_text()
    assert sorted(re.findall(r"server (\S+):8000", conf)) == sorted(apis)
    prom = yaml.safe_load((DOCKER / "prometheus" / "prometheus.scaled.yml").read_text())
    assert services["prometheus"]["volumes"][0].startswith("./prometheus/prometheus.scaled.yml:")
    jobs = {j["job_name"]: j for j in prom["scrape_configs"]}
    assert sorted(jobs["gearwatch"]["static_configs"][0]["targets"]) == sorted(f"{n}:8000" for n in apis)
    assert jobs["gearwatch-workers"]["dns_sd_configs"][0]["names"] == workers
    assert jobs["gearwatch-workers"]["dns_sd_configs"][0]["port"] == Settings().worker_metrics_port
    assert all(services[n]["environment"]["GEARWATCH_WORKER_METRICS_HOST"] == "0.0.0.0" for n in workers)
    # every command runs and takes its options
    for name, svc in ours.items():
        argv = list(svc["command"])
        sub = [a for a in argv if not a.startswith("-")]
        sub = sub[:2] if sub and sub[0] in ("db", "keys", "twin") else sub[:1]
        code, out, err = _invoke(sub + ["--help"])
        assert code == 0, (name, argv, err)
        for opt in (a for a in argv if a.startswith("--")):
            assert opt in out, (name, opt)
    # every GEARWATCH_ variable is a setting (set in the environment, or read as ${...})
    env = spec["x-gearwatch"]["environment"]
    used = set(re.findall(r"\bGEARWATCH_[A-Z0-9_]+", text))
    fields = {f"GEARWATCH_{f.upper()}" for f in Settings.model_fields}
    assert used and used <= fields, sorted(used - fields)
    assert env["GEARWATCH_BLOB_URL"].startswith("s3://") and env["AWS_ENDPOINT_URL"] == "http://minio:9000"
    assert env["GEARWATCH_QUEUE_URL"].startswith("redis://redis:")
    assert env["GEARWATCH_DATABASE_URL"].startswith("postgresql+psycopg://") and "@postgres:5432/" in env["GEARWATCH_DATABASE_URL"]
    # the image is built with extras the project has (the PostgreSQL driver among them)
    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])
    wanted = set(spec["x-gearwatch"]["build"]["args"]["EXTRAS"].split(","))
    assert "postgres" in wanted and wanted <= extras
    assert re.search(r"^ARG EXTRAS=formats$", (DOCKER / "Dockerfile").read_text(), re.M)

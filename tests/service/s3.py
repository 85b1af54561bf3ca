"""A local S3-protocol server for the tests: moto's standalone server (``python -m moto.server``) in a
process of its own on a free port, so the service talks to it over HTTP exactly as to AWS (the
endpoint and credentials come from the usual ``AWS_*`` variables) and a test's memory
measurements count only the service's process.

``GEARWATCH_TEST_BLOB_STORE=s3`` runs the service tests that build their settings from
``tests/service/conftest.py`` (and the queued installations of ``test_queue.py``) on it, one fresh
prefix per test; ``make test-all`` does so for the API and worker suites."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import pytest

BUCKET = "gearwatch-test"


def s3_wanted() -> bool:
    return os.environ.get("GEARWATCH_TEST_BLOB_STORE", "directory") == "s3"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class S3Server:
    proc: subprocess.Popen
    endpoint: str
    bucket: str

    #: what boto3 reads; the values are moto's (it takes any credentials)
    @property
    def env(self) -> dict[str, str]:
        return {"AWS_ENDPOINT_URL": self.endpoint, "AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                "AWS_DEFAULT_REGION": "us-east-1", "AWS_REGION": "us-east-1"}

    def url(self) -> str:
        """A fresh ``s3://`` blob URL (a prefix of its own in the test bucket)."""
        return f"s3://{self.bucket}/t-{uuid.uuid4().hex[:12]}"

    @classmethod
    def start(cls, log: Path) -> S3Server:
        try:
            import moto.server  # noqa: F401  (the test extra's moto[server])
        except ImportError as exc:
            pytest.skip(f"no moto[server] for a local S3 server ({exc}); pip install -e '.[test]'")
        port = _free_port()
        proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                                stdout=open(log, "ab"), stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + 60
        while True:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1):
                    break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    proc.kill()
                    raise AssertionError(f"moto's S3 server did not start on {port}: {log.read_text()[-2000:]}")
                time.sleep(0.1)
        server = cls(proc, f"http://127.0.0.1:{port}", BUCKET)
        server.client().create_bucket(Bucket=BUCKET)
        return server

    def client(self):
        import boto3

        env = self.env
        return boto3.client("s3", endpoint_url=self.endpoint, aws_access_key_id=env["AWS_ACCESS_KEY_ID"],
                            aws_secret_access_key=env["AWS_SECRET_ACCESS_KEY"], region_name=env["AWS_REGION"])

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

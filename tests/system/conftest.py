"""Fixtures of the system tests: a local S3-compatible server."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import pyarrow.fs as pafs
import pytest
from helpers import free_ports

BIN = Path(sys.executable).parent


class S3(NamedTuple):
    fs: pafs.S3FileSystem  # the test's own view of the server
    env: dict[str, str]  # the AWS variables a uavbs process reads it from
    bucket: str


@pytest.fixture(scope="module")
def s3():
    """A moto S3 server on loopback with one bucket, and the environment every uavbs process (and
    Ray's) reads it from."""
    (port,) = free_ports(1)
    server = subprocess.Popen(
        [str(BIN / "moto_server"), "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    env = {
        "AWS_ACCESS_KEY_ID": "uavbs-test",
        "AWS_SECRET_ACCESS_KEY": "uavbs-test-secret",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}",
    }
    try:
        deadline = time.time() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.time() > deadline:
                    raise RuntimeError("moto_server did not listen within 60 s") from None
                time.sleep(0.2)
        fs = pafs.S3FileSystem(
            access_key=env["AWS_ACCESS_KEY_ID"],
            secret_key=env["AWS_SECRET_ACCESS_KEY"],
            endpoint_override=f"127.0.0.1:{port}",
            scheme="http",
            region="us-east-1",
            allow_bucket_creation=True,
        )
        bucket = "uavbs-results"
        fs.create_dir(bucket)
        yield S3(fs, env, bucket)
    finally:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()

"""The Ray Jobs client of `uavbs submit | status | logs | stop`, checked before Ray is called.

A head started by `cluster/start-head.sh` requires a token. A shell that did not source its
`client.env` sends none (or the wrong one), and Ray's client then dies in a C++ check with a
stack trace; so the address and the token are probed first with one plain HTTP request.
"""

from __future__ import annotations

import os
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

DEFAULT_JOBS_ADDRESS = "http://127.0.0.1:8265"


class JobsClientError(RuntimeError):
    """The Jobs API cannot be used from this shell; the message says why and what to do."""


def client_env_file() -> str:
    return str(
        Path(os.environ.get("UAVBS_CLUSTER_DIR", "~/.uavbs-cluster")).expanduser() / "client.env"
    )


def auth_token() -> str | None:
    """The token Ray's client would send: only with RAY_AUTH_MODE=token, from RAY_AUTH_TOKEN,
    RAY_AUTH_TOKEN_PATH or ~/.ray/auth_token."""
    if os.environ.get("RAY_AUTH_MODE", "").lower() != "token":
        return None
    if os.environ.get("RAY_AUTH_TOKEN"):
        return os.environ["RAY_AUTH_TOKEN"].strip()
    path = Path(os.environ.get("RAY_AUTH_TOKEN_PATH", "~/.ray/auth_token")).expanduser()
    return path.read_text().strip() if path.is_file() else None


def check_jobs_api(address: str, timeout: float = 10.0) -> None:
    """Raise `JobsClientError` if `address` does not answer, or refuses this shell's token."""
    request = urllib.request.Request(f"{address.rstrip('/')}/api/version")
    token = auth_token()
    if token:
        request.add_header("Authorization", f"Bearer {token}")
    source = f"source {client_env_file()} (written by cluster/start-head.sh)"
    try:
        with urllib.request.urlopen(request, timeout=timeout):
            return
    except urllib.error.HTTPError as err:
        if err.code == 401:
            raise JobsClientError(
                f"the Ray head at {address} needs an auth token and this shell sends none: {source}"
            ) from None
        if err.code == 403:
            raise JobsClientError(
                f"the Ray head at {address} refused this shell's auth token: {source} "
                "of the head you mean"
            ) from None
        raise JobsClientError(f"the Ray Jobs API at {address} answered HTTP {err.code}") from None
    except (urllib.error.URLError, OSError) as err:
        reason = getattr(err, "reason", err)
        raise JobsClientError(
            f"cannot reach the Ray Jobs API at {address} ({reason}); is the head running "
            f"(cluster/start-head.sh)? Or set RAY_JOBS_ADDRESS / --address"
        ) from None


def jobs_client(address: str | None) -> Any:
    """A checked `JobSubmissionClient` for `address`, RAY_JOBS_ADDRESS or the default."""
    from ray.job_submission import JobSubmissionClient

    addr = address or os.environ.get("RAY_JOBS_ADDRESS") or DEFAULT_JOBS_ADDRESS
    check_jobs_api(addr)
    return JobSubmissionClient(addr)

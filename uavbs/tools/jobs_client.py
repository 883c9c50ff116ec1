"""The Ray Jobs client of `uavbs submit | status | logs | stop`, checked before Ray is called.

Ray's heads require a token by default: `ray start` keeps the one it generates in
`~/.ray/auth_token`, `cluster/start-head.sh` in `~/.uavbs-cluster/auth_token` (its `client.env`
points `RAY_AUTH_TOKEN_PATH` there). A shell that sends none, or the wrong one, gets a stack trace
from Ray's client; so the address and the token Ray's client would send are probed first with one
plain HTTP request.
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


def auth_headers() -> dict[str, str]:
    """The headers Ray's own HTTP clients send: its token (RAY_AUTH_TOKEN, else the file at
    RAY_AUTH_TOKEN_PATH, else ~/.ray/auth_token) unless RAY_AUTH_MODE turns token auth off; none
    if no token is found (the head then says it needs one)."""
    from ray._private.authentication.http_token_authentication import (
        get_auth_headers_if_auth_enabled,
    )
    from ray.exceptions import AuthenticationError

    try:
        return dict(get_auth_headers_if_auth_enabled({}))
    except AuthenticationError:
        return {}


def check_jobs_api(address: str, timeout: float = 10.0) -> None:
    """Raise `JobsClientError` if `address` does not answer, or refuses this shell's token."""
    request = urllib.request.Request(f"{address.rstrip('/')}/api/version", headers=auth_headers())
    source = (
        f"source {client_env_file()} (written by cluster/start-head.sh), or for a head started "
        "by `ray start` set RAY_AUTH_TOKEN_PATH to its token file (~/.ray/auth_token on its machine)"
    )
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

"""Test order: the quick unit tests first, so that a failure shows in seconds; then the tests
that start Ray, the `long` ones first; the `slow` ones (no Ray) last, where they fill the time
that a worker would otherwise wait for the other's last Ray test. Under `-n 2 --dist loadgroup`
(the README's test command) pytest-xdist hands out the tests in this order, one at a time, except
an `xdist_group` (tests sharing a module's Ray or head), which goes to one worker whole."""

import os
import shutil
import tempfile

import pytest

from uavbs.sim.calibration import CACHE_ENV


def _cost(item: pytest.Item) -> int:
    if item.get_closest_marker("long"):
        return 1
    if item.get_closest_marker("ray"):
        return 2
    return 3 if item.get_closest_marker("slow") else 0


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    items.sort(key=_cost)  # stable: within a class of cost, the files' own order


def pytest_configure(config: pytest.Config) -> None:
    """Measured belief profiles go to a folder of this test run, shared by its xdist workers and
    every process they start, never the user's cache: each run measures them afresh, once."""
    if "PYTEST_XDIST_WORKER" not in os.environ:  # the controller, before it starts the workers
        os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix="uavbs-test-cache-")
    if hasattr(config.option, "loadscopereorder"):  # xdist: keep this order, not "most tests first"
        config.option.loadscopereorder = False


def pytest_unconfigure(config: pytest.Config) -> None:
    if "PYTEST_XDIST_WORKER" not in os.environ:
        shutil.rmtree(os.environ.pop(CACHE_ENV, ""), ignore_errors=True)

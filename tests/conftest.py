"""Test order: unit tests first, so that a failure shows in seconds; then the slow statistical
ones; the tests that start Ray processes last. That is the order of a serial run. Under
`-n 2 --dist loadscope` (the README's test command) pytest-xdist gives each module's tests to one
worker and hands out the modules with the most tests first (its `--loadscope-reorder` default),
whatever this hook's order; the Ray modules take most of the time whichever order they come in."""

import os
import shutil
import tempfile

import pytest

from uavbs.sim.calibration import CACHE_ENV


def _cost(item: pytest.Item) -> int:
    return 2 if item.get_closest_marker("ray") else 1 if item.get_closest_marker("slow") else 0


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    items.sort(key=_cost)  # stable: within a class of cost, the files' own order


def pytest_configure(config: pytest.Config) -> None:
    """Measured belief profiles go to a folder of this test run, shared by its xdist workers and
    every process they start, never the user's cache: each run measures them afresh, once."""
    if "PYTEST_XDIST_WORKER" not in os.environ:  # the controller, before it starts the workers
        os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix="uavbs-test-cache-")


def pytest_unconfigure(config: pytest.Config) -> None:
    if "PYTEST_XDIST_WORKER" not in os.environ:
        shutil.rmtree(os.environ.pop(CACHE_ENV, ""), ignore_errors=True)

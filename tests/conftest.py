"""Test order: unit tests first, so that a failure shows in seconds; the tests that start Ray
processes last. Under the README's test command (`-n 4 --dist loadgroup`) pytest-xdist hands out
one test at a time to whichever of its 4 workers is free, in this order, except for the tests
marked `xdist_group`, which share a module's Ray (or Ray head) and run in one worker together.
Four workers on 2 cores overlap the Ray tests' waits (start-ups, shutdowns, polling)."""

import pytest


def _cost(item: pytest.Item) -> int:
    return 1 if item.get_closest_marker("ray") else 0


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    items.sort(key=_cost)  # stable: within a class of cost, the files' own order

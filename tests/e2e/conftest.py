"""The tiny DAG, built once per test session through the CLI; every tests/e2e module reads it.

Fixtures: `store` (the built store), and the helpers `graspline(*args, store=)` and `artifact(store, stage)`
live in tests/e2e/dag.py so test modules import them by name.
"""
import pytest

from tests.e2e.dag import graspline


@pytest.fixture(scope="session")
def store(tmp_path_factory):
    store = tmp_path_factory.mktemp("store")
    graspline("run", store=store)
    return store

"""The tiny DAG, built once per test session through the CLI; every tests/e2e module reads it.

Fixtures: `store` (the built store), and the helpers `graspline(*args, store=)` and `artifact(store, stage)`
live in tests/e2e/dag.py so test modules import them by name.
"""
import os

import pytest

from tests.e2e.dag import graspline


@pytest.fixture(scope="session")
def store(tmp_path_factory):
    """Under pytest-xdist every worker reads one store: each runs the DAG into it, and the engine's per-key
    locks let one worker build each stage while the others wait and reuse it. Tests only read it (a test
    that builds copies it first: `store_copy`)."""
    base = tmp_path_factory.getbasetemp()
    store = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "tiny-dag"
    graspline("run", store=store)
    return store

"""Importer tests: a fake MANO model for the session, and the real stage DAG (not the test DAG)."""
import os

import pytest

from tests.importers import fixtures


@pytest.fixture(scope="session", autouse=True)
def mano_file(tmp_path_factory):
    """Named by $GRASPLINE_MANO_MODEL for the whole session (module fixtures build with it too)."""
    path = fixtures.write_mano(tmp_path_factory.mktemp("mano") / "MANO_RIGHT.pkl")
    saved = {k: os.environ.get(k) for k in ("GRASPLINE_MANO_MODEL", "GRASPLINE_STAGES")}
    os.environ["GRASPLINE_MANO_MODEL"] = str(path)
    os.environ.pop("GRASPLINE_STAGES", None)
    yield path
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v

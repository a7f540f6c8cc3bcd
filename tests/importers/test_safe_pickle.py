"""The restricted unpickler: arrays come back, chumpy objects become arrays, anything else is refused."""
import os
import pickle

import numpy as np
import pytest
import scipy.sparse

from hoi import safe_pickle
from tests.importers import fixtures


class RunsCommand:
    def __init__(self, flag):
        self.flag = flag

    def __reduce__(self):
        return (os.system, (f"touch {self.flag}",))


def test_pickle_that_would_run_os_system_is_refused_naming_file_and_global(tmp_path):
    flag = tmp_path / "pwned"
    path = fixtures.dump_pickle(tmp_path / "hand_param.pkl", {"pose": RunsCommand(flag)})
    with pytest.raises(safe_pickle.RefusedPickle) as e:
        safe_pickle.load(path)
    assert str(path) in str(e.value) and "posix.system" in str(e.value)
    assert not flag.exists()


@pytest.mark.parametrize("target", [(__import__("builtins").eval, ("1",)), (getattr, ("os", "system")),
                                    (__import__("subprocess").call, (["true"],)),
                                    (__import__("importlib").import_module, ("os",))])
def test_other_callables_are_refused(tmp_path, target):
    class Call:
        def __reduce__(self):
            return target
    path = fixtures.dump_pickle(tmp_path / "x.pkl", [Call()])
    with pytest.raises(safe_pickle.RefusedPickle, match="refused to unpickle"):
        safe_pickle.load(path)


def test_arrays_sparse_matrices_and_scalars_round_trip(tmp_path):
    data = {"a": np.arange(12, dtype=np.float32).reshape(3, 4), "s": scipy.sparse.csc_matrix(np.eye(3)),
            "n": np.float64(2.5), "i": np.int64(3), "text": "x", "nested": [np.zeros(2), (1, 2)], "set": {1, 2}}
    for protocol in (0, 2, 4, 5):
        (tmp_path / "d.pkl").write_bytes(pickle.dumps(data, protocol=protocol))
        out = safe_pickle.load(tmp_path / "d.pkl")
        assert np.array_equal(out["a"], data["a"]) and out["a"].dtype == np.float32
        assert np.array_equal(out["s"].toarray(), np.eye(3)) and out["n"] == 2.5 and out["set"] == {1, 2}


def test_chumpy_objects_become_their_arrays(tmp_path):
    path = fixtures.write_mano(tmp_path / "MANO_RIGHT.pkl")
    out = safe_pickle.load(path)
    assert isinstance(out["shapedirs"], np.ndarray) and out["shapedirs"].shape == (778, 3, 10)
    assert np.array_equal(out["shapedirs"], fixtures.mano_arrays()["shapedirs"])


def test_truncated_pickle_is_a_clear_error(tmp_path):
    path = fixtures.dump_pickle(tmp_path / "meta.pkl", {"a": np.zeros(100)})
    path.write_bytes(path.read_bytes()[:50])
    with pytest.raises(safe_pickle.RefusedPickle, match="truncated"):
        safe_pickle.load(path)


def test_npz_object_members_go_through_the_restricted_loader(tmp_path):
    flag = tmp_path / "pwned"
    good = tmp_path / "good.npz"
    np.savez(good, plain=np.arange(3), obj=np.array({"params": {"x": np.ones(2)}}, dtype=object))
    out = safe_pickle.load_npz(good)
    assert np.array_equal(out["plain"], np.arange(3)) and np.array_equal(out["obj"].item()["params"]["x"], np.ones(2))
    bad = tmp_path / "bad.npz"
    np.savez(bad, rhand=np.array(RunsCommand(flag), dtype=object))
    with pytest.raises(safe_pickle.RefusedPickle, match="posix.system"):
        safe_pickle.load_npz(bad)
    assert not flag.exists()

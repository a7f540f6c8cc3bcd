"""A restricted unpickler for the pickle-bearing datasets (OakInk, GRAB, HO-3D) and the MANO model.

Loading a pickle runs whatever callables it names, so `pickle.load` of a downloaded file is code
execution. This loader admits only the globals that rebuild numpy arrays, numpy scalars and dtypes,
scipy sparse matrices and a few inert builtins; chumpy objects (MANO's `shapedirs` and friends) are
read as placeholders and replaced by the array they hold, so chumpy need not be installed. Anything
else is refused with an error naming the file and the global it asked for, before it is called.

    from hoi import safe_pickle
    data = safe_pickle.load(path)            # a .pkl file (latin1, as Python 2 pickles need)
    arrays = safe_pickle.load_npz(path)      # an .npz whose members may be object arrays
"""
from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path

from schemas.errors import DatasetError


class RefusedPickle(DatasetError, pickle.UnpicklingError):
    """A pickle asked for a global outside the admitted set, or was not a readable pickle."""

    def __init__(self, source, reason: str):
        super().__init__(f"{source}: {reason}")
        self.source, self.reason = str(source), reason


def _numpy(module: str, name: str):
    import numpy as np

    if module == "numpy":
        return getattr(np, name)
    # numpy 1.x pickles say numpy.core.*, numpy 2.x pickles numpy._core.*; both resolve to numpy._core
    import importlib

    return getattr(importlib.import_module(module.replace("numpy.core", "numpy._core", 1)), name)


def _scipy_sparse(module: str, name: str):
    import scipy.sparse

    return getattr(scipy.sparse, name)


def _builtin(module: str, name: str):
    import builtins

    return getattr(builtins, name)


def _codecs_encode(module: str, name: str):
    import codecs

    return codecs.encode


def _copyreg(module: str, name: str):
    import copyreg

    return getattr(copyreg, name)


_NUMPY_MODULES = ("numpy.core.multiarray", "numpy._core.multiarray", "numpy.core.numeric", "numpy._core.numeric")
ADMITTED = {
    **{(m, "_reconstruct"): _numpy for m in _NUMPY_MODULES[:2]},
    **{(m, "scalar"): _numpy for m in _NUMPY_MODULES[:2]},
    **{(m, "_frombuffer"): _numpy for m in _NUMPY_MODULES[2:]},
    ("numpy", "ndarray"): _numpy, ("numpy", "dtype"): _numpy,
    **{(f"scipy.sparse{sub}", cls): _scipy_sparse
       for cls in ("csc_matrix", "csr_matrix", "coo_matrix")
       for sub in ("", f".{cls[:3]}", f"._{cls[:3]}")},
    ("_codecs", "encode"): _codecs_encode,   # protocol-2 pickles spell bytes as encode(text, 'latin1')
    # `_reconstructor(cls, base, state)` only instantiates classes that themselves passed this table
    ("copy_reg", "_reconstructor"): _copyreg, ("copyreg", "_reconstructor"): _copyreg,
    **{(m, n): _builtin for m in ("builtins", "__builtin__")
       for n in ("object", "set", "frozenset", "complex", "slice")},
}


class ChumpyValue:
    """Stands in for a chumpy object while unpickling; keeps only the array it holds (`x`)."""

    def __init__(self, *args, **kwargs):
        self.state = None

    def __setstate__(self, state):
        self.state = state


class _Restricted(pickle.Unpickler):
    def __init__(self, file, source: Path):
        super().__init__(file, encoding="latin1")
        self.source = source

    def find_class(self, module: str, name: str):
        if module.split(".")[0] == "chumpy":
            return ChumpyValue
        resolve = ADMITTED.get((module, name))
        if resolve is None:
            raise RefusedPickle(self.source, f"refused to unpickle: it asks for the global '{module}.{name}'; "
                                             f"only numpy/scipy array types are admitted (pickled code is never run)")
        return resolve(module, name)


def loads(data: bytes, source: Path | str = "<bytes>"):
    """Unpickle `data` with the restricted loader; `source` names it in errors."""
    return _unchumpy(_load(io.BytesIO(data), Path(source)), Path(source))


def load(path: Path | str):
    """Unpickle a file with the restricted loader."""
    path = Path(path)
    with open(path, "rb") as f:
        return _unchumpy(_load(f, path), path)


def _load(file, source: Path):
    try:
        return _Restricted(file, source).load()
    except RefusedPickle:
        raise
    except (EOFError, pickle.UnpicklingError, ValueError, TypeError, AttributeError, IndexError, KeyError) as e:
        raise RefusedPickle(source, f"not a readable pickle ({type(e).__name__}: {e}); truncated or damaged?") from None


def _unchumpy(obj, source: Path):
    """Replace every chumpy placeholder by its array, through dicts, lists and tuples."""
    import numpy as np

    if isinstance(obj, ChumpyValue):
        state = obj.state if isinstance(obj.state, dict) else {}
        if "x" not in state:
            raise RefusedPickle(source, "a chumpy object holds no array value 'x'")
        return np.asarray(state["x"])
    if isinstance(obj, dict):
        return {k: _unchumpy(v, source) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_unchumpy(v, source) for v in obj)
    if isinstance(obj, np.ndarray) and obj.dtype == object:
        out = np.empty(obj.shape, dtype=object)
        for idx, v in np.ndenumerate(obj):
            out[idx] = _unchumpy(v, source)
        return out
    return obj


def load_npz(path: Path | str) -> dict:
    """An .npz as {name: array}. Plain members are read with `allow_pickle=False`; object members
    (GRAB stores dicts in 0-d object arrays) go through the restricted unpickler."""
    import numpy as np
    from numpy.lib import format as npformat

    path = Path(path)
    out = {}
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise RefusedPickle(path, f"not a readable .npz ({e}); truncated or damaged?") from None
    with archive:
        for member in archive.namelist():
            name = member[:-4] if member.endswith(".npy") else member
            try:
                with archive.open(member) as f:
                    raw = io.BytesIO(f.read())
                version = npformat.read_magic(raw)
                read_header = npformat.read_array_header_1_0 if version == (1, 0) else npformat.read_array_header_2_0
                shape, fortran, dtype = read_header(raw)
                if dtype.hasobject:
                    value = _unchumpy(_load(raw, Path(f"{path}[{name}]")), path)
                    out[name] = value if isinstance(value, np.ndarray) else np.asarray(value, dtype=object)
                else:
                    raw.seek(0)
                    out[name] = npformat.read_array(raw, allow_pickle=False)
            except RefusedPickle:
                raise
            except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
                raise RefusedPickle(path, f"member {name!r} is not a readable array ({e}); "
                                          "truncated or damaged?") from None
    return out

"""The trusted cache of what the checks compute from hidden inputs and the library alone.

Assignment 4's checks integrate the reduced dynamics of the hidden cases, find the zeros of
their alpha and evaluate the library's alpha, beta, gamma there: about 2 s of CPU in every
fresh re-check interpreter (the planner's import and the robots included), the same numbers
for every student. :func:`value` computes such a value once and keeps it in
``<folder>/hidden_values.json``, the folder that :func:`use_cache` names (the re-check passes
the course's grading state, ``grading/cache``, as for the library's call graph).

The file is keyed by :func:`cache_key` (every library source, this folder's ``reference.py``
and this module, the versions of Python, numpy and scipy) and sealed by a digest of its
content: a file with another key, a broken seal or any other form is ignored and rewritten.
Like the call-graph cache, the seal catches a stale or damaged file, not a forger: the folder
must be one that no student code can write (the sandbox never sees the course folder). Without
a folder (``build_sources.py``, the tests) every value is computed, and kept in memory only.
It is not a committed file: its floats come from numerical solves whose last digits differ
between machines, and every edit of the library changes them.

Examples
--------
>>> import numpy as np
>>> kept = _decode(_encode((np.array([[0.1, 2.0]]), {"m": 3e-3})))
>>> kept[0].tolist(), kept[0].shape, kept[1]
([[0.1, 2.0]], (1, 2), {'m': 0.003})
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np

__all__ = ["CACHE_NAME", "use_cache", "cache_key", "value"]

CACHE_NAME = "hidden_values.json"
FORMAT = 1
_STATE: dict = {"folder": None, "entries": None}
_MEMORY: dict = {}


def use_cache(folder):
    """Keep the values in ``folder`` (None: in memory only), for every later :func:`value` here."""
    folder = Path(folder) if folder is not None else None
    if folder != _STATE["folder"]:
        _STATE.update(folder=folder, entries=None)
        _MEMORY.clear()


def cache_key():
    """sha256 of what the values are computed from: the library's sources, the references, the versions."""
    import scipy

    from butterfly_grading.library_calls import source_digest

    digest = hashlib.sha256(f"{FORMAT} {sys.version} numpy {np.__version__} scipy {scipy.__version__}".encode())
    digest.update(source_digest().encode())
    for path in (Path(__file__), Path(__file__).with_name("reference.py")):
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()


def _seal(key, entries):
    return hashlib.sha256(json.dumps({"key": key, "entries": entries}, sort_keys=True).encode()).hexdigest()


def _encode(item):
    """Plain JSON of a value: float arrays, tuples, lists, string-keyed dicts, floats and ints (exact: floats by repr)."""
    if isinstance(item, np.ndarray):
        if item.dtype.kind not in "fi":
            raise TypeError(f"cannot keep an array of {item.dtype}")
        return {"array": item.astype(float).tolist(), "shape": list(item.shape)}
    if isinstance(item, tuple):
        return {"tuple": [_encode(v) for v in item]}
    if isinstance(item, list):
        return {"list": [_encode(v) for v in item]}
    if isinstance(item, dict) and all(isinstance(k, str) for k in item):
        return {"dict": {k: _encode(v) for k, v in item.items()}}
    if isinstance(item, (bool, np.bool_)):
        raise TypeError("cannot keep a bool")
    if isinstance(item, (int, float, np.integer, np.floating)):
        return {"float": float(item)}
    if isinstance(item, str):
        return {"str": item}
    raise TypeError(f"cannot keep a {type(item).__name__}")


def _decode(node):
    kind = next(k for k in node if k != "shape")
    content = node[kind]
    if kind == "array":
        return np.array(content, dtype=float).reshape(node["shape"])
    if kind == "tuple":
        return tuple(_decode(v) for v in content)
    if kind == "list":
        return [_decode(v) for v in content]
    if kind == "dict":
        return {k: _decode(v) for k, v in content.items()}
    if kind == "float":
        return float(content)
    if kind == "str":
        return str(content)
    raise ValueError(f"unknown node {kind!r}")


def _path():
    return _STATE["folder"] / CACHE_NAME


def _entries():
    """The file's entries if its key is this code's and its seal holds, else ``{}`` (read once per folder)."""
    if _STATE["entries"] is None:
        entries = {}
        try:
            data = json.loads(_path().read_text())
            if (isinstance(data, dict) and data.get("key") == cache_key() and isinstance(data.get("entries"), dict)
                    and data.get("seal") == _seal(data["key"], data["entries"])):
                entries = data["entries"]
        except (OSError, ValueError, TypeError):
            pass
        _STATE["entries"] = entries
    return _STATE["entries"]


def _write(entries):
    path = _path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        key = cache_key()
        temporary = path.with_name(f".{CACHE_NAME}.{os.getpid()}")
        temporary.write_text(json.dumps({"key": key, "entries": entries, "seal": _seal(key, entries)}, sort_keys=True))
        os.replace(temporary, path)  # concurrent re-checks: each writes a whole file, the last one stays
    except OSError:
        pass  # a read-only folder: the value was computed, only the next interpreter pays again


def value(name, compute):
    """The value ``compute()`` under ``name`` (its inputs written into it), from the cache when fresh.

    Parameters
    ----------
    name : str
        Unique for what ``compute`` computes, e.g. ``"final_state icra2015_level 0.2 1.6 1.5"``.
    compute : callable
        Returns a float array, float, or tuple, list or dict of them.
    """
    if name in _MEMORY:
        return _MEMORY[name]
    if _STATE["folder"] is None:
        _MEMORY[name] = computed = compute()
        return computed
    entries = _entries()
    if name in entries:
        try:
            _MEMORY[name] = found = _decode(entries[name])
            return found
        except (ValueError, TypeError, AttributeError, KeyError, StopIteration):
            pass  # a malformed entry (the seal held: written by another version of this module): computed again
    computed = compute()
    entries[name] = _encode(computed)
    _write(entries)
    _MEMORY[name] = computed
    return computed

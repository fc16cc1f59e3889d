"""The registry of the course's assignments: one folder each in ``assignments/``, next to this package.

A folder ``assignments/<assignment>/`` may hold ``checks.py`` (its items' checks) and ``mistakes.py``
(its catalogue, ``CATALOGUE``); :func:`modules` loads them by path (the folder names are no Python
package), once per interpreter. Nothing else in the course lists the assignments.

Examples
--------
>>> sorted(modules("checks"))[:2]
['a1', 'a2']
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

__all__ = ["COURSE", "folders", "short_name", "modules"]

#: The course folder (the one holding this package and ``assignments/``).
COURSE = Path(__file__).resolve().parent.parent


def folders():
    """The assignment folders, sorted by name."""
    return sorted(p for p in (COURSE / "assignments").iterdir() if p.is_dir() and not p.name.startswith((".", "_")))


def short_name(folder):
    """``a1`` for ``a1_curve_geometry``: the key of the checks and the catalogue."""
    return Path(folder).name.split("_")[0]


def modules(kind):
    """``{short name: module}`` of every assignment folder holding ``<kind>.py``, loaded once."""
    found = {}
    for folder in folders():
        path = folder / f"{kind}.py"
        if not path.is_file():
            continue
        name = f"checks._assignments.{folder.name}.{kind}"
        module = sys.modules.get(name)
        if module is None:
            spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[name]
                raise
        found[short_name(folder)] = module
    return found

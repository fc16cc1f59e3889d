"""Meta-tests of the documentation, in the style of python-control's ``docstrings_test``.

- every module of ``butterfly_edu`` and ``butterfly_grading`` has a docstring with an ``Examples`` section and an ``__all__``;
- every function, class and module named in an ``__all__`` has a docstring of its own;
- the doctests of every module pass;
- the README's example runs, and the README's test command is the one CI runs.

Data objects in an ``__all__`` (dicts, tuples) cannot carry a docstring and are not checked.
"""
from __future__ import annotations

import dataclasses
import doctest
import importlib
import inspect
import os
import pkgutil
import re
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import butterfly_edu  # noqa: E402
import butterfly_grading  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

DOCTEST_FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE | doctest.IGNORE_EXCEPTION_DETAIL


def _module_names():
    names = []
    for package in (butterfly_edu, butterfly_grading):
        names.append(package.__name__)
        for info in pkgutil.walk_packages(package.__path__, prefix=f"{package.__name__}."):
            if not any(part.startswith("_") for part in info.name.split(".")):
                names.append(info.name)
    return names


MODULES = _module_names()


def _import(name):
    return importlib.import_module(name)


def _own_docstring(obj):
    """The object's own docstring: not inherited, and not the signature a dataclass makes up."""
    doc = obj.__doc__ if inspect.isclass(obj) else inspect.getdoc(obj)
    if inspect.isclass(obj) and "__doc__" not in vars(obj):
        doc = None
    if doc and dataclasses.is_dataclass(obj) and doc.startswith(f"{obj.__name__}("):
        doc = None  # dataclasses write "Name(field: type, ...)" when there is no docstring
    return (doc or "").strip()


def _public_api():
    for module_name in MODULES:
        try:
            module = _import(module_name)
        except Exception:  # noqa: BLE001 - reported by test_public_name_has_docstring (and the other tests)
            yield module_name, None
            continue
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name, None)
            if inspect.isclass(obj) or inspect.isroutine(obj) or inspect.ismodule(obj):
                yield module_name, name


def test_the_module_list_is_complete():
    for expected in ("geometry", "parameters", "robot", "servo", "reduced", "cli"):
        assert f"butterfly_edu.{expected}" in MODULES
    for expected in ("cli", "course", "collect", "autograde", "rescore", "feedback", "report", "results", "records",
                     "sandbox"):
        assert f"butterfly_grading.{expected}" in MODULES


@pytest.mark.parametrize("module_name", MODULES)
def test_module_docstring_has_examples(module_name):
    doc = _import(module_name).__doc__ or ""
    assert doc.strip(), f"{module_name} has no module docstring"
    assert re.search(r"^Examples\n-{3,}$", doc, re.MULTILINE), f"{module_name}: no numpydoc 'Examples' section"


@pytest.mark.parametrize("module_name", MODULES)
def test_module_defines___all__(module_name):
    module = _import(module_name)
    assert isinstance(getattr(module, "__all__", None), (list, tuple)), f"{module_name} has no __all__"
    missing = [name for name in module.__all__ if not hasattr(module, name)]
    assert not missing, f"{module_name}.__all__ names undefined objects: {missing}"
    assert len(set(module.__all__)) == len(module.__all__), f"{module_name}.__all__ has duplicates"


@pytest.mark.parametrize(("module_name", "name"), list(_public_api()))
def test_public_name_has_docstring(module_name, name):
    module = _import(module_name)
    if name is None:
        pytest.fail(f"{module_name} could not be imported")  # pragma: no cover
    obj = getattr(module, name)
    assert _own_docstring(obj), f"{module_name}.{name} has no docstring"


@pytest.mark.parametrize("module_name", MODULES)
def test_doctests(module_name):
    module = _import(module_name)
    result = doctest.testmod(module, optionflags=DOCTEST_FLAGS, report=False)
    assert result.attempted > 0, f"{module_name} has no doctest example"
    assert result.failed == 0, f"{result.failed} of {result.attempted} doctest examples of {module_name} failed (see stdout)"


# -- README ---------------------------------------------------------------------------------------
def _readme():
    return (ROOT / "README.md").read_text(encoding="utf-8")


def test_readme_example_runs(tmp_path, monkeypatch):
    section = re.search(r"^## Public API\n(.*?)(?=^## )", _readme(), re.MULTILINE | re.DOTALL)
    assert section, "README.md has no '## Public API' section"
    blocks = re.findall(r"```python\n(.*?)```", section.group(1), re.DOTALL)
    assert blocks, "README.md's Public API section has no ```python example"
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], "README.md (Public API example)", "exec"), {"__name__": "readme_example"})


def test_readme_test_command_is_what_ci_runs():
    readme = _readme()
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "./course test" in readme and "./course lab" in readme
    commands = [line.strip() for line in ci.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    assert "./course test" in commands


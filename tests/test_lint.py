"""Static checks that run with the suite: ruff on the code, mypy on the public API's type hints.

Both tools are pinned in environment.txt and configured in pyproject.toml (ruff's rules are the
ones the code's ``# noqa`` markers assume). The lecture sources are linted by tests/test_lectures.py
through jupytext; the assignment masters here, with grader/masters_ruff.toml.
"""
from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import butterfly_edu

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def test_ruff_finds_nothing_in_the_library_tests_benchmarks_and_grader():
    done = subprocess.run([str(BIN / "ruff"), "check", "--no-cache", "butterfly_edu", "butterfly_grading", "tests", "benchmarks", "grader",
                           "deploy"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]


@pytest.mark.slow
def test_mypy_accepts_the_public_api():
    done = subprocess.run([sys.executable, "-m", "mypy", "--no-incremental"], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]


def _public_callables():
    for name in butterfly_edu.__all__:
        obj = getattr(butterfly_edu, name)
        if inspect.isfunction(obj):
            yield name, obj
        elif inspect.isclass(obj) and not issubclass(obj, BaseException):
            for attribute, member in vars(obj).items():
                function = member.__func__ if isinstance(member, (classmethod, staticmethod)) else member
                if isinstance(member, property):
                    function = member.fget
                if inspect.isfunction(function) and (not attribute.startswith("_") or attribute == "__init__"):
                    yield f"{name}.{attribute}", function


def test_every_exported_function_and_method_has_type_hints():
    """A hint on every parameter and on the return, for all that butterfly_edu exports."""
    missing = []
    for name, function in _public_callables():
        signature = inspect.signature(function)
        unannotated = [p for p in signature.parameters if p not in ("self", "cls")
                       and signature.parameters[p].annotation is inspect.Parameter.empty
                       and signature.parameters[p].kind not in (inspect.Parameter.VAR_KEYWORD,)]
        if unannotated or signature.return_annotation is inspect.Signature.empty:
            missing.append(f"{name}{signature}")
    assert not missing, "\n".join(missing)


def test_assignment_masters_pass_ruff(tmp_path):
    """The code of every text master (solutions, visible and hidden tests), as ruff reads a notebook."""
    jupytext = pytest.importorskip("jupytext")
    masters = [path for path in sorted((ROOT / "grader" / "assignments").glob("*/*.md"))
               if path.read_text().startswith("---\njupytext:")]
    assert len(masters) >= 6, masters
    for path in masters:
        jupytext.write(jupytext.read(path, fmt="md:myst"), tmp_path / f"{path.parent.name}.ipynb", fmt="ipynb")
    done = subprocess.run([str(BIN / "ruff"), "check", "--no-cache", "--output-format", "concise", "--config",
                           str(ROOT / "grader" / "masters_ruff.toml"), str(tmp_path)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]

"""Grading is a package of its own (``butterfly_grading``), an optional extra of the course.

- importing every module of the physics library ``butterfly_edu`` loads neither
  ``butterfly_grading`` nor nbgrader (a student or lab install has neither);
- no file of ``butterfly_edu/`` imports ``butterfly_grading`` (an AST scan: commented or quoted
  names do not count, ``import``, ``from ... import`` and ``__import__``/``import_module`` calls do);
- ``butterfly-edu grade`` without the extra prints one line naming the install command and exits 2,
  with or without the package itself.
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HINT = "the grading tools are not installed: pip install butterfly-edu[grading]"

IMPORT_EVERYTHING = r"""
import json, pkgutil, sys
import butterfly_edu
failed = {}
names = []
for info in pkgutil.walk_packages(butterfly_edu.__path__, prefix="butterfly_edu.", onerror=lambda name: None):
    names.append(info.name)
    try:
        __import__(info.name)
    except Exception as error:  # noqa: BLE001 - reported below
        failed[info.name] = repr(error)
loaded = sorted(n for n in sys.modules if n.partition(".")[0] in ("butterfly_grading", "nbgrader"))
print(json.dumps({"names": names, "failed": failed, "loaded": loaded}))
"""


def test_importing_the_whole_library_loads_neither_grading_nor_nbgrader():
    done = subprocess.run([sys.executable, "-c", IMPORT_EVERYTHING], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    # the walk reached the library's modules, subpackages included (else the check below means nothing)
    assert {"butterfly_edu.cli", "butterfly_edu.geometry", "butterfly_edu.solution"} <= set(result["names"])
    assert any(name.startswith("butterfly_edu.rig.") for name in result["names"])
    assert not result["failed"], result["failed"]
    assert result["loaded"] == [], f"importing butterfly_edu loaded {result['loaded']}"


def _imported_modules(tree):
    """Every module name an AST imports: import statements and calls of __import__/import_module on a literal."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            function = node.func
            name = function.id if isinstance(function, ast.Name) else getattr(function, "attr", "")
            if name in ("__import__", "import_module") and isinstance(node.args[0].value, str):
                yield node.args[0].value


def test_the_scan_sees_every_form_of_import():
    tree = ast.parse("import butterfly_grading.autograde\nfrom butterfly_grading import cli\n"
                     "__import__('butterfly_grading.records')\nimportlib.import_module('butterfly_grading')\n"
                     "# import butterfly_grading\ntext = 'import butterfly_grading'\n")
    assert list(_imported_modules(tree)) == ["butterfly_grading.autograde", "butterfly_grading", "butterfly_grading.records",
                                             "butterfly_grading"]


def test_no_library_file_imports_the_grading_package():
    files = sorted((ROOT / "butterfly_edu").rglob("*.py"))
    assert len(files) > 20
    offenders = []
    for path in files:
        for name in _imported_modules(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if name.partition(".")[0] in ("butterfly_grading", "nbgrader"):
                offenders.append(f"{path.relative_to(ROOT)}: {name}")
    assert not offenders, offenders


@pytest.mark.parametrize("hidden", [("nbgrader",), ("butterfly_grading", "nbgrader")],
                         ids=["package-without-extra", "no-package"])
@pytest.mark.parametrize("argv", [["grade", "--help"], ["grade", "report", "a1_curve_geometry"]])
def test_grade_without_the_extra_prints_one_line_and_exits_2(hidden, argv):
    # sys.modules[name] = None is how Python marks a module as absent: import raises
    # ModuleNotFoundError and importlib.util.find_spec returns None, as on an install without it.
    code = (f"import sys\nfor name in {hidden!r}:\n    sys.modules[name] = None\n"
            f"from butterfly_edu.cli import main\nsys.exit(main({argv!r}))\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr.strip() == HINT, done.stderr
    assert done.stdout == ""


def test_grade_help_with_the_extra_lists_the_steps():
    done = subprocess.run([str(Path(sys.executable).parent / "butterfly-edu"), "grade", "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    for step in ("release", "collect", "autograde", "verify", "feedback", "export", "report"):
        assert step in done.stdout

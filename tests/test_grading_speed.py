"""Speed changes of the grading pipeline that must not change what it computes.

The numbers are in docs/benchmarks.md (benchmarks/bench_grading.py, bench_sandbox.py,
bench_autograde.py); here only what each change must keep: the re-check finds the same hidden
tests without nbformat and imports neither nbformat nor nbgrader, and a worker's private
gradebooks skip fsync while other SQLite databases keep it.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_expected_items_read_as_json_equal_nbformat_and_is_test_cell():
    """The re-check reads the masters' hidden tests without nbformat; the same items as nbformat's reading."""
    import nbformat

    from butterfly_grading.preprocessors import is_test_cell
    from butterfly_grading.protocol import hidden_item, master_folder
    from butterfly_grading.verify import expected_items

    course = ROOT / "grader"
    masters = sorted(path for folder in (course / "source").iterdir() for path in
                     master_folder(course, folder.name).glob("*.ipynb"))
    assert len(masters) >= 6
    for path in masters:
        notebook = nbformat.read(path, as_version=4)
        expected = {cell.metadata["nbgrader"]["grade_id"]: hidden_item(cell.source) for cell in notebook.cells
                    if is_test_cell(cell) and hidden_item(cell.source)}
        assert expected and expected_items(course, path.parent.name, path.stem) == expected, path


@pytest.mark.nbgrader
def test_the_verify_interpreter_imports_neither_nbformat_nor_nbgrader(tmp_path):
    """Their import (nbformat's schema validator, nbgrader's apps) cost each re-check interpreter ~1.5 s CPU."""
    manifest = tmp_path / "manifest.json"
    manifest.write_text('{"0/curve_geometry": {"records": null, "assignment": "a1_curve_geometry", '
                        '"notebook": "curve_geometry"}}')
    code = ("import sys\nfrom butterfly_grading import verify\n"
            f"verify.main([{str(ROOT / 'grader')!r}, '--batch', {str(manifest)!r}])\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('nbformat', 'nbgrader', 'jsonschema')))")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stderr[-2000:]
    verdicts, imported = done.stdout.strip().splitlines()[-2:]
    assert '"no answer recorded"' in verdicts  # it did score: every item 0 without a record
    assert imported == "[]", imported


def test_a_worker_writes_its_private_gradebooks_without_fsync_and_only_after_it_asked():
    """worker.unsynced_gradebooks: SQLite connections opened afterwards have synchronous=OFF (0); before, FULL (2)."""
    from sqlalchemy import create_engine, event, text
    from sqlalchemy.engine import Engine

    from butterfly_grading.worker import unsynced_gradebooks

    folder = Path(tempfile.mkdtemp())

    def synchronous(name):
        engine = create_engine(f"sqlite:///{folder / name}")
        try:
            with engine.connect() as connection:
                return connection.execute(text("PRAGMA synchronous")).scalar()
        finally:
            engine.dispose()

    assert synchronous("before.db") == 2
    listener = unsynced_gradebooks()
    try:
        assert synchronous("worker.db") == 0
    finally:
        event.remove(Engine, "connect", listener)  # this test process is no worker
    assert synchronous("after.db") == 2

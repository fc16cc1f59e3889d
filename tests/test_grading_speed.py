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


def test_the_call_graph_cache_holds_the_parsed_graph_and_a_stale_or_edited_file_is_rebuilt(tmp_path, monkeypatch):
    """The re-check's cache of the library's call graph (0.5 s of CPU per interpreter otherwise) never changes a rule.

    Whatever the file holds, :func:`call_graph` returns the graph that parsing the library gives: a file
    whose content was edited (its seal no longer matches), or that was made for other library sources
    (its key), or that is no cache at all, is ignored and rewritten.
    """
    import json
    import shutil

    from butterfly_grading import library_calls as lc

    riccati, lqr = "butterfly_edu.stabilization.periodic_riccati", "butterfly_edu.stabilization.periodic_lqr_gains"
    lc.use_graph_cache(None)
    parsed = lc.call_graph()
    cache = tmp_path / lc.GRAPH_CACHE_FILE
    parses = []

    class Parsed:  # the parse, counted (the graph is the one parsed above: a parse costs ~0.5 s here)
        def __init__(self, root):
            parses.append(root)
            self.nodes = parsed

        def edges(self, name):
            return parsed[name]

    monkeypatch.setattr(lc, "_Graph", Parsed)
    try:
        lc.use_graph_cache(tmp_path)
        assert lc.call_graph() == parsed and cache.is_file() and len(parses) == 1
        lc.use_graph_cache(tmp_path)  # a fresh start of the same interpreter state: read from the file, no parse
        assert lc.call_graph() == parsed and len(parses) == 1
        stored = json.loads(cache.read_text())
        assert stored["key"] == lc.source_digest() and riccati in stored["edges"][lqr]

        def forged(key, seal_key):
            edges = dict(stored["edges"], **{lqr: []})  # the Riccati sweep would no longer forbid its caller
            return {**stored, "key": key, "edges": edges, "seal": lc._graph_seal(seal_key, edges)}

        for content in (forged(stored["key"], "another key"),  # edited: the seal is not this content's
                        forged("another library", "another library"),  # sealed, but for other sources
                        {"edges": "not a graph"}, "[1, 2"):
            cache.write_text(content if isinstance(content, str) else json.dumps(content))
            lc.use_graph_cache(tmp_path)
            graph = lc.call_graph()
            assert graph == parsed and riccati in graph[lqr], content if isinstance(content, str) else content["key"]
            assert len(parses) == 2
            parses.pop()
            assert json.loads(cache.read_text())["seal"] == stored["seal"]  # rewritten with the parsed graph
            assert lqr in lc.derived_forbidden_set((riccati,))
    finally:
        lc.use_graph_cache(None)
    # another library source (one comment added) is another key
    library = tmp_path / "butterfly_edu"
    shutil.copytree(lc._library_root(), library, ignore=shutil.ignore_patterns("__pycache__"))
    assert lc.source_digest(library) == lc.source_digest()
    with open(library / "geometry.py", "a") as handle:
        handle.write("# a comment\n")
    assert lc.source_digest(library) != lc.source_digest()


def test_the_trusted_recheck_keeps_its_graph_cache_in_the_courses_grading_state():
    """Where no sandboxed kernel can write: the course's grading state, also for autograde's private copy."""
    from butterfly_grading import rescore
    from butterfly_grading.protocol import state_folder

    course = ROOT / "grader"
    assert rescore.graph_cache_folder(course) == state_folder(course) / "cache"
    autograde = (ROOT / "butterfly_grading" / "autograde.py").read_text()
    assert "cache_folder=graph_cache_folder(course.root)" in autograde  # not the private copy, which is deleted

"""Re-check recorded answers in a fresh interpreter that no student code has touched.

    python -m butterfly_edu.grading.verify COURSE RECORDS.json [--module checks.items]
    python -m butterfly_edu.grading.verify COURSE --batch MANIFEST.json   # {"key": "records.json", ...}

prints ``{grade_id: {"item", "score"|"error"}}`` (batch: ``{key: {...}}``) as JSON;
one interpreter re-checks a whole batch, so the checks are imported once. The checks are imported
from the course folder given on the command line (its ``checks`` package), never
from this package.

Examples
--------
>>> from butterfly_edu.grading.verify import verify_records
>>> callable(verify_records)
True
"""
from __future__ import annotations

import contextlib
import io
import json
import sys
import warnings

__all__ = ['verify_records', 'main']


def verify_records(course, records, module="checks.items"):
    """Re-check recorded answers with the course's checks; returns the score of each item."""
    import importlib

    if str(course) not in sys.path:
        sys.path.insert(0, str(course))
    checks = importlib.import_module(module)
    from .recorder import value_of

    results = {}
    for grade_id, record in records.items():
        item, kind = record.get("item"), record.get("kind")
        if kind in ("test-failed", "not-run"):
            results[grade_id] = {"item": item, "score": None, "note": kind}
            continue
        namespace = {}
        try:
            if kind != "missing":
                namespace[record.get("answer", item)] = value_of(record)
            with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                score = float(checks.grade(item, namespace))
            results[grade_id] = {"item": item, "score": score}
        except Exception as error:  # noqa: BLE001 - an unreadable record is a finding, not a crash
            results[grade_id] = {"item": item, "score": 0.0, "error": f"{type(error).__name__}: {error}"[:300]}
    return results


def main(argv=None):
    """Entry point of the fresh interpreter: read records, re-check them, write the verdicts."""
    argv = list(sys.argv[1:] if argv is None else argv)
    module = "checks.items"
    if "--module" in argv:
        i = argv.index("--module")
        module = argv[i + 1]
        del argv[i:i + 2]
    if "--batch" in argv:
        argv.remove("--batch")
        course, manifest = argv
        with open(manifest) as handle:
            files = json.load(handle)
        out = {}
        for key, path in files.items():
            try:
                with open(path) as handle:
                    out[key] = verify_records(course, json.load(handle), module)
            except Exception as error:  # noqa: BLE001 - one unreadable file is reported, the batch goes on
                out[key] = {"error": f"{type(error).__name__}: {error}"[:300]}
        print(json.dumps(out))
        return 0
    course, path = argv
    with open(path) as handle:
        records = json.load(handle)
    print(json.dumps(verify_records(course, records, module)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Tamper records of assignments 5 and 6 survive the fresh re-check (no false "tampered" flag).

Assignment 5 answers a dict, assignment 6 a function, an array and a file path;
each is recorded as the kernel would, then re-checked by ``python -m
butterfly_edu.grading.verify`` in a fresh interpreter, which must give the
scores that the checks give here.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from butterfly_edu.grading.recorder import dump, load, make_record

ROOT = Path(__file__).resolve().parents[1]
GRADER = ROOT / "grader"
sys.path.insert(0, str(GRADER))

from checks import items, reference as ref  # noqa: E402


def test_dicts_round_trip():
    choice = {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 1.5, "weights": np.array([1.0, 2.0])}
    again = load(json.loads(json.dumps(dump(choice))))
    assert again.keys() == choice.keys() and again["parameters"] == (0.03,)
    assert np.array_equal(again["weights"], choice["weights"])


def test_a_file_answer_is_recorded_by_its_content(tmp_path):
    path = tmp_path / "lab_solution.json"
    path.write_text('{"schema": "x"}')
    record = make_record("solution_file", {"solution_file": str(path)}, course_root=str(GRADER))
    assert record["answer"] == "solution_file"
    assert record["kind"] == "file" and record["content"] == '{"schema": "x"}' and record["name"] == path.name
    missing = make_record("solution_file", {"solution_file": str(tmp_path / "none.json")}, course_root=str(GRADER))
    assert "file_error" in missing and "content" not in missing


@pytest.mark.nbgrader
def test_assignment_5_and_6_records_re_check_to_the_same_scores(tmp_path):
    from butterfly_edu.solution import Solution
    from butterfly_edu.stabilization import OrbitalStabilizer, periodic_lqr_gains

    lin = ref.lab_linearization()
    gains, _, _ = periodic_lqr_gains(lin, np.diag([1.0, 10.0, 1.0]), 10.0)
    solution_file = tmp_path / "lab_solution.json"
    controller = OrbitalStabilizer.from_gains(ref.planning_robot(), ref.lab_orbit(), lin, gains)
    Solution.from_orbit(ref.planning_robot(), "nearly_level", (0.03,), ref.lab_orbit(), controller).save(solution_file)
    namespace = {"servo_choice": dict(ref.LAB_CHOICE), "transverse_coordinates": ref.lab_transverse,
                 "gains": gains, "solution_file": str(solution_file)}
    graded = {"test_closure": ("closure", "servo_choice"), "test_transverse_coordinates": ("transverse_coordinates",) * 2,
              "test_robustness": ("robustness", "gains"), "test_solution_file": ("solution_file",) * 2}
    records, expected = {}, {}
    for grade_id, (item, answer) in graded.items():
        records[grade_id] = make_record(item, namespace, course_root=str(GRADER))  # as the recorder cell does
        expected[grade_id] = items.grade(item, {items.ANSWER_OF.get(item, item): namespace[answer]})
    assert expected == {"test_closure": 1.0, "test_transverse_coordinates": 3.0, "test_robustness": 2.0,
                        "test_solution_file": 1.0}
    solution_file.unlink()  # the fresh check must use the recorded content, not the original file
    records_file = tmp_path / "records.json"
    records_file.write_text(json.dumps(records))
    result = subprocess.run([sys.executable, "-m", "butterfly_edu.grading.verify", str(GRADER), str(records_file)],
                            capture_output=True, text=True, timeout=300, check=True)
    fresh = json.loads(result.stdout)
    assert {grade_id: verdict["score"] for grade_id, verdict in fresh.items()} == expected, fresh

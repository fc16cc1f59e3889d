"""Every nbgrader setting of the butterfly-edu course, in one place.

Run nbgrader from this directory (``python -m nbgrader ...``). The released
student versions go to ``../exercises``.
"""
import os

from nbgrader.preprocessors import (AssignLatePenalties, CheckCellMetadata, ClearHiddenTests, Execute, GetGrades,
                                    IgnorePattern, LimitOutput, SaveAutoGrades)
from nbconvert.preprocessors import ClearMetadataPreprocessor, CSSHTMLHeaderPreprocessor

from butterfly_grading.preprocessors import (HarmlessStderr, HarvestAnswers, RecordAnswers, ScrubTracebacks,
                                                 TruncateOutputs)

c = get_config()  # noqa: F821 - provided by traitlets when nbgrader loads this file

c.CourseDirectory.course_id = "butterfly-edu"
c.CourseDirectory.root = os.path.dirname(os.path.abspath(__file__))
c.CourseDirectory.source_directory = "source"
c.CourseDirectory.release_directory = os.path.join("..", "exercises")
c.CourseDirectory.submitted_directory = "submitted"
c.CourseDirectory.autograded_directory = "autograded"
c.CourseDirectory.feedback_directory = "feedback"
# No db_assignments: nbgrader 0.9 ignores it (with a warning on every command); an assignment enters the
# gradebook when `generate_assignment` (`butterfly-edu grade release`) first runs on it.

# The stub students see in each solution cell.
c.ClearSolutions.code_stub = {"python": "# YOUR CODE HERE\nraise NotImplementedError(\"not implemented yet\")"}
c.ClearSolutions.text_stub = "YOUR ANSWER HERE"

# One notebook takes ~5 s; a kernel that hangs is stopped.
c.Execute.timeout = 120
c.Execute.allow_errors = True
c.Execute.interrupt_on_timeout = True

# Feedback must not show the hidden tests (nbgrader keeps them in the autograded notebook).
c.GenerateFeedback.preprocessors = [GetGrades, ClearHiddenTests, ScrubTracebacks, CSSHTMLHeaderPreprocessor]
c.ClearHiddenTests.enforce_metadata = False

# -- hardening (see OPERATIONS.md; `butterfly-edu grade autograde` adds the whole-notebook wall-clock
# limit, the memory/CPU-limited grading kernel and the fresh-interpreter re-check of the answers) --
# Deleted or metadata-stripped test cells come back from the gradebook; OverwriteCells already restores
# edited locked cells, changed cell types and points.
c.OverwriteCells.add_missing_cells = True
# nbgrader's pipeline, plus: record each answer the hidden tests saw (RecordAnswers/HarvestAnswers), cut
# huge outputs (LimitOutput counts lines only), and make warnings on stderr of a cell that raised
# nothing harmless (nbgrader scores any stderr as 0).
c.Autograde.autograde_preprocessors = [
    RecordAnswers, Execute, HarvestAnswers, IgnorePattern, ClearMetadataPreprocessor, TruncateOutputs, LimitOutput,
    HarmlessStderr, SaveAutoGrades, AssignLatePenalties, CheckCellMetadata,
]
c.TruncateOutputs.max_chars = 20000
c.LimitOutput.max_lines = 1000
c.LimitOutput.max_traceback = 100

"""Every nbgrader setting of the butterfly-edu course, in one place.

Run nbgrader from this directory (``python -m nbgrader ...``). The released
student versions go to ``../exercises``.
"""
import os

from nbgrader.preprocessors import ClearHiddenTests, GetGrades
from nbconvert.preprocessors import CSSHTMLHeaderPreprocessor

c = get_config()  # noqa: F821 - provided by traitlets when nbgrader loads this file

c.CourseDirectory.course_id = "butterfly-edu"
c.CourseDirectory.root = os.path.dirname(os.path.abspath(__file__))
c.CourseDirectory.source_directory = "source"
c.CourseDirectory.release_directory = os.path.join("..", "exercises")
c.CourseDirectory.submitted_directory = "submitted"
c.CourseDirectory.autograded_directory = "autograded"
c.CourseDirectory.feedback_directory = "feedback"
c.CourseDirectory.db_assignments = [
    dict(name="a1_curve_geometry"), dict(name="a2_energies"), dict(name="a3_lagrange_constraints"),
]

# The stub students see in each solution cell.
c.ClearSolutions.code_stub = {"python": "# YOUR CODE HERE\nraise NotImplementedError(\"not implemented yet\")"}
c.ClearSolutions.text_stub = "YOUR ANSWER HERE"

# One notebook takes ~5 s; a kernel that hangs is stopped.
c.Execute.timeout = 120
c.Execute.allow_errors = True
c.Execute.interrupt_on_timeout = True

# Feedback must not show the hidden tests (nbgrader keeps them in the autograded notebook).
c.GenerateFeedback.preprocessors = [GetGrades, ClearHiddenTests, CSSHTMLHeaderPreprocessor]
c.ClearHiddenTests.enforce_metadata = False

"""Hidden checks of the butterfly-edu nbgrader course (not shipped to students).

The interface the grading operations expect of this package is written down in
``butterfly_grading.protocol`` (``checks.items.grade``, ``checks.items.forbidden_of``,
``checks.hidden_calls``, the answer specs); the hidden test cells call
``butterfly_grading.protocol.hidden_checks().grade(item, globals())``.
"""

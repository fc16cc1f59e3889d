"""Hidden checks of the butterfly-edu nbgrader course (not shipped to students).

The hidden test cells do ``from checks.items import check_M`` after
``course_checks.hidden_checks()`` has put the course root on ``sys.path``.
"""

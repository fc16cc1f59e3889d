"""``butterfly-edu grade ...``: the grading steps of an nbgrader course.

    butterfly-edu grade release [ASSIGNMENT ...]
    butterfly-edu grade collect ASSIGNMENT [--exchange DIR | --zip FILE [--regexp RE]]
    butterfly-edu grade autograde ASSIGNMENT [--student S ...] [--jobs N] [--cell-timeout S]
                                   [--notebook-timeout S] [--memory-mb MB] [--cpu-seconds S] [--no-verify]
                                   [--fresh-processes] [--reset-manual] [--unsandboxed]
    butterfly-edu grade verify ASSIGNMENT [--student S ...]
    butterfly-edu grade feedback ASSIGNMENT [--student S ...]
    butterfly-edu grade export [ASSIGNMENT ...] [--output grades.csv]
    butterfly-edu grade report [ASSIGNMENT ...] [--json]

``--course PATH`` (default: the course found from the working directory by
:func:`butterfly_grading.protocol.find_course_root`: ``grader/`` from the repository's root).
Exit codes: 0 all graded; 1 a step failed; 3 autograde/verify/report found a submission
that is not plainly graded (named in the output).

Examples
--------
>>> from butterfly_grading.cli import build_parser
>>> build_parser().parse_args(["report", "a1_curve_geometry"]).command
'report'
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import require_extra
from .options import DEFAULT_ZIP_REGEXP, Options

require_extra()  # without nbgrader, `butterfly-edu grade` prints the install hint (butterfly_edu.cli)

__all__ = ['build_parser', 'main']


def build_parser():
    """The argument parser of ``butterfly-edu grade``."""
    parser = argparse.ArgumentParser(prog="butterfly-edu grade", description=__doc__.splitlines()[0])
    parser.add_argument("--course", type=Path, default=None, help="the nbgrader course folder")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("release", help="generate the student versions")
    p.add_argument("assignments", nargs="*")
    p = sub.add_parser("collect", help="collect submissions from the exchange or a zip")
    p.add_argument("assignment")
    p.add_argument("--zip", type=Path, help="an LMS download instead of the exchange")
    p.add_argument("--regexp", default=DEFAULT_ZIP_REGEXP, help="student_id/file_id of a path in the zip")
    p.add_argument("--exchange", type=Path, help="the nbgrader exchange root (default: nbgrader's Exchange.root)")
    p = sub.add_parser("autograde", help="autograde all students in parallel")
    p.add_argument("assignment")
    p.add_argument("--student", action="append")
    defaults = Options()
    p.add_argument("--jobs", type=int, default=defaults.jobs)
    p.add_argument("--cell-timeout", type=int, default=defaults.cell_timeout)
    p.add_argument("--notebook-timeout", type=int, default=defaults.notebook_timeout)
    p.add_argument("--memory-mb", type=int, default=defaults.memory_mb)
    p.add_argument("--cpu-seconds", type=int, default=defaults.cpu_seconds)
    p.add_argument("--no-verify", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--fresh-processes", action="store_true",
                   help="one new nbgrader process per student instead of --jobs long-lived workers")
    p.add_argument("--reset-manual", action="store_true",
                   help="drop the manual grades and comments given in formgrader (kept by default)")
    p.add_argument("--unsandboxed", action="store_true",
                   help="run student code without the bubblewrap sandbox (every report row then says so)")
    for name, text in (("verify", "re-check recorded answers in a fresh interpreter"),
                       ("feedback", "HTML feedback without hidden tests")):
        p = sub.add_parser(name, help=text)
        p.add_argument("assignment")
        p.add_argument("--student", action="append")
    p = sub.add_parser("export", help="CSV with per-item scores")
    p.add_argument("assignments", nargs="*")
    p.add_argument("--output", type=Path, default=Path("grades.csv"))
    p = sub.add_parser("report", help="status of every submission")
    p.add_argument("assignments", nargs="*")
    p.add_argument("--json", action="store_true")
    return parser


def main(argv=None) -> int:
    """Run ``butterfly-edu grade ARGS``; returns the exit code (3 when a submission needs attention)."""
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    # the steps after parsing: --help needs none of nbgrader (0.1 s instead of 2 s)
    from .autograde import autograde
    from .collect import collect
    from .course import GradingError, release
    from .feedback import feedback
    from .protocol import CourseNotFound, find_course_root
    from .report import export, format_report, rows
    from .rescore import verify

    try:
        course = args.course or find_course_root()
        if args.command == "release":
            for assignment in release(course, args.assignments or None):
                print(f"released {assignment}")
        elif args.command == "collect":
            if args.zip and args.exchange:
                raise GradingError("collect takes --zip or --exchange, not both")
            students = collect(course, args.assignment, args.zip, args.regexp, exchange=args.exchange)
            print(f"{len(students)} submissions of {args.assignment}")
        elif args.command == "autograde":
            options = Options(jobs=args.jobs, cell_timeout=args.cell_timeout,
                                  notebook_timeout=args.notebook_timeout, memory_mb=args.memory_mb,
                                  cpu_seconds=args.cpu_seconds, verify=not args.no_verify,
                                  progress=not args.no_progress, reuse_processes=not args.fresh_processes,
                                  sandboxed=not args.unsandboxed, reset_manual=args.reset_manual)
            results = autograde(course, args.assignment, args.student, options)
            kept = [r for r in results if r.manual_kept]
            if kept:
                count = results.manual_kept
                print(f"kept {count} manual grade{'s' if count != 1 else ''} and comments from formgrader, of "
                      f"{len(kept)} submission{'s' if len(kept) != 1 else ''} (--reset-manual drops them)")
            elif args.reset_manual:
                print("manual grades and comments were reset (--reset-manual)")
            # the same statuses as `grade report` (gradebook included: written answers to grade by hand)
            graded = {r.student for r in results}
            table = [row for row in rows(course, [args.assignment]) if row.student in graded]
            bad = [row for row in table if row.status != "graded"]
            print(f"autograded {len(results)} submissions of {args.assignment}; {len(bad)} need attention")
            for row in bad:
                print(f"  {row.student}: {row.status}: {'; '.join(row.notes[:3])}")
            return 3 if bad else 0
        elif args.command == "verify":
            found = verify(course, args.assignment, args.student)
            flagged = found.flagged
            for student, items in flagged.items():
                print(f"{student}: re-scored: " + ", ".join(
                    f"{key} ({'none' if change.before is None else f'{change.before:g}'} -> {change.trusted:g})"
                    for key, change in items.items()))
            print(f"verified {len(found.students)} submissions; {len(flagged)} had a gradebook score other than the "
                  "trusted one (now written to the gradebook)")
            return 3 if flagged else 0
        elif args.command == "feedback":
            result = feedback(course, args.assignment, args.student)
            print(f"{len(result.files)} feedback files checked: no hidden test, reference line or traceback")
            for student, leaks in result.blocked.items():
                print(f"  {student}: feedback blocked (moved to grading/blocked_feedback/), it shows: "
                      + "; ".join(leaks[:3]))
            return 3 if result.blocked else 0
        elif args.command == "export":
            table = export(course, args.output, args.assignments or None)
            print(f"wrote {args.output} ({len(table)} rows)")
        elif args.command == "report":
            table = rows(course, args.assignments or None)
            print(json.dumps([row.to_json() for row in table], indent=1, default=str) if args.json
                  else format_report(table))
            return 3 if any(row.status != "graded" for row in table) else 0
    except (GradingError, CourseNotFound, FileNotFoundError) as error:
        print(f"butterfly-edu grade {args.command}: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

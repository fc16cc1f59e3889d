"""The answer spec of each assignment: what the kernel records, and the hidden inputs of function answers.

Trusted side only (it imports the references). ``build_sources.py`` writes
``assignments/<assignment>/answer_spec.json`` with :func:`write_specs`; the grading kernel
sees that file (and nothing else of ``checks/``) and calls the student's functions on
the inputs listed there (:mod:`butterfly_grading.recorder`).

The inputs are found by running each function item's real check on a correct
reference function wrapped in a proxy that records every call's arguments. Arguments
that are functions (the ``alpha(phi)``, ``beta``, ``gamma`` of a hidden robot in a4) are
recorded as descriptions (robot parameters and servo constraint) that the kernel rebuilds
with the public library; :func:`prepare` tags the references' callables with them, both
here and in the trusted re-check, so the re-check finds each call's recorded output by
the same key.
"""
from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np

from . import hidden_values, items
from . import reference as ref

__all__ = ["prepare", "use_cache", "derive", "write_specs", "REFERENCE_FUNCTIONS", "encode_call"]

_PREPARED = []


def _constraint_family(vhc):
    """``(family, parameters)`` of a hidden servo constraint, as ``butterfly_edu.planning.FAMILIES`` builds it."""
    origin = vhc.functions[0]
    qualname = getattr(origin, "__qualname__", "")
    family = "nearly_level" if qualname.startswith("nearly_level_constraint") else "fourier"
    return family, [float(v) for v in vhc.parameters]


def _case_description(key):
    """The description of a hidden case that the kernel rebuilds (kept by :mod:`checks.hidden_values`)."""
    def describe():
        robot, vhc = ref.hidden_robots()[key]
        family, parameters = _constraint_family(vhc)
        return {"robot": json.loads(json.dumps(robot.params.to_dict())), "family": family, "parameters": parameters}

    return json.loads(hidden_values.value(f"description {key}", lambda: json.dumps(describe(), sort_keys=True)))


def prepare():
    """Tag the callables of ``reference.reduced_functions`` with their data description (idempotent)."""
    if _PREPARED:
        return
    original = ref.reduced_functions
    descriptions = {}

    def tagged(key):
        functions, reduced = original(key)
        if key not in descriptions:
            descriptions[key] = _case_description(key)
        for index, function in enumerate(functions):
            function.record_as = {"callable": "reduced_coefficient",
                                  "data": {"case": descriptions[key], "index": index}}
            function.case = key
        return functions, reduced

    ref.reduced_functions = tagged
    _PREPARED.append(original)


def use_cache(folder):
    """Keep the references computed from hidden inputs in the trusted ``folder`` (:mod:`checks.hidden_values`)."""
    hidden_values.use_cache(folder)


def encode_call(args):
    """Spec nodes of one call's arguments: a record tree each, or a function's description."""
    from butterfly_grading.records import encode

    return [arg.record_as if hasattr(arg, "record_as") else encode(arg) for arg in args]


# -- correct functions for the derivation (the references in the students' signatures) ----------
def _reduced_of(alpha):
    return ref.reduced_functions(alpha.case)[1]


def _alpha_zeros(alpha, phi_min, phi_max):
    return _reduced_of(alpha).alpha_zeros(phi_min, phi_max)


def _integrate_reduced(alpha, beta, gamma, phi0, phi_d0, t_final):
    return _reduced_of(alpha).integrate(phi0, phi_d0, t_final).y[:, -1]


def _integral_of_motion(alpha, beta, gamma, phi0, phi, phi_d):
    return float(np.asarray(_reduced_of(alpha).integral_of_motion(phi, phi_d, phi0)).reshape(()))


REFERENCE_FUNCTIONS = {
    **{name: getattr(ref, name) for name in ("unit_tangent", "outward_normal", "signed_curvature", "ball_centre",
                                              "centre_speed", "ball_position")},
    "rolling_is_feasible": ref.rolling_is_feasible,
    "alpha_zeros": _alpha_zeros, "integrate_reduced": _integrate_reduced, "integral_of_motion": _integral_of_motion,
    "transverse_coordinates": ref.lab_transverse,
    "phase_margins": ref.a5_phase_margins,
}


class _Recording:
    def __init__(self, function):
        self.function, self.calls, self.keys = function, [], set()

    def __call__(self, *args):
        from butterfly_grading.recorder import input_key

        nodes = encode_call(args)
        key = input_key(nodes)
        if key not in self.keys:
            self.keys.add(key)
            self.calls.append(nodes)
        return self.function(*args)


def _check_rebuilt(calls):
    """Every function description rebuilds (with the public library) into the function it describes."""
    from butterfly_grading.recorder import rebuild_input

    for call in calls:
        for node in call:
            if "callable" in node:
                function = rebuild_input(node)
                key = next(k for k, v in ref.hidden_robots().items() if _case_description(k) == node["data"]["case"])
                original = ref.reduced_functions(key)[0][node["data"]["index"]]
                phi = np.linspace(0.1, 6.0, 7)
                if not np.allclose(function(phi), original(phi), rtol=1e-12, atol=1e-14):
                    raise RuntimeError(f"the description of hidden case {key} does not rebuild its functions")


def derive(assignment_folder):
    """The answer spec of one assignment (``assignment_folder`` like ``a4_reduced_dynamics``)."""
    prepare()
    short = assignment_folder.split("_", 1)[0]
    spec = {"assignment": assignment_folder, "items": {}}
    for name, check in sorted(items.checks_of(short).items()):
        answer = items.ANSWER_OF.get(name, name)
        if answer in getattr(items, "FILE_ANSWERS", ()):
            spec["items"][name] = {"answer": answer, "kind": "file"}
        elif name in REFERENCE_FUNCTIONS:
            proxy = _Recording(REFERENCE_FUNCTIONS[name])
            with contextlib.redirect_stdout(io.StringIO()) as out:
                score = items.grade(name, {answer: proxy})
            if not math.isclose(score, check.points):
                raise RuntimeError(f"{name}: the reference function earns {score} of {check.points} "
                                   f"({out.getvalue().strip()[:200]})")
            _check_rebuilt(proxy.calls)
            spec["items"][name] = {"answer": answer, "kind": "function", "calls": proxy.calls}
        else:
            spec["items"][name] = {"answer": answer, "kind": "value"}
    return spec


def write_specs(paths_of):
    """Write the answer spec of each assignment to its path (``{assignment: path}``); return the paths."""
    paths = []
    for assignment, path in paths_of.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(derive(assignment), indent=None, sort_keys=True) + "\n")
        paths.append(path)
    return paths

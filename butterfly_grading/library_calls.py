"""The anti-copy rule judged on calls, not text: record what student code calls in ``butterfly_edu``.

Three parts, one per side of the grading:

1. **Recording, in the student's kernel** (:class:`CallRecorder`, loaded as the IPython extension
   ``butterfly_grading.library_calls``). Every call that *student code* makes into the physics
   library (a function, a method, a class construction, a property read) is kept as plain data
   ``[qualified name, cell, line]``: the cell is IPython's execution count of the cell whose code
   made the call (``In [7]``), the line is the line in that cell. Student code is any frame whose
   globals are the notebook's namespace (cells, and the functions, lambdas, comprehensions and
   generators they define); library code is any frame whose globals are a ``butterfly_edu``
   module's. Walking up the stack from the callee, the first of the two met decides: a library
   frame means the library called itself (not recorded), a student frame means the student called
   the library, however many frames of numpy, scipy or ``functools`` lie between (``map(be.f, xs)``,
   ``functools.partial``, ``quad(reduced.phi_dd, ...)``); a frame of the course's own code
   (:data:`COURSE_MODULES`: the recorder and the hidden inputs it builds with the library, the
   visible tests) means the course called it, and reaching the top of the stack (the kernel's
   machinery) means nothing is recorded. A call into numpy, sympy or
   scipy is never seen: only the library's callables are instrumented.

   Why wrapping the library's callables and not ``sys.setprofile``: measured by
   ``benchmarks/bench_library_calls.py`` on a library-heavy cell (a periodic orbit and 10^4 small
   library calls), wrapping costs only at the library's own callables (a wrapper checks its
   caller's globals and calls through, about a quarter of a microsecond), whereas a profile
   function is a Python call on *every* call and return of the interpreter, numpy's C functions
   included: see the benchmark for the ratios of this machine. The price of wrapping: a callable
   the library keeps in a data structure before the wrapping (the ``build`` lambdas of
   ``planning.FAMILIES``) is recorded only through the entry point that uses it
   (``ConstraintFamily.__call__``), and a closure the library returns is recorded at the call
   that made it. Modules are wrapped when they are imported (an import hook), so the lazy
   imports of ``butterfly_edu/__init__.py`` stay lazy and a kernel that never imports the library
   pays nothing.

   The file name IPython gives a cell: ipykernel 7 names it ``/tmp/ipykernel_<pid>/<hash>.py``
   (``ipykernel.compiler.get_file_name``, a hash of the code), plain IPython
   ``<ipython-input-N-hash>``; both are keys of ``shell.compile._filename_map`` (name -> execution
   count), which is what :class:`CallRecorder` reads. Two cells with the same text share a name;
   the later execution count wins.

   What this cannot be: proof against a student who *sets out* to defeat it. Everything in the
   kernel is the student's to change (unwrap a function, empty the record, copy the library's
   source into a cell). The rule is there to catch the copy an honest course asks students not to
   make and, above all, never to fault an honest answer for what its comments or names say.

2. **The forbidden set, derived from the library** (:func:`call_graph`, :func:`forbidden_set`): a
   static call graph of ``butterfly_edu``'s source (``ast``), each function and method to the
   library callables it calls or references, resolved through the module's imports (also those
   inside functions), ``self.``/``cls.`` methods of the class and its library bases and
   subclasses, classes (construction runs ``__init__``, ``__post_init__``, ``__new__``), and, for
   an attribute of an object of unknown type, every library method or property of that name
   (over-approximation: the graph may have an edge too many, never one too few among resolvable
   calls). The forbidden set of a graded quantity is everything that reaches the library
   function computing it. Calls through plain variables holding callables (callbacks) are not
   edges; the function that passes the callback usually reaches the target anyway.

   The price of the over-approximation: a method name that several classes share joins them
   (``simulation._result`` calls ``system.torque(...)`` on its own ``_RollingSystem``, and the
   graph also lets it reach ``OrbitalStabilizer.torque``, so ``simulate`` is in the forbidden set
   of the transverse coordinates). Restricting unknown receivers to the classes a module imports
   was tried and is unsound here (``terms.py`` reads ``params.rolling_radius`` of a
   ``RobotParameters`` it never imports; the test that compares the graph with what really runs
   caught it). So each item's set is derived, printed (:func:`public_names`,
   :func:`reaching_path` says why a name is in it) and an entry point the notebook tells students
   to use is named in ``allowed``; nobody keeps a list of forbidden names.

3. **The judgement** (:func:`judge`), a pure function of the recorded calls and the forbidden set.
   No comment, string or identifier of the student is ever read.

Examples
--------
>>> graph = call_graph()
>>> forbidden = forbidden_set(["butterfly_edu.reduced.alpha_beta_gamma"], graph)
>>> "butterfly_edu.reduced.ReducedDynamics.coefficients" in forbidden
True
>>> "butterfly_edu.geometry.BallCurve.at_phi" in forbidden
False
>>> finding = judge([["butterfly_edu.reduced.ReducedDynamics.coefficients", 7, 3]], forbidden)
>>> print(finding.message())
this answer calls butterfly_edu.reduced.ReducedDynamics.coefficients (In [7], line 3), which computes the graded quantity; the rule in the first cell asks you to compute it yourself
>>> judge([["butterfly_edu.geometry.BallCurve.at_phi", 7, 3]], forbidden) is None
True
"""
from __future__ import annotations

import ast
import functools
import re
import importlib.abc
import importlib.machinery
import sys
import types
from collections import namedtuple
from pathlib import Path

__all__ = ["LIBRARY", "MAX_RECORDED", "COURSE_MODULES", "CallRecorder", "install", "uninstall", "recorded_calls",
           "active_recorder", "snapshot", "GRAPH_CACHE_FILE", "use_graph_cache", "source_digest", "mark_test_cell",
           "call_answer", "derived_forbidden_set", "grouped_by_module",
           "load_ipython_extension", "unload_ipython_extension", "call_graph", "forbidden_set", "reaching_path",
           "public_names",
           "Finding", "judge", "calls_from_record", "CallRecordError"]

LIBRARY = "butterfly_edu"
#: Distinct ``(name, cell, line)`` entries kept per kernel; a notebook has a few hundred at most.
MAX_RECORDED = 5000
#: Longest qualified name accepted from a record.
MAX_NAME = 200
#: Dunder methods that are how a library object is used (all others are Python's plumbing).
CALLED_DUNDERS = ("__init__", "__new__", "__call__", "__post_init__")
#: Modules (name prefixes) whose code is the course's, never the student's: the recorder, the hidden
#: inputs it builds, the visible tests released next to the notebook, and the course's checks package
#: (never in the sandbox; in the instructor's own kernel the mistake catalogue's mutations build wrong
#: answers with the references, which call the library).
COURSE_MODULES = ("butterfly_grading.", "course_checks", "checks.")
#: Names that construct a class (recorded under the class's own name).
CONSTRUCTORS = ("__init__", "__new__")


# == 1. recording in the kernel ==========================================================
def _is_library_module(name):
    return name == LIBRARY or name.startswith(LIBRARY + ".")


class _Loader(importlib.abc.Loader):
    """A library module's loader that lets the recorder wrap the module right after it ran."""

    def __init__(self, loader, recorder):
        self._loader, self._recorder = loader, recorder

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        # known before its body runs: calls the body makes at import are the library's own
        self._recorder._library_globals.add(id(module.__dict__))
        self._loader.exec_module(module)
        self._recorder.instrument(module, again=True)  # importlib.reload runs this again: new functions

    def __getattr__(self, name):  # get_resource_reader, is_package, get_source ...
        return getattr(self._loader, name)


class _Finder(importlib.abc.MetaPathFinder):
    def __init__(self, recorder):
        self._recorder = recorder

    def find_spec(self, name, path=None, target=None):
        if not _is_library_module(name):
            return None
        spec = None
        for finder in sys.meta_path:  # whichever finder would have found it (an editable install has its own)
            if finder is self or isinstance(finder, _Finder) or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                break
        if spec is not None and spec.loader is not None and not isinstance(spec.loader, _Loader):
            spec.loader = _Loader(spec.loader, self._recorder)
        return spec


class CallRecorder:
    """Records the calls that student code makes into ``butterfly_edu`` (see the module docstring).

    Parameters
    ----------
    user_ns : dict
        The notebook's namespace: frames with these globals are student code.
    cell_of : callable, optional
        ``cell_of(filename) -> execution count or None``; default: no cell known.
    current_cell : callable, optional
        ``current_cell() -> int``: the cell running now (for student code that has no cell file,
        e.g. ``exec`` of a string, when no frame above it has one either).
    method : {"wrap", "profile"}
        How calls are seen: wrapping the library's callables (the default) or ``sys.setprofile``
        (kept for the benchmark that chose between them).
    course_modules : tuple of str
        Modules whose code is the course's (:data:`COURSE_MODULES`): a call whose nearest
        non-neutral frame is theirs is not the student's, e.g. the library inside a hidden input
        function that the recorder built (a4's ``alpha(phi)``) when the student's code calls it.

    Examples
    --------
    >>> namespace = {}
    >>> recorder = CallRecorder(namespace).install()
    >>> exec("import butterfly_edu.parameters as p; p.preset('icra2015')", namespace)
    >>> recorder.calls()
    [['butterfly_edu.parameters.preset', 0, 1]]
    >>> recorder.uninstall()
    """

    def __init__(self, user_ns, cell_of=None, current_cell=None, method="wrap", course_modules=COURSE_MODULES):
        if method not in ("wrap", "profile"):
            raise ValueError(f"method must be 'wrap' or 'profile', got {method!r}")
        self.user_ns, self.method = user_ns, method
        self.course_modules = tuple(course_modules)
        self._cell_of = cell_of or (lambda filename: None)
        self._current_cell = current_cell or (lambda: 0)
        self._library_globals = set()  # ids of the library modules' __dict__ (they live in sys.modules)
        self._seen = {}  # (name, cell, line) -> None, in the order first seen
        self.truncated = False
        #: cells that are the course's: test cells (their visible tests) and the recorder cells, which call
        #: the student's answer on the hidden inputs (``{cell: answer name}``)
        self.test_cells, self.answer_cells = set(), {}
        self._replaced = []  # (holder, attribute, original) to undo
        self._wrappers = {}  # id(original) -> wrapper
        self._originals = []  # keeps the originals alive, so their ids stay theirs
        self._instrumented = set()  # ids of classes and modules done
        self._kept = []  # ... kept alive, so that no other object takes their id
        self._finder = None
        self._previous_profile = None

    # -- public -------------------------------------------------------------------------
    def install(self):
        """Start recording: wrap the library modules loaded so far and every one imported later."""
        for name, module in list(sys.modules.items()):
            if _is_library_module(name) and isinstance(module, types.ModuleType):
                self._library_globals.add(id(module.__dict__))
        if self.method == "profile":
            self._finder = _Finder(self)  # only to learn the library modules' globals
            sys.meta_path.insert(0, self._finder)
            self._previous_profile = sys.getprofile()
            sys.setprofile(self._profile)
            return self
        for name, module in list(sys.modules.items()):
            if _is_library_module(name) and isinstance(module, types.ModuleType):
                self.instrument(module)
        self._finder = _Finder(self)
        sys.meta_path.insert(0, self._finder)
        return self

    def uninstall(self):
        """Stop recording and put the library's own callables back (the calls recorded are kept)."""
        if self._finder in sys.meta_path:
            sys.meta_path.remove(self._finder)
        if self.method == "profile":
            sys.setprofile(self._previous_profile)
        for holder, attribute, original in reversed(self._replaced):
            if isinstance(holder, dict):
                holder[attribute] = original
            else:
                type.__setattr__(holder, attribute, original)
        self._replaced.clear()
        self._wrappers.clear()
        self._instrumented.clear()
        self._kept.clear()

    def calls(self, since=0):
        """The distinct calls recorded, in the order first seen: ``[[name, cell, line], ...]`` (JSON-ready)."""
        return [list(key) for key in list(self._seen)[since:]]

    def clear(self):
        """Forget the calls recorded so far."""
        self._seen.clear()
        self.truncated = False
        self.test_cells.clear()
        self.answer_cells.clear()

    def calling_cell(self):
        """The execution count of the notebook cell whose code (up the stack from here) is running now.

        Read from the cell's file name, as for a call (:meth:`_student_location`); IPython's own
        counter is not used where a file is known, since its versions differ on when they advance it.
        """
        frame = sys._getframe(1)
        while frame is not None:
            if frame.f_globals is self.user_ns:
                cell = self._cell_of(frame.f_code.co_filename)
                if cell is not None:
                    return int(cell)
            frame = frame.f_back
        return int(self._current_cell())

    # -- seeing a call ------------------------------------------------------------------
    def _student_location(self, frame):
        """``(cell, line)`` if the first non-neutral frame from ``frame`` up is student code, else None."""
        library, user, course = self._library_globals, self.user_ns, self.course_modules
        while frame is not None:
            scope = frame.f_globals
            if id(scope) in library:
                return None
            if scope is user:
                break
            name = scope.get("__name__")
            if isinstance(name, str) and name.startswith(course):
                return None  # the grading's own code: a hidden input built with the library, the recorder
            frame = frame.f_back
        else:
            return None
        # the call's place: the nearest frame from here up that is a cell (exec'd strings have none)
        place = frame
        while place is not None:
            if place.f_globals is user:
                cell = self._cell_of(place.f_code.co_filename)
                if cell is not None:
                    return int(cell), int(place.f_lineno or 0)
            place = place.f_back
        return int(self._current_cell()), int(frame.f_lineno or 0)

    def _note(self, name, frame):
        location = self._student_location(frame)
        if location is None:
            return
        key = (name, *location)
        if key not in self._seen:
            if len(self._seen) >= MAX_RECORDED:
                self.truncated = True
                return
            self._seen[key] = None

    # -- method "wrap" ------------------------------------------------------------------
    def _wrap(self, function, name):
        """A function that notes a call to ``function`` under ``name`` when its caller is not the library."""
        known = self._wrappers.get(id(function))
        if known is not None:
            return known
        library, getframe, note = self._library_globals, sys._getframe, self._note

        @functools.wraps(function)
        def wrapper(*args, **kwargs):
            caller = getframe(1)
            if id(caller.f_globals) not in library:  # the library calling itself pays only this test
                note(name, caller)
            return function(*args, **kwargs)

        wrapper.__butterfly_edu_recorded__ = name
        self._wrappers[id(function)] = wrapper
        self._wrappers[id(wrapper)] = wrapper  # wrapping twice returns the same wrapper
        self._originals.append(function)
        return wrapper

    def _replace(self, holder, attribute, original, value):
        if isinstance(holder, dict):
            holder[attribute] = value
        else:
            type.__setattr__(holder, attribute, value)
        self._replaced.append((holder, attribute, original))

    def _wrapped_member(self, value, name):
        """The wrapped form of one class member, or None to leave it as it is."""
        if isinstance(value, staticmethod):
            return staticmethod(self._wrap(value.__func__, name))
        if isinstance(value, classmethod):
            return classmethod(self._wrap(value.__func__, name))
        if isinstance(value, property):
            if value.fget is None or hasattr(value.fget, "__butterfly_edu_recorded__"):
                return None
            return property(self._wrap(value.fget, name), value.fset, value.fdel, value.__doc__)
        if isinstance(value, functools.cached_property):
            wrapped = functools.cached_property(self._wrap(value.func, name))
            wrapped.attrname = value.attrname
            return wrapped
        if isinstance(value, types.FunctionType) and not hasattr(value, "__butterfly_edu_recorded__"):
            return self._wrap(value, name)
        return None

    def _instrument_class(self, cls, prefix):
        if id(cls) in self._instrumented or issubclass(cls, BaseException):
            return
        self._instrumented.add(id(cls))
        self._kept.append(cls)
        qualified = f"{prefix}.{cls.__qualname__}"
        for attribute, value in list(vars(cls).items()):
            if attribute.startswith("__") and attribute not in CALLED_DUNDERS:
                continue
            if isinstance(value, type) and value.__module__ == cls.__module__:
                self._instrument_class(value, prefix)
                continue
            wrapped = self._wrapped_member(value, qualified if attribute in CONSTRUCTORS else f"{qualified}.{attribute}")
            if wrapped is not None:
                try:
                    self._replace(cls, attribute, value, wrapped)
                except (TypeError, AttributeError):  # a class that refuses new attributes keeps its own
                    pass

    def instrument(self, module, again=False):
        """Wrap the callables ``module`` defines (functions, classes' methods, properties) in place.

        ``again``: the module's body has just run (again), so its callables are new.
        """
        self._library_globals.add(id(module.__dict__))
        if self.method != "wrap" or (id(module) in self._instrumented and not again):
            return
        self._instrumented.add(id(module))
        self._kept.append(module)
        namespace = vars(module)
        for attribute, value in list(namespace.items()):
            if attribute.startswith("__"):
                continue
            if getattr(value, "__module__", None) != module.__name__:
                continue
            if isinstance(value, type):
                self._instrument_class(value, module.__name__)
            elif isinstance(value, types.FunctionType) and not hasattr(value, "__butterfly_edu_recorded__"):
                self._replace(namespace, attribute, value, self._wrap(value, f"{module.__name__}.{value.__qualname__}"))
            elif callable(value) and isinstance(getattr(value, "__wrapped__", None), types.FunctionType):
                # functools.lru_cache and the like: a C object around a library function
                inner = value.__wrapped__
                wrapper = self._wrap(value, f"{module.__name__}.{inner.__qualname__}")
                for extra in ("cache_clear", "cache_info", "cache_parameters"):
                    if hasattr(value, extra):
                        setattr(wrapper, extra, getattr(value, extra))
                self._replace(namespace, attribute, value, wrapper)
        # names other library modules (circular imports) or the notebook imported before the wrapping
        holders = [vars(other) for name, other in list(sys.modules.items())
                   if _is_library_module(name) and isinstance(other, types.ModuleType)]
        for holder in holders + [self.user_ns]:
            for attribute, value in list(holder.items()):
                wrapper = self._wrappers.get(id(value))
                if wrapper is not None and wrapper is not value:
                    self._replace(holder, attribute, value, wrapper)

    # -- method "profile" ---------------------------------------------------------------
    def _profile(self, frame, event, argument):
        if event != "call" or id(frame.f_globals) not in self._library_globals:
            return
        caller = frame.f_back
        if caller is None or id(caller.f_globals) in self._library_globals:
            return
        code = frame.f_code
        if code.co_name == "<module>":  # a library module's body running at its import
            return
        module = frame.f_globals.get("__name__", LIBRARY)
        qualname = code.co_qualname
        if "<locals>" in qualname:  # nested functions and dataclass-made methods: named by their name
            qualname = qualname.rsplit("<locals>.", 1)[1]
        if code.co_name in CONSTRUCTORS and "." in qualname:
            qualname = qualname.rsplit(".", 1)[0]
        self._note(f"{module}.{qualname}", caller)


_RECORDER = []


def install(shell=None, method="wrap"):
    """Start recording in this IPython shell (default: the running one); return the recorder.

    Installing twice keeps the first recorder.
    """
    if _RECORDER:
        return _RECORDER[0]
    if shell is None:
        from IPython import get_ipython

        shell = get_ipython()
    filenames = getattr(shell.compile, "_filename_map", {})
    recorder = CallRecorder(shell.user_ns, cell_of=filenames.get, current_cell=lambda: _running_cell(shell),
                            method=method)
    _RECORDER.append(recorder.install())
    return recorder


def _running_cell(shell):
    """The execution count of the cell running now: IPython stores a cell's input before running it (its
    ``execution_count`` is already the next cell's in IPython 9, still this one's in older versions)."""
    history = getattr(getattr(shell, "history_manager", None), "input_hist_parsed", None)
    return len(history) - 1 if history else shell.execution_count


def uninstall():
    """Stop recording (the library's callables are restored)."""
    while _RECORDER:
        _RECORDER.pop().uninstall()


def active_recorder():
    """The recorder of this kernel, or None."""
    return _RECORDER[0] if _RECORDER else None


def recorded_calls():
    """The calls recorded in this kernel so far: ``[[name, cell, line], ...]`` (empty when not recording)."""
    return _RECORDER[0].calls() if _RECORDER else []


def snapshot():
    """The fields an answer record carries: the calls so far, or ``None`` when this kernel does not record.

    ``None`` (the extension did not load) must not read as "called nothing": the trusted side
    reports it instead of judging. ``test_cells`` and ``answer_cells`` are the course's cells
    (:func:`mark_test_cell`, :func:`call_answer`): a test cell's own calls are not the student's,
    and a call in an answer cell is the student's answer called on a hidden input.

    Examples
    --------
    >>> snapshot() if active_recorder() is None else None
    {'library_calls': None}
    """
    recorder = active_recorder()
    if recorder is None:
        return {"library_calls": None}
    return {"library_calls": recorder.calls(), "library_calls_truncated": recorder.truncated,
            "test_cells": sorted(recorder.test_cells),
            "answer_cells": [[cell, name] for cell, name in sorted(recorder.answer_cells.items())]}


def mark_test_cell():
    """Called first in each test cell at autograde: the cell's own calls (its visible tests) are the course's.

    A student function that the test cell calls is recorded where the function was written, so
    nothing of the student's is hidden by this. No-op in a kernel that does not record.
    """
    recorder = active_recorder()
    if recorder is not None:
        recorder.test_cells.add(recorder.calling_cell())


#: Code of the frame that calls a student's answer on a hidden input; made a function of the
#: notebook's namespace by :func:`call_answer`, so that the recorder sees the call as the student's.
_ANSWER_CALL = (lambda function, args: function(*args)).__code__


def call_answer(function, args, namespace, name):
    """``function(*args)`` as a call of the notebook's code, from the recorder cell that records answer ``name``.

    An answer that *is* a library callable (``alpha_zeros = robot.reduced_dynamics(vhc).alpha_zeros``,
    ``transverse_coordinates = controller.transverse_state``, a ``functools.partial`` of one) is then
    recorded when the recorder calls it, at this cell, which :func:`snapshot` names as the answer's.
    """
    recorder = active_recorder()
    if recorder is None or namespace is not recorder.user_ns:
        return function(*args)
    recorder.answer_cells[recorder.calling_cell()] = str(name)[:100]
    return types.FunctionType(_ANSWER_CALL, namespace, "answer_call")(function, args)


def load_ipython_extension(ipython):
    """``--IPKernelApp.extensions=butterfly_grading.library_calls``: record from the first cell on."""
    install(ipython)


def unload_ipython_extension(ipython):
    """``%unload_ext butterfly_grading.library_calls``: stop recording."""
    uninstall()


# == 2. the forbidden set from the library's source ======================================
def _library_root():
    import importlib.util

    spec = importlib.util.find_spec(LIBRARY)  # imports nothing of a top-level package
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError(f"{LIBRARY} is not importable from this interpreter")
    return Path(list(spec.submodule_search_locations)[0])


def _module_name(root, path):
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([LIBRARY, *parts])


class _Module:
    """What the call graph needs of one module: its definitions and its names."""

    def __init__(self, name, tree, package):
        self.name, self.tree, self.package = name, tree, package
        self.functions, self.classes, self.exports = {}, {}, {}
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                self.functions[node.name] = node
            elif isinstance(node, ast.ClassDef):
                self.classes[node.name] = node
            elif (isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name)
                  and node.targets[0].id == "_EXPORTS" and isinstance(node.value, ast.Dict)):
                # butterfly_edu/__init__.py's lazy exports: {"module": ("Name", ...)}
                for key, value in zip(node.value.keys, node.value.values):
                    if isinstance(key, ast.Constant) and isinstance(value, (ast.Tuple, ast.List)):
                        for element in value.elts:
                            if isinstance(element, ast.Constant):
                                self.exports[element.value] = f"{name}.{key.value}"
        self.imports = self.imports_in(tree.body, top=True)

    def imports_in(self, statements, top=False):
        """``{local name: ("module", dotted) or ("symbol", module, name)}`` of the imports in ``statements``.

        ``top``: the module's own statements (under ``if TYPE_CHECKING:`` and ``try:`` too), not the
        bodies of its functions and classes.
        """
        found = {}
        kept = [s for s in statements if not (top and isinstance(s, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)))]
        nodes = [n for s in kept for n in ast.walk(s)]
        for node in nodes:
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.asname:
                        found[alias.asname] = ("module", alias.name)
                    else:
                        found[alias.name.split(".")[0]] = ("module", alias.name.split(".")[0])
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = self.name.split(".")
                    base = parts if self.package else parts[:-1]
                    base = base[:len(base) - node.level + 1]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                for alias in node.names:
                    found[alias.asname or alias.name] = ("symbol", source, alias.name)
        return found


def _decorator_names(node):
    names = set()
    for decorator in node.decorator_list:
        target = decorator.func if isinstance(decorator, ast.Call) else decorator
        if isinstance(target, ast.Name):
            names.add(target.id)
        elif isinstance(target, ast.Attribute):
            names.add(target.attr)
    return names


class _Graph:
    def __init__(self, root):
        self.modules = {}
        for path in sorted(root.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            name = _module_name(root, path)
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            self.modules[name] = _Module(name, tree, path.name == "__init__.py")
        self.nodes = {}  # qualified name -> (module, class qualified name or None, ast node)
        self.methods = {}  # class qualified name -> {method name: node name}
        self.bases = {}  # class qualified name -> [class qualified names in the library]
        self.by_attribute = {}  # method or property name -> {node names}
        self.properties = set()  # node names that are properties (read, not called)
        self.data = {}  # module -> {module-level variable: library callables its value names}
        self._parents = {}
        for module in self.modules.values():
            for function in module.functions.values():
                self.nodes[f"{module.name}.{function.name}"] = (module, None, function)
            for cls in module.classes.values():
                self._add_class(module, cls, f"{module.name}.{cls.name}")
        for module in self.modules.values():
            for cls in module.classes.values():
                self._add_bases(module, cls, f"{module.name}.{cls.name}")
        # callables a module keeps in its data (PRESETS = {"icra2015": _icra2015}, FAMILIES' lambdas):
        # reading the variable may call any of them
        for module in self.modules.values():
            table = self.data[module.name] = {}
            for statement in module.tree.body:
                if isinstance(statement, (ast.Assign, ast.AnnAssign)) and statement.value is not None:
                    targets = statement.targets if isinstance(statement, ast.Assign) else [statement.target]
                    refs = set()
                    for child in ast.walk(statement.value):
                        if isinstance(child, ast.Name) and isinstance(child.ctx, ast.Load):
                            target = self.resolve_name(module, module.imports, child.id)
                            if target and target[0] == "node":
                                refs.add(target[1])
                    for target in targets:
                        for name in (n.id for n in ast.walk(target) if isinstance(n, ast.Name)):
                            table[name] = refs
        self.subclasses = {}
        for cls, bases in self.bases.items():
            for base in bases:
                self.subclasses.setdefault(base, set()).add(cls)

    def _add_class(self, module, cls, qualified):
        self.nodes[qualified] = (module, qualified, cls)
        table = self.methods.setdefault(qualified, {})
        for node in cls.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if node.name.startswith("__") and node.name not in CALLED_DUNDERS:
                    continue
                name = f"{qualified}.{node.name}"
                if name in self.nodes:  # a property's setter, an overload: one node with both bodies
                    self.nodes[name] = (module, qualified, _merged(self.nodes[name][2], node))
                else:
                    self.nodes[name] = (module, qualified, node)
                table[node.name] = name
                if {"property", "cached_property"} & _decorator_names(node):
                    self.properties.add(name)
                if not node.name.startswith("__"):
                    self.by_attribute.setdefault(node.name, set()).add(name)
            elif isinstance(node, ast.ClassDef):
                self._add_class(module, node, f"{qualified}.{node.name}")

    def _add_bases(self, module, cls, qualified):
        found = []
        for base in cls.bases:
            target = self.resolve_expression(module, module.imports, base)
            if target and target[0] == "node" and target[1] in self.methods:
                found.append(target[1])
        self.bases[qualified] = found
        for node in cls.body:
            if isinstance(node, ast.ClassDef):
                self._add_bases(module, node, f"{qualified}.{node.name}")

    # -- resolution ---------------------------------------------------------------------
    def resolve_symbol(self, module_name, name, depth=0):
        """The graph node or library module that ``from module_name import name`` gives, or None."""
        if depth > 10 or not _is_library_module(module_name):
            return None
        dotted = f"{module_name}.{name}"
        if dotted in self.modules:
            return ("module", dotted)
        module = self.modules.get(module_name)
        if module is None:
            return None
        if name in module.functions or name in module.classes:
            return ("node", dotted)
        if name in module.exports:
            return self.resolve_symbol(module.exports[name], name, depth + 1)
        imported = module.imports.get(name)
        if imported is not None:
            if imported[0] == "module":
                return ("module", imported[1]) if imported[1] in self.modules else None
            return self.resolve_symbol(imported[1], imported[2], depth + 1)
        return None

    def resolve_name(self, module, scope, name):
        if name in scope:
            imported = scope[name]
            if imported[0] == "module":
                return ("module", imported[1]) if _is_library_module(imported[1]) else ("external", imported[1])
            if not _is_library_module(imported[1]):
                return ("external", imported[1])
            return self.resolve_symbol(imported[1], imported[2])
        if name in module.functions or name in module.classes:
            return ("node", f"{module.name}.{name}")
        return None

    def resolve_expression(self, module, scope, node):
        """What an expression names: ``("node", name)``, ``("module", dotted)``, ``("external", ...)`` or None."""
        if isinstance(node, ast.Name):
            return self.resolve_name(module, scope, node.id)
        if isinstance(node, ast.Attribute):
            base = self.resolve_expression(module, scope, node.value)
            if base is None:
                return None
            if base[0] == "external":
                return base
            if base[0] == "module":
                resolved = self.resolve_symbol(base[1], node.attr)
                if resolved is None and node.attr in self.data.get(base[1], {}):
                    return ("data", base[1], node.attr)
                return resolved
            if base[0] == "node" and base[1] in self.methods:
                member = self.method_in_hierarchy(base[1], node.attr, down=False)
                return ("node", member[0]) if member else None
        return None

    def method_in_hierarchy(self, cls, attribute, down=True):
        """Node names of ``attribute`` in class ``cls``, its library bases and (``down``) its subclasses."""
        found, seen, stack = [], set(), [cls]
        while stack:
            current = stack.pop()
            if current in seen:
                continue
            seen.add(current)
            name = self.methods.get(current, {}).get(attribute)
            if name:
                found.append(name)
            stack.extend(self.bases.get(current, ()))
            if down:
                stack.extend(self.subclasses.get(current, ()))
        return found

    def constructor_edges(self, cls):
        return {name for dunder in ("__init__", "__new__", "__post_init__")
                for name in self.method_in_hierarchy(cls, dunder, down=False)}

    def edges(self, name):
        """The library callables that node ``name`` calls or references."""
        module, cls, node = self.nodes[name]
        if isinstance(node, ast.ClassDef):
            return self.constructor_edges(name)
        scope = dict(module.imports)
        scope.update(module.imports_in(node.body))
        arguments = node.args.posonlyargs + node.args.args
        receiver = arguments[0].arg if cls and arguments and "staticmethod" not in _decorator_names(node) else None
        local = {a.arg for a in arguments + node.args.kwonlyargs}
        local |= {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
        local -= set(scope)
        self._external = self._external_locals(module, scope, node, local)
        found = set()
        # the body only (not the decorators); default values are evaluated at definition, not at a call
        self._parents = {id(c): p for statement in node.body for p in ast.walk(statement) for c in ast.iter_child_nodes(p)}
        for child in (n for statement in node.body for n in ast.walk(statement)):
            if isinstance(child, ast.Name) and isinstance(child.ctx, ast.Load) and child.id not in local:
                target = self.resolve_name(module, scope, child.id)
                if target and target[0] == "node":
                    found.add(target[1])
                    if target[1] in self.methods:
                        found |= self.constructor_edges(target[1])
                elif target is None:
                    found |= self.data_refs(module, scope, child.id)
            elif (isinstance(child, ast.Call) and isinstance(child.func, ast.Name) and child.func.id == receiver
                  and cls):  # cls(...) in a classmethod: this class or a subclass is constructed
                found |= {n for c in [cls, *self.all_subclasses(cls)] for n in self.constructor_edges(c)}
            elif isinstance(child, ast.Attribute):
                found |= self._attribute_edges(module, scope, cls, receiver, local, child)
        found.discard(name)
        return found

    def data_refs(self, module, scope, name):
        """The library callables that module-level data ``name`` (here or imported) holds."""
        if name in scope and scope[name][0] == "symbol" and _is_library_module(scope[name][1]):
            return set(self.data.get(scope[name][1], {}).get(scope[name][2], ()))
        return set(self.data.get(module.name, {}).get(name, ()))

    def all_subclasses(self, cls):
        found, stack = set(), [cls]
        while stack:
            for sub in self.subclasses.get(stack.pop(), ()):
                if sub not in found:
                    found.add(sub)
                    stack.append(sub)
        return found

    def _external_locals(self, module, scope, function, local):
        """Local names bound only to what an outside call returns (``handle = open(...)``, ``x = np.zeros(3)``).

        An attribute of such a name is never a library method (``handle.read()`` is not a rig's ``read``).
        """
        def outside(value):
            while isinstance(value, ast.Call):
                value = value.func
            if isinstance(value, ast.Attribute):
                root = value
                while isinstance(root, ast.Attribute):
                    root = root.value
                target = self.resolve_expression(module, scope, root) if isinstance(root, ast.Name) else None
                return target is not None and target[0] == "external"
            if isinstance(value, ast.Name):  # a builtin (open, len, ...): not local, not the library's
                return value.id not in local and self.resolve_name(module, scope, value.id) is None \
                    and value.id not in module.functions and value.id not in module.classes
            return isinstance(value, (ast.Constant, ast.JoinedStr, ast.BinOp, ast.Compare, ast.Dict, ast.List, ast.Set,
                                      ast.Tuple, ast.ListComp, ast.DictComp, ast.SetComp))

        bound = {}
        for node in ast.walk(function):
            pairs = []
            if isinstance(node, ast.Assign):
                pairs = [(t, node.value) for t in node.targets]
            elif isinstance(node, (ast.AnnAssign, ast.AugAssign)) and node.value is not None:
                pairs = [(node.target, node.value)]
            elif isinstance(node, (ast.With, ast.AsyncWith)):
                pairs = [(item.optional_vars, item.context_expr) for item in node.items if item.optional_vars]
            elif isinstance(node, (ast.For, ast.comprehension)):
                pairs = [(node.target, None)]
            for target, value in pairs:
                for name in (n.id for n in ast.walk(target) if isinstance(n, ast.Name)):
                    bound.setdefault(name, []).append(isinstance(target, ast.Name) and value is not None
                                                      and outside(value))
        return {name for name, flags in bound.items() if all(flags)}

    def _attribute_edges(self, module, scope, cls, receiver, local, node):
        attribute, base = node.attr, node.value
        if attribute.startswith("__") and attribute not in CALLED_DUNDERS:
            return set()
        if isinstance(base, ast.Name) and base.id == receiver:  # self.x / cls.x
            found = set(self.method_in_hierarchy(cls, attribute))
            if not found and isinstance(self._parents.get(id(node)), ast.Call) and self._parents[id(node)].func is node:
                # self.build(...) calls a callable held as data: any the class's module stores
                found = {n for refs in self.data.get(self.nodes[cls][0].name, {}).values() for n in refs}
            return found
        if isinstance(base, ast.Call) and isinstance(base.func, ast.Name) and base.func.id == "super" and cls:
            return {n for b in self.bases.get(cls, ()) for n in self.method_in_hierarchy(b, attribute, down=False)}
        if isinstance(base, ast.Name) and base.id in self._external:
            return set()
        if not (isinstance(base, ast.Name) and base.id in local):
            target = self.resolve_expression(module, scope, base)
            if target is not None:
                if target[0] == "external":
                    return set()
                if target[0] == "data":
                    return set(self.data[target[1]][target[2]])
                if target[0] == "module":
                    resolved = self.resolve_symbol(target[1], attribute)
                    if resolved is None:
                        return set(self.data.get(target[1], {}).get(attribute, ()))
                    if resolved and resolved[0] == "node":
                        return {resolved[1]} | (self.constructor_edges(resolved[1])
                                                if resolved[1] in self.methods else set())
                    return set()
                if target[0] == "node" and target[1] in self.methods:
                    return set(self.method_in_hierarchy(target[1], attribute))
        # an object of unknown type: every library property of that name, and every method of that name
        # when the attribute is called or handed on (``x.coefficients(phi)``, ``solve(x.rhs)``), not when
        # it is only read (``shape.coefficients.tolist()`` reads an array that a CosineSeries holds)
        candidates = self.by_attribute.get(attribute, ())
        used_as_callable = self._used_as_callable(node)
        return {n for n in candidates if used_as_callable or n in self.properties}

    def _used_as_callable(self, node):
        parent = self._parents.get(id(node))
        if isinstance(parent, ast.Call):
            return True  # called, or an argument of a call
        if isinstance(parent, ast.keyword):
            return True
        return isinstance(parent, (ast.Return, ast.Assign, ast.AnnAssign, ast.Lambda, ast.Dict, ast.List, ast.Tuple,
                                   ast.Yield))


def _merged(first, second):
    """One node whose body is both (a property's getter and setter)."""
    merged = ast.FunctionDef(name=first.name, args=first.args, body=first.body + second.body,
                             decorator_list=first.decorator_list, returns=None, type_comment=None)
    return merged


#: The file, in a trusted cache folder (:func:`use_graph_cache`), that keeps the call graph between interpreters.
GRAPH_CACHE_FILE = "library_call_graph.json"
GRAPH_CACHE_FORMAT = 1
_GRAPH_CACHE = {}


def use_graph_cache(folder):
    """Keep the call graph of the library in ``folder`` (None: never), for every later :func:`call_graph` here.

    Building the graph parses the whole library (about 0.5 s of CPU, every fresh interpreter
    of the trusted re-check). The file is keyed by :func:`source_digest` (the library's sources
    and this module's own), and sealed by a digest of its content: a file with another key
    (the library or this code changed), a broken seal, or any other form is ignored and
    rewritten. The seal catches a stale or damaged file, not a forged one (it has no secret), so
    the folder must be one no student code can write (the course's grading state, which the
    sandbox never sees), never a submission's.
    """
    _GRAPH_CACHE["folder"] = Path(folder) if folder is not None else None
    _call_graph_cached.cache_clear()
    derived_forbidden_set.cache_clear()


def source_digest(root=None):
    """sha256 of what the call graph is derived from: every library source file (path and bytes) and this module."""
    import hashlib

    root = Path(root) if root else _library_root()
    digest = hashlib.sha256(f"{GRAPH_CACHE_FORMAT} {sys.version}".encode())
    digest.update(Path(__file__).read_bytes())
    for path in sorted(root.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        digest.update(str(path.relative_to(root)).encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()


def _graph_seal(key, edges):
    import hashlib
    import json

    return hashlib.sha256((key + json.dumps(edges, sort_keys=True)).encode()).hexdigest()


def _read_graph_cache(path, key):
    """The graph in the cache file if it is this key's and intact, else None (never an error)."""
    import json

    try:
        if path.stat().st_size > 20 * 2 ** 20:
            return None
        data = json.loads(path.read_text(encoding="utf-8"))
        edges = data["edges"]
        if (data.get("format") != GRAPH_CACHE_FORMAT or data.get("key") != key or not isinstance(edges, dict)
                or data.get("seal") != _graph_seal(key, edges)):
            return None
        if not all(isinstance(n, str) and isinstance(c, list) and all(isinstance(x, str) for x in c)
                   for n, c in edges.items()):
            return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return {name: frozenset(callees) for name, callees in edges.items()}


def _write_graph_cache(path, key, graph):
    """Write the cache file atomically (a concurrent re-check reads the old file or the new one, never half)."""
    import json
    import os
    import tempfile

    edges = {name: sorted(callees) for name, callees in sorted(graph.items())}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(prefix=".graph-", dir=path.parent)
        with os.fdopen(handle, "w", encoding="utf-8") as out:
            json.dump({"format": GRAPH_CACHE_FORMAT, "key": key, "seal": _graph_seal(key, edges), "edges": edges}, out)
        os.replace(temporary, path)
    except OSError:  # a read-only course still grades, it only builds the graph each time
        pass


@functools.lru_cache(maxsize=4)
def _call_graph_cached(root):
    folder = _GRAPH_CACHE.get("folder")
    key = source_digest(root) if folder is not None else None
    if folder is not None:
        cached = _read_graph_cache(folder / GRAPH_CACHE_FILE, key)
        if cached is not None:
            return cached
    graph = _Graph(Path(root))
    edges = {name: frozenset(graph.edges(name)) for name in graph.nodes}
    if folder is not None:
        _write_graph_cache(folder / GRAPH_CACHE_FILE, key, edges)
    return edges


def call_graph(root=None):
    """``{callable: frozenset(callables it calls or references)}`` over ``butterfly_edu``'s source.

    Callables are named as the recorder names them: ``butterfly_edu.reduced.alpha_beta_gamma``,
    ``butterfly_edu.reduced.ReducedDynamics.coefficients``, and a class's own name for its
    construction (``butterfly_edu.robot.ButterflyRobot``). Read from the trusted cache of
    :func:`use_graph_cache` when one is set and fresh.
    """
    return _call_graph_cached(str(Path(root) if root else _library_root()))


def forbidden_set(targets, graph=None, allowed=()):
    """Every library callable that reaches one of ``targets`` (the targets included), minus ``allowed``.

    ``targets`` are the library functions that compute a graded quantity; ``allowed`` are entry
    points a notebook may call although they compute it internally (a planning helper the
    assignment provides): a call *inside* them is the library's and never recorded anyway.

    Raises
    ------
    ValueError
        For a target that is not a callable of the library (a typo must not forbid nothing).
    """
    graph = call_graph() if graph is None else graph
    unknown = [t for t in targets if t not in graph]
    if unknown:
        raise ValueError(f"not a butterfly_edu callable: {', '.join(unknown)}")
    callers = {}
    for caller, callees in graph.items():
        for callee in callees:
            callers.setdefault(callee, set()).add(caller)
    found, stack = set(targets), list(targets)
    while stack:
        for caller in callers.get(stack.pop(), ()):
            if caller not in found:
                found.add(caller)
                stack.append(caller)
    return frozenset(found - set(allowed))


@functools.lru_cache(maxsize=64)
def derived_forbidden_set(targets, allowed=()):
    """:func:`forbidden_set` of this interpreter's library, cached per ``(targets, allowed)`` (tuples).

    An allowed name that the derived set does not hold changes nothing (the course's tests check
    that every allowed name of a rule is in its derived set, so a stale one is seen there, not at grading).

    Examples
    --------
    >>> "butterfly_edu.stabilization.periodic_lqr_gains" in derived_forbidden_set(
    ...     ("butterfly_edu.stabilization.periodic_riccati",))
    True
    """
    return forbidden_set(targets) - frozenset(allowed)


def reaching_path(source, targets, graph=None):
    """One shortest chain of calls ``[source, ..., target]`` in the graph, or None: why ``source`` is forbidden.

    Examples
    --------
    >>> reaching_path("butterfly_edu.stabilization.periodic_lqr_gains", ["butterfly_edu.stabilization.periodic_riccati"])
    ['butterfly_edu.stabilization.periodic_lqr_gains', 'butterfly_edu.stabilization.periodic_riccati']
    """
    graph = call_graph() if graph is None else graph
    targets, previous, queue = set(targets), {source: None}, [source]
    for current in queue:  # breadth first: the queue grows while it is read
        if current in targets:
            path = []
            while current is not None:
                path.append(current)
                current = previous[current]
            return path[::-1]
        for callee in sorted(graph.get(current, ())):
            if callee not in previous:
                previous[callee] = current
                queue.append(callee)
    return None


def grouped_by_module(names, root=None):
    """``{module: [member, ...]}`` of qualified names, the module being the longest prefix that is a library file.

    Examples
    --------
    >>> grouped_by_module(["butterfly_edu.planning.plan_orbit", "butterfly_edu.rig.loop.run_loop",
    ...                    "butterfly_edu.robot.ButterflyRobot.preset"])
    {'butterfly_edu.planning': ['plan_orbit'], 'butterfly_edu.rig.loop': ['run_loop'], 'butterfly_edu.robot': ['ButterflyRobot.preset']}
    """
    root = Path(root) if root else _library_root()
    grouped = {}
    for name in sorted(names):
        parts = name.split(".")
        split = 1
        for k in range(len(parts) - 1, 0, -1):
            relative = Path(*parts[1:k]) if k > 1 else Path()
            if k == 1 or (root / relative).with_suffix(".py").is_file() or (root / relative / "__init__.py").is_file():
                split = k
                break
        grouped.setdefault(".".join(parts[:split]), []).append(".".join(parts[split:]))
    return grouped


def public_names(names):
    """The names in ``names`` with no private part (``_x``), sorted: what a student is meant to call."""
    return sorted(n for n in names if not any(p.startswith("_") and not p.startswith("__") for p in n.split(".")))


# == 3. the judgement ======================================================================
class CallRecordError(ValueError):
    """The recorded calls of a record are not the plain data they must be."""


#: A recorded name: ``butterfly_edu`` and dotted identifiers (a qualified name of the library).
_DOTTED_NAME = re.compile(r"butterfly_edu(?:\.[A-Za-z_][A-Za-z0-9_]*){0,12}\Z")


def calls_from_record(data, limit=MAX_RECORDED):
    """Strictly parse recorded calls (hostile data): ``[[str, int, int], ...]`` -> list of tuples.

    Examples
    --------
    >>> calls_from_record([["butterfly_edu.parameters.preset", 3, 1]])
    [('butterfly_edu.parameters.preset', 3, 1)]
    >>> calls_from_record([["x", "3", 1]])
    Traceback (most recent call last):
    ...
    butterfly_grading.library_calls.CallRecordError: library_calls[0]: expected [name, cell, line]
    """
    if data is None:
        raise CallRecordError("library_calls: the kernel did not record the library calls")
    if not isinstance(data, list) or len(data) > limit:
        raise CallRecordError(f"library_calls: expected a list of at most {limit} entries")
    parsed = []
    for i, entry in enumerate(data):
        if not (isinstance(entry, list) and len(entry) == 3 and type(entry[0]) is str and type(entry[1]) is int
                and type(entry[2]) is int and 0 < len(entry[0]) <= MAX_NAME and 0 <= entry[1] < 2**31
                and 0 <= entry[2] < 2**31 and _DOTTED_NAME.match(entry[0])):
            raise CallRecordError(f"library_calls[{i}]: expected [name, cell, line]")
        parsed.append((entry[0], entry[1], entry[2]))
    return parsed


_FindingBase = namedtuple("_FindingBase", "name cell line")


class Finding(_FindingBase):
    """One call of the library that computes a graded quantity: where it was made."""

    def message(self, answer_cells=None):
        """Feedback that names the call and its place (no accusation).

        ``answer_cells`` (``{cell: answer name}``): a call made in such a cell was made by the
        answer itself when the grader called it on a hidden input (the answer is a library callable).
        """
        answer = (answer_cells or {}).get(self.cell)
        where = (f"made by your answer {answer} when the grader called it on a hidden input" if answer is not None
                 else f"In [{self.cell}], line {self.line}")
        return (f"this answer calls {self.name} ({where}), which computes the graded "
                "quantity; the rule in the first cell asks you to compute it yourself")


def judge(calls, forbidden, ignore_cells=()):
    """The first recorded call into ``forbidden``, as a :class:`Finding`, or None.

    Parameters
    ----------
    calls : list of [name, cell, line]
        The calls recorded while the cells before the item's test ran (and its recording).
    forbidden : set of str
        :func:`forbidden_set` of the item's graded quantity.
    ignore_cells : set of int
        Cells that are the course's, not the student's (test and recorder cells).

    Examples
    --------
    >>> judge([["butterfly_edu.planning.plan_orbit", 4, 2]], {"butterfly_edu.planning.plan_orbit"})
    Finding(name='butterfly_edu.planning.plan_orbit', cell=4, line=2)
    >>> judge([["butterfly_edu.planning.plan_orbit", 4, 2]], {"butterfly_edu.planning.plan_orbit"}, {4}) is None
    True
    """
    for name, cell, line in calls:
        if name in forbidden and cell not in ignore_cells:
            return Finding(name, cell, line)
    return None

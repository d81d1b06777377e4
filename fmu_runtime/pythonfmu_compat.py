"""Work-arounds for the native libraries of pythonfmu 0.7.0 and pythonfmu3 0.3.4, the slave's
hand-over to the FMI 2.0 status shim's direct calls, and the missing-dependency message (no
FMI import, no model code).

Part of the FMU runtime (``fmu_runtime``, staged into each FMU beside its model package;
docs/design.md, section 9).

pythonfmu's ``fmi2Instantiate`` (``findClass`` and the ``PySlaveInstance`` constructor
in ``PySlaveInstance.cpp``) leaks at every instance:

* it re-executes the slave file (globals: the module's, locals: a fresh dict), keeps a
  list of the ``__mro__`` of every class found in those locals and a repr of each MRO
  entry, and never releases them: each re-executed slave class (with its methods and
  code objects, ~40 kB) stays alive for good;
* it releases one reference to the module's globals that it never took
  (``Py_DECREF`` of the borrowed ``PyModule_GetDict``): today the leaked classes'
  methods hold those references, so without them the globals would be freed;
* it inserts the resources folder at the front of ``sys.path`` and never removes it.

``first_definition`` and ``drop_duplicate_paths`` reduce that to about 1 kB per
instance (a list and a few short strings that only pythonfmu's C++ could release).
"""
import _thread
import sys
import weakref

#: Value reference on which the FMI 3.0 status shim (build/fmi3_status_shim.c) hands the
#: ``startTime`` of fmi3EnterInitializationMode to the slave, with an fmi3SetFloat64 just
#: before it forwards that call: pythonfmu3 0.3.4 drops the argument (its
#: ``setup_experiment`` is never called). It is no variable of modelDescription.xml; the FMI 3.0
#: slaves accept it only before initialisation (docs/design.md, section 11). Below 2**31:
#: pythonfmu3 hands value references to Python as C ints.
START_TIME_VR = 0x7FFFFF00


def first_definition(cls):
    """Class decorator of a slave class: on pythonfmu's re-execution, the first class.

    At the first import it returns ``cls``. When pythonfmu re-executes the module it
    returns the class of the first import instead (so the new copy is collected),
    keeps one reference to the module's globals for the one pythonfmu releases, and
    removes every other class from the re-execution's namespace (pythonfmu would keep
    their reprs).
    """
    caller = sys._getframe(1)
    namespace = caller.f_globals
    first = namespace.get(cls.__name__)
    if first is None or caller.f_locals is namespace:
        return cls
    namespace.setdefault("_PYTHONFMU_GLOBALS_REFS", []).append(namespace)
    rerun = caller.f_locals
    for name in [n for n, v in rerun.items() if isinstance(v, type)]:
        del rerun[name]
    return first


def drop_duplicate_paths():
    """Remove repeated entries from ``sys.path``, keeping the first of each.

    Call it from the slave's ``__init__``: pythonfmu adds the resources folder once
    per instance. Only later duplicates go, so what an import finds does not change.
    """
    seen = set()
    sys.path[:] = [p for p in sys.path if not (p in seen or seen.add(p))]


def kernel_warning(model_name, package):
    """The warning of an FMU whose compiled kernel (``package``'s ``_kernel``) was refused or
    failed to load (:data:`fmu_runtime.native.PROBLEMS`), or None: the adapters log it with
    status warning at instantiation (the pure-Python code runs instead, same results)."""
    from fmu_runtime import native

    why = native.PROBLEMS.get(package)
    if why is None:
        return None
    return (f"{model_name}: its compiled kernel is not used, the Python code runs instead "
            f"(same results, slower): {why}")


def missing_dependency(model_name, exc, resources, tool="pythonfmu"):
    """The message for a Python that lacks a package of ``resources/requirements.txt``.

    Both slaves import numpy (through their pure functions) in a ``try`` and report
    this from ``__init__`` instead of failing with a bare ModuleNotFoundError.
    """
    resources = str(resources).rstrip("/") or "/"     # pythonfmu3's ends in '/'
    return (f"{model_name}: the Python that runs this FMU (Python "
            f"{sys.version.split()[0]}, prefix {sys.prefix}) cannot import "
            f"{getattr(exc, 'name', None) or 'numpy'} ({exc}); install the packages "
            f"listed in {resources}/requirements.txt into it, e.g. 'python3 -m pip "
            f"install -r {resources}/requirements.txt' or '{tool} deploy -f "
            f"{model_name}.fmu'; a C host may instead set PYTHONPATH to a "
            f"site-packages that has it (see documentation/externalDependencies.txt)")


# the slave each thread constructed last (weakly held), until the FMI 2.0 status shim takes it
_OFFERED = {}
#: How many slaves the status shim has taken for its direct calls (tests read it).
DIRECT_TAKEN = 0


def offer_direct_calls(slave):
    """End of an FMI 2.0 slave's ``__init__``: offer the slave to the status shim.

    Right after pythonfmu's fmi2Instantiate or fmi2Reset has constructed the slave, the
    shim (build/fmi2_shim_direct.h) takes it on the same thread with
    :func:`direct_calls` and then makes fmi2SetReal, fmi2GetReal and fmi2DoStep call its
    methods itself, past pythonfmu's C++ (docs/design.md, section 9). Held weakly: a
    slave that no shim takes (a build without the shim) is not kept alive.
    """
    _OFFERED[_thread.get_ident()] = weakref.ref(slave)


def direct_calls(instance_name):
    """For the status shim: ``(set_real, get_real, do_step, log_queue)`` of the slave this
    thread offered last, which is then no longer offered; None if there is none, or if it
    is not the instance ``instance_name`` (an older offer).

    These are what pythonfmu calls by name at each fmi2SetReal, fmi2GetReal, fmi2DoStep
    and the list it drains after each call; the slaves never rebind them.
    """
    global DIRECT_TAKEN
    ref = _OFFERED.pop(_thread.get_ident(), None)
    slave = None if ref is None else ref()
    if slave is None or slave.instance_name != instance_name:
        return None
    DIRECT_TAKEN += 1
    return slave.set_real, slave.get_real, slave.do_step, slave.log_queue


class CoreSlave:
    """Mixin of the slave classes (FMI 2.0 and 3.0, docs/design.md, section 11): the life
    cycle, the step and the FMU state are those of ``self._core`` (the package's
    ``slave_core`` object). ``_step_failed`` is what ``do_step`` returns after a step that
    logged an error (``self._failed``): True for pythonfmu (the status shim makes it
    fmi2Error), an error ``Fmi3StepResult`` for pythonfmu3 (fmi3Error even without the shim).
    """

    _step_failed = True
    _failed = False

    def enter_initialization_mode(self):
        self._core.enter_initialization_mode()

    def exit_initialization_mode(self):
        self._core.exit_initialization_mode()

    def terminate(self):
        self._core.terminate()

    def do_step(self, current_time, step_size):
        self._failed = False
        self._core.do_step(current_time, step_size)
        return self._step_failed if self._failed else True

    def _get_fmu_state(self):
        return self._core.get_state()

    def _set_fmu_state(self, state):
        self._core.set_state(state)


class VariablesAtBuild:
    """Mixin of the FMI 2.0 slave classes: the variables are registered when pythonfmu's
    build asks for modelDescription.xml (``to_xml``), by the class's
    ``_register_variables()``, not in ``__init__``. pythonfmu 0.7.0's fmi2Reset constructs
    the slave again, and at run time nothing reads ``vars``: every value call and the FMU
    state go to the core. That spares some fifty variable objects per instance and per
    reset. (The FMI 3.0 slaves read ``vars`` and register in ``__init__``.)"""

    def to_xml(self, model_options=dict()):  # noqa: B006 - pythonfmu's signature
        if not self.vars:
            self._register_variables()
        return super().to_xml(model_options)


def bind_value_calls(slave, core, calls):
    """Bind the value calls of ``slave`` to ``core``: for each ``(word, suffix, default)`` of
    ``calls`` (e.g. ``("Float64", "reals", 0.0)``) ``slave.get_<word>`` / ``slave.set_<word>``
    become the core's ``get_<suffix>`` / ``set_<suffix>``; a type the core has no methods for
    is refused (``core.no_such_type(call, vrs)`` reports it, a getter returns ``default`` per
    value reference). One mapping for every model and both FMI versions."""
    for word, suffix, default in calls:
        for op in ("get", "set"):
            method = getattr(core, f"{op}_{suffix}", None)
            if method is None:
                method = _refusal(core, f"{op}{word}", default if op == "get" else None)
            setattr(slave, f"{op}_{word.lower()}", method)


def _refusal(core, call, default):
    if call.startswith("get"):
        def refuse(vrs):
            core.no_such_type(call, vrs)
            return [default] * len(vrs)
    else:
        def refuse(vrs, values):
            core.no_such_type(call, vrs)
    refuse.__name__ = call
    return refuse

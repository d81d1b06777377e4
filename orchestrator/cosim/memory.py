"""Memory that pythonfmu 0.7.0 FMU instances leave behind, and when a process should recycle.

For long-lived processes that create many FMU instances (sweep workers). No FMI calls here.

What leaked and what was fixed (issue 10; both FMUs, measured with fmpy's FMU2Slave,
Python 3.11): pythonfmu's ``fmi2Instantiate`` (``findClass`` and the ``PySlaveInstance``
constructor in ``src/pythonfmu/PySlaveInstance.cpp``) re-executes the slave module at
every instance and keeps every class that re-execution defines, with its methods and
code objects: ~40 kB (plant) / ~60 kB (controller) per instance, linear, and about
105 kB per sweep case. ``pythonfmu_compat.py`` in each FMU package stops that; what is
left is allocated and never released by that C++ code, out of reach from Python:

* for each class in the re-executed module's namespace (after the work-around: the
  slave class alone), the list ``PySequence_List(__mro__)`` and, per MRO entry, the
  objects of ``PyBytes_AsString(PyUnicode_AsUTF8String(PyObject_Repr(item)))``;
* the ``PyUnicode_FromString`` of the resources path given to ``PyList_Insert``
  (``sys.path`` itself no longer grows: the slaves drop the duplicate entries).

That is about 14 Python objects (~1 kB) per instance; the resident set grows by
2-3 kB per instance (allocator fragmentation included, less per instance over longer
runs): 1,000 instantiate/free cycles +2-3 MB, 1,000 sweep cases (two instances each,
0.05 s runs) +4.0 MB in one process (tests/test_fmu_robustness.py measures the first).

Sweep workers reset their instances between completed cases (fmi2Reset, no new
instance: orchestrator/sweep/worker.py). A reset cycle grows the resident set less: about
1.1 kB against 3.5 kB per instantiate/free cycle (controller FMU, 400 cycles, one process).

A process that runs more than :data:`CASES_PER_PROCESS` cases, or whose resident set
has grown by more than :data:`MAX_RSS_GROWTH` since it started working, should be
replaced by a fresh one (:func:`should_recycle`).
"""
from __future__ import annotations

import os

#: Cases one worker process may run before it is replaced (~20 MB of pythonfmu leak);
#: the environment variable named by :data:`CASES_ENV` overrides it (tests use it). It is
#: read at each check, not at import: a sweep worker is forked from a server process that
#: imported this module before the worker's environment was set (orchestrator/sweep/run.py,
#: ``local_cluster``).
CASES_PER_PROCESS = 5000
CASES_ENV = "SPACEROBOT_CASES_PER_PROCESS"

#: Growth of the resident set [bytes] after which a worker should be replaced anyway.
MAX_RSS_GROWTH = 64 * 2**20


def rss_bytes() -> int:
    """Resident set size of this process [bytes] (Linux: /proc/self/statm)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def cases_per_process() -> int:
    """:data:`CASES_PER_PROCESS`, or the value of the environment variable :data:`CASES_ENV`."""
    return int(os.environ.get(CASES_ENV, CASES_PER_PROCESS))


def should_recycle(cases_done: int, rss_at_start: int | None = None) -> bool:
    """True when a worker that has run ``cases_done`` cases should be replaced.

    ``rss_at_start``: :func:`rss_bytes` after the worker's first case (its warm-up);
    None checks the case count only.
    """
    if cases_done >= cases_per_process():
        return True
    return rss_at_start is not None and rss_bytes() - rss_at_start > MAX_RSS_GROWTH

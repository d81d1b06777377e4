"""orchestrator/processes.py's Pool with trivial jobs (real forked workers, no FMU):
jobs that need others, jobs that need what the parent loads after the fork, a worker that
dies, a job that raises."""
from __future__ import annotations

import os
import signal

import pytest

from orchestrator.processes import NOT_RUN, Job, Lost, Pool

# what the parent "loads" in refresh(): a worker forked before it does not have it
LOADED = {"value": None}


def square(x):
    return x * x


def add(pair):
    return pair[0] + pair[1]


def loaded(_):
    return LOADED["value"], os.getpid()


def die(_):
    os.kill(os.getpid(), signal.SIGKILL)


def fail(_):
    raise ValueError("this job fails")


HANDLERS = {"square": square, "add": add, "loaded": loaded, "die": die, "fail": fail}


def test_a_job_runs_once_what_it_needs_has_finished_with_their_values():
    with Pool(2, HANDLERS) as pool:
        jobs = [Job("square", 3), Job("square", 4),
                Job("add", needs=(0, 1), make=lambda a, b: (a, b)),
                Job("add", needs=(2, 0), make=lambda c, a: (c, -a))]
        seen = []
        assert pool.run(jobs, done=lambda i, v: seen.append(i)) == [9, 16, 25, 16]
    assert sorted(seen) == [0, 1, 2, 3] and seen.index(2) < seen.index(3)


def test_a_fresh_job_runs_in_a_worker_forked_after_refresh():
    def refresh():
        LOADED["value"] = "loaded after the fork"

    LOADED["value"] = None
    try:
        with Pool(2, HANDLERS) as pool:
            first = [w.process.pid for w in pool.workers]
            out = pool.run([Job("loaded"), Job("loaded", fresh=True)], refresh=refresh)
            assert out[0] == (None, out[0][1]) and out[0][1] in first
            assert out[1][0] == "loaded after the fork" and out[1][1] not in first
            assert len(pool.workers) == 2                   # one was replaced, not added
    finally:
        LOADED["value"] = None


def test_a_worker_that_dies_loses_its_job_only():
    with Pool(2, HANDLERS) as pool:
        out = pool.run([Job("die"), Job("square", 5), Job("square", 6),
                        Job("add", needs=(0, 1), make=lambda a, b: (a, b)),
                        Job("square", 7)])
        assert isinstance(out[0], Lost)
        assert out[0].reason == "the worker process running it ended (killed by SIGKILL)"
        assert out[1:3] == [25, 36] and out[3] is NOT_RUN and out[4] == 49
        assert all(w.process.is_alive() for w in pool.workers)   # the dead one replaced


def test_an_exception_in_a_job_is_raised_after_the_running_jobs():
    with Pool(2, HANDLERS) as pool:
        with pytest.raises(ValueError, match="this job fails"):
            pool.run([Job("fail"), Job("square", 2)])


def test_a_stop_signal_right_after_the_fork_waits_for_the_workers_handler():
    """The parent may stop its workers at any moment, also while one is being forked: the
    signal must reach the worker's handler (a stop request), not SIGUSR1's default action
    (the worker's death) in the moment before the handler is installed."""
    from orchestrator.processes import STOP_SIGNAL

    with Pool(2, HANDLERS) as pool:
        for w in pool.workers:                 # at once, before the children have started
            os.kill(w.process.pid, STOP_SIGNAL)
        out = pool.run([Job("square", 3), Job("square", 4)])
        assert out == [9, 16], out
        assert all(w.process.is_alive() for w in pool.workers)

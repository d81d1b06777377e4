"""Sweep workers replace themselves before pythonfmu's per-instance leak matters.

What pythonfmu 0.7.0's C++ keeps per FMU instance (about 1 kB, out of reach from
Python, see orchestrator/cosim/memory.py) is bounded by recycling: a Dask worker
that has run ``CASES_PER_PROCESS`` cases (or grown by ``MAX_RSS_GROWTH``) is
restarted by the sweep once its case is recorded. Here the limit is lowered
through the environment to 2 cases, so a 8-case sweep on 2 workers must run on
more than 2 worker processes, and every case still gives its row.
"""
from __future__ import annotations

import csv

import pytest

from orchestrator.sweep.design import Axis, Design, Settings
from orchestrator.sweep.run import TABLE, local_cluster, run_sweep


# with and without the case timeout: the client then does not follow which case runs where
# (no announcements), and the outcome names the worker to restart
@pytest.mark.parametrize("case_timeout", [None, 0])
def test_workers_are_recycled_after_their_case_limit(built_fmus, tmp_path, monkeypatch,
                                                     case_timeout):
    monkeypatch.setenv("SPACEROBOT_CASES_PER_PROCESS", "2")    # inherited by the workers
    from distributed import Client

    d = Design(grid=[Axis("m_payload", [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])],
               settings=Settings(stop_time=0.05, output_interval=1e-2))
    with local_cluster(2) as cluster, Client(cluster) as client:
        res = run_sweep(d, built_fmus, tmp_path, client=client, progress=False, plots=[],
                        case_timeout=case_timeout)
    assert res.counts["ok"] == 8 and res.ran == 8
    with open(tmp_path / TABLE, newline="") as f:
        rows = list(csv.DictReader(f))
    pids = {r["worker"] for r in rows}
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    assert len(pids) > 2, pids                  # the 2 workers were replaced at least once

"""Sweep workers reuse their FMU instances with fmi2Reset, bit for bit like fresh ones.

A worker process keeps one instance per FMU after a case that completed
(orchestrator/sweep/worker.py, ``Slave.keep_instance`` in orchestrator/cosim/master.py);
the next case starts with fmi2Reset instead of fmi2Instantiate (issue 13: the per-case
overhead of a sweep). fmi2Reset must put every variable back to its start value, so each
case gives exactly (``np.array_equal``, every recorded signal) what a fresh instance of
the real FMUs gives, whatever case ran before it: other parameters, other step sizes, a
case that failed, one that diverged, one stopped by its wall-time limit.
"""
from __future__ import annotations

import numpy as np
import pytest
from same_result import assert_same_result

from orchestrator.cosim.system import CONTROLLER, PLANT, Scenario, run_scenario
from orchestrator.sweep import worker

STOP = 0.3
SETTINGS = dict(stop_time=STOP, base_step=1e-3, output_interval=1e-2)


@pytest.fixture(scope="module")
def shas(built_fmus):
    found = {r: worker.file_sha256(p) for r, p in built_fmus.items()}
    for r, p in built_fmus.items():
        worker.install_fmu(found[r], p.name, worker._local_root(), source=p)
    return found


def fresh(built_fmus, parameters, settings):
    """The same case through new Slave objects and new instances (run_scenario)."""
    sc = Scenario(name="case", parameters=dict(parameters), **settings)
    return run_scenario(sc, built_fmus[PLANT].parent)


def reused(parameters, settings, shas):
    return worker._simulate(parameters, settings, shas)


def live_component(role, shas):
    s = worker._LIVE.get((shas[role], role))
    return None if s is None or s.fmu is None else s.fmu.component


def test_reset_instances_give_the_results_of_fresh_ones(built_fmus, shas):
    a = {"plant.m_payload": 2.0, "plant.K1": 300.0}
    b = {"plant.m_payload": 15.0, "controller.Kv1": 80.0, "controller.enable_fast": False}
    want_a, want_b = fresh(built_fmus, a, SETTINGS), fresh(built_fmus, b, SETTINGS)
    assert not np.array_equal(want_a["plant.q1"], want_b["plant.q1"])   # really different
    first = reused(a, SETTINGS, shas)
    comps = {r: live_component(r, shas) for r in (PLANT, CONTROLLER)}
    assert all(comps.values())                       # kept after a completed case
    for params, want in ((b, want_b), (a, want_a), (b, want_b)):
        got = reused(params, SETTINGS, shas)
        assert_same_result(got, want)
        # the same instances, reset (no fmi2Instantiate)
        assert {r: live_component(r, shas) for r in comps} == comps
    assert_same_result(first, want_a)


def test_reuse_after_other_steps_and_after_cases_that_did_not_complete(built_fmus, shas):
    case = {"plant.m_payload": 4.0}
    want = fresh(built_fmus, case, SETTINGS)
    slow_ctrl = dict(SETTINGS, controller_step=2e-3)
    assert_same_result(reused(case, slow_ctrl, shas), fresh(built_fmus, case, slow_ctrl))
    assert_same_result(reused(case, SETTINGS, shas), want)
    # an FMU error at initialisation: the instances are freed, the next case gets new ones
    bad = reused({"controller.Lambda1": -1.0}, SETTINGS, shas)
    assert bad.status == "failed" and "Lambda1" in bad.error
    assert live_component(CONTROLLER, shas) is None
    assert_same_result(reused(case, SETTINGS, shas), want)
    # a diverged case (tau past its bound) and a case stopped by its wall-time limit
    div = reused({"controller.Kv1": 1e7}, SETTINGS, shas)
    assert div.status == "diverged"
    assert_same_result(reused(case, SETTINGS, shas), want)
    late = worker._simulate(case, SETTINGS, shas, wall_time_limit=1e-9)
    assert late.status == "timeout"
    assert_same_result(reused(case, SETTINGS, shas), want)


def test_run_case_metrics_equal_with_reuse(built_fmus, shas):
    from orchestrator.analysis import metrics

    case = {"plant.m_payload": 7.0, "plant.K2": 500.0}
    want = worker._flatten({k: v for k, v in metrics.compute(fresh(built_fmus, case, SETTINGS),
                                                             t_from=0.1).items()
                            if k not in metrics.NOT_COLUMNS})
    st = dict(SETTINGS, t_from=0.1)
    outs = [worker.run_case(case, st, shas) for _ in range(3)]
    for o in outs:
        assert o["status"] == "ok" and o["metrics"] == want

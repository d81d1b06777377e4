"""Several instances of our FMUs in one process (pythonfmu shares ``sys.modules``
between instances): two closed loops with different payloads give bit-identical
results to separate runs -- in one Master (4 slaves, explicit connections), in two
Masters running concurrently in two threads, and in one libcosim execution."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from orchestrator.cosim.master import Master
from orchestrator.errors import ConfigurationError
from orchestrator.interop import hosts

T = 1.0
PAYLOADS = {"_a": 0.0, "_b": 5.0}


# pytest-xdist (--dist loadgroup): the single-loop reference runs (module fixture) are made once.
pytestmark = pytest.mark.xdist_group("interop_instances")


def _names(suffix):
    return [r.replace("plant.", f"plant{suffix}.").replace("controller.", f"controller{suffix}.")
            for r in hosts.RECORD]


def _single(fmus, payload, algorithm):
    res = Master(hosts.loop_slaves(fmus, {"plant.m_payload": payload}),
                 algorithm=algorithm).run(T, output_interval=1e-3, record=list(hosts.RECORD))
    assert res.complete, res.error
    return res


def _assert_same(combined, suffix, single):
    for mine, ref in zip(_names(suffix), hosts.RECORD):
        assert np.array_equal(combined.data[mine], single.data[ref]), (suffix, ref)


@pytest.fixture(scope="module")
def separate(built_fmus):
    return {alg: {sfx: _single(built_fmus, p, alg) for sfx, p in PAYLOADS.items()}
            for alg in ("gauss-seidel", "jacobi")}


def test_payload_changes_the_result(separate):
    for runs in separate.values():
        assert np.max(np.abs(runs["_a"].data["plant.q2"] - runs["_b"].data["plant.q2"])) > 1e-3


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_two_loops_in_one_master(built_fmus, separate, algorithm):
    slaves, cons = [], []
    for sfx, payload in PAYLOADS.items():
        pair = hosts.loop_slaves(built_fmus, {"plant.m_payload": payload}, sfx)
        slaves += pair
        cons += hosts.loop_connections(pair)
    assert len(cons) == 16
    res = Master(slaves, connections=cons, algorithm=algorithm).run(
        T, output_interval=1e-3, record=_names("_a") + _names("_b"))
    assert res.complete, res.error
    for sfx in PAYLOADS:
        _assert_same(res, sfx, separate[algorithm][sfx])


def test_equal_name_connections_are_ambiguous_with_two_loops(built_fmus):
    """Connections by equal name would wire both plants to both controllers: the master
    refuses (each input is driven twice), so two loops need explicit connections."""
    slaves = hosts.loop_slaves(built_fmus, {}, "_a") + hosts.loop_slaves(built_fmus, {}, "_b")
    with pytest.raises(ConfigurationError, match="already driven"):
        Master(slaves)


def test_two_masters_in_two_threads(built_fmus, separate):
    results, errors = {}, []

    def run(sfx, payload):
        try:
            results[sfx] = _single(built_fmus, payload, "gauss-seidel")
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=run, args=item) for item in PAYLOADS.items()]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors, errors
    for sfx in PAYLOADS:
        for k in hosts.RECORD:
            assert np.array_equal(results[sfx].data[k], separate["gauss-seidel"][sfx].data[k])


def test_two_loops_in_one_libcosim_execution(built_fmus):
    both = hosts.run_libcosim(fmus=built_fmus, stop_time=T, step=1e-3,
                              instances=[(s, {"plant.m_payload": p}) for s, p in PAYLOADS.items()],
                              record=_names("_a") + _names("_b"))
    assert both.complete, both.error
    for sfx, payload in PAYLOADS.items():
        alone = hosts.run_libcosim(fmus=built_fmus, stop_time=T, step=1e-3,
                                   parameters={"plant.m_payload": payload})
        _assert_same(both, sfx, alone)

"""The FMI 3.0 FMUs in the other FMI 3.0 importers here (docs/fmi3.md):

* ecos (ecospy 0.7.2): the closed loop of the FMI 3.0 co-simulation FMUs, built through
  its API, equals our Jacobi master (ecos is a Jacobi master, see orchestrator/interop/hosts.py);
* fmu-manipulation-toolbox 2.0: ``fmutool -summary -check`` calls both FMUs compliant,
  and ``fmucontainer`` (FMI 3.0 container interface) embeds the FMI 3.0 loop;
  the container, run by fmpy, equals our Jacobi master bit for bit (in a child process:
  the container is C++ that loads the FMUs' libraries);
* fmpy's own ``simulate_fmu``: each FMI 3.0 FMU alone gives the FMI 2.0 FMU's numbers,
  and the plant as Model Exchange (CVode) follows its co-simulation (RK4).

libcosimpy 0.0.6 imports FMI 1.0/2.0 only (an FMI 3.0 FMU crashes it): it is never given
one (tests/test_fmi3_master.py checks the refusal).
"""
from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu

from orchestrator.cosim.master import Master
from orchestrator.interop import hosts

pytestmark = pytest.mark.xdist_group("fmi3_interop")

T = 0.5
STATES = ("plant.q1", "plant.q2", "plant.dq1", "plant.dq2", "plant.theta1", "plant.theta2",
          "plant.q0", "controller.qd1", "controller.qd2", "controller.w_norm")


@pytest.fixture(scope="module")
def jacobi3(fmi3_fmus):
    r = Master(hosts.loop_slaves(fmi3_fmus, {"plant.m_payload": 1.0}),
               algorithm="jacobi").run(T, output_interval=1e-3, record=list(hosts.RECORD))
    assert r.complete, r.error
    return r


def test_ecos_runs_the_fmi3_loop_like_our_jacobi_master(fmi3_fmus, jacobi3):
    e = hosts.run_ecos(fmus=fmi3_fmus, stop_time=T, parameters={"plant.m_payload": 1.0})
    assert e.complete, e.error
    assert np.allclose(e.time, jacobi3.time, rtol=0, atol=1e-12)
    # ecos accumulates time (t += h): states agree to rounding, not bitwise
    assert max(float(np.max(np.abs(e[k] - jacobi3[k]))) for k in STATES) < 1e-12


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_fmutool_calls_the_fmi3_fmus_compliant(fmi3_fmus, key):
    report = hosts.fmutool_check(fmi3_fmus[key])
    assert "compliant with FMI-3.0" in report and "No semantic error against the FMI-3" in report


def test_fmucontainer_of_the_fmi3_loop_equals_our_jacobi_master(fmi3_fmus, tmp_path):
    fmus = dict(fmi3_fmus)
    ref = Master(hosts.loop_slaves(fmus), algorithm="jacobi").run(
        T, output_interval=1e-3, record=list(hosts.RECORD))
    container = hosts.build_container(fmus, tmp_path / "loop.fmu", fmi=3)
    r = hosts.run_container(container, stop_time=T)
    assert r.complete, r.error
    assert np.allclose(r.time, ref.time, rtol=0, atol=1e-12)
    differ = [k for k in hosts.RECORD if not np.array_equal(r[k], ref[k])]
    assert differ == [], {k: float(np.max(np.abs(r[k] - ref[k]))) for k in differ}


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_simulate_fmu_fmi3_equals_fmi2(built_fmus, fmi3_fmus, key):
    kw = dict(stop_time=0.2, step_size=1e-3, output_interval=1e-3)
    r2, r3 = simulate_fmu(str(built_fmus[key]), **kw), simulate_fmu(str(fmi3_fmus[key]), **kw)
    names = [n for n in r2.dtype.names if n != "time"]
    assert names and set(names) <= set(r3.dtype.names)
    for n in names:
        assert np.array_equal(r2[n], r3[n]), n


def test_simulate_fmu_model_exchange_plant_follows_cosimulation(fmi3_fmus):
    """Open loop with a constant torque (fmpy's input table): CVode vs RK4."""
    inp = np.array([(0.0, 2.0, -1.0), (1.0, 2.0, -1.0)],
                   dtype=[("time", float), ("tau1", float), ("tau2", float)])
    kw = dict(stop_time=0.5, output_interval=1e-3, input=inp, output=["q1", "q2", "q0"])
    cs = simulate_fmu(str(fmi3_fmus["plant"]), fmi_type="CoSimulation", step_size=1e-3, **kw)
    me = simulate_fmu(str(fmi3_fmus["plant"]), fmi_type="ModelExchange", solver="CVode",
                      relative_tolerance=1e-8, **kw)
    assert len(cs) == len(me)
    assert max(float(np.max(np.abs(cs[n] - me[n]))) for n in ("q1", "q2", "q0")) < 1e-7
    assert abs(cs["q1"][-1] - cs["q1"][0]) > 1e-3       # the torque moved the joint

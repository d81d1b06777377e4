"""The optional compiled kernels and their pure-Python fallback give the same results.

docs/design.md, section 7: ``fmu_plant/_kernel.c`` (the RK4 sub-steps of
``dynamics.advance``, eqs 1-2) and ``fmu_controller/_kernel.c`` (the RBF network's
evaluation, eq 20, and Euler step, eqs 26-28) are loaded by ``native.load``; without
them the Python/numpy functions run. Both ways are tested here: function by function,
over a whole 20 s paper run in-process, and through the real FMUs (with and without
``SPACEROBOT_PURE_PYTHON``), and the loader's fallback when nothing can be compiled.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_controller import laws, rbf
from fmu_plant import dynamics as dyn
from fmu_runtime import native

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("fmu_plant", "fmu_controller")


def test_the_kernels_are_loaded_in_a_source_checkout():
    """This checkout has a C compiler: the kernels are compiled and used (else the
    comparisons below would compare the fallback with itself)."""
    assert not native.disabled()
    assert dyn._KERNEL is not None
    assert rbf._KERNEL is not None


# ------------------------------------------------------------------ plant
@pytest.mark.parametrize("max_substep", [1e-3, 2.5e-4, 3e-4])
def test_plant_advance_kernel_is_bit_identical_to_python(max_substep):
    rng = np.random.default_rng(7)
    params = [dyn.PlantParams(), dyn.PlantParams(m_payload=3.0, K1=50.0, B2=0.4)]
    for p in params:
        mdl = dyn.make_model(p)
        for _ in range(300):
            y = tuple(rng.uniform(-3.0, 3.0, 10).tolist())
            u = rng.uniform(-20.0, 20.0, 4).tolist()
            fast = dyn.advance(y, 1e-3, max_substep, *u, mdl)
            slow = dyn.advance(y, 1e-3, max_substep, *u, mdl, kernel=False)
            assert type(fast) is tuple and len(fast) == dyn.N_STATE
            assert fast == slow                    # every component, bit for bit


def test_plant_kernel_propagates_non_finite_values_like_python():
    mdl = dyn.make_model(dyn.PlantParams())
    y = dyn.initial_state()
    for bad in (float("nan"), float("inf")):
        fast = dyn.advance(y, 1e-3, 1e-3, bad, 0.0, 0.0, 0.0, mdl)
        slow = dyn.advance(y, 1e-3, 1e-3, bad, 0.0, 0.0, 0.0, mdl, kernel=False)
        assert [repr(a) for a in fast] == [repr(b) for b in slow]


# ------------------------------------------------------------------ controller
def _random_network(rng, n=35):
    net = rbf.initial_network(n, 3)
    return rbf.Network(rng.normal(0.0, 2.0, net.W.shape), net.c, net.sigma)


# the kernel sums in index order where numpy calls BLAS, and calls libm's exp: results
# agree to a few units in the last place (relative to the size of the terms)
ULPS = 16 * np.finfo(float).eps


def test_hidden_layer_kernel_agrees_with_numpy():
    rng = np.random.default_rng(11)
    net = _random_network(rng)
    for _ in range(300):
        x = rng.uniform(-2.0, 2.0, rbf.N_INPUTS)
        phi_k, Z_k, tau_k, wsq_k = rbf.hidden_layer(x, net.c, net.sigma, net.W)
        phi_n, Z_n, tau_n, wsq_n = rbf.hidden_layer(x, net.c, net.sigma, net.W, kernel=False)
        np.testing.assert_array_equal(Z_k, Z_n)                 # element-wise: exact
        # phi = exp(a): an error of a few ulps of the exponent a is a relative one in phi
        assert np.all(np.abs(phi_k - phi_n) <= ULPS * phi_n * (1.0 + np.abs(np.log(phi_n))))
        scale = float(np.abs(phi_n) @ np.abs(net.W).sum(axis=1))
        assert np.max(np.abs(np.subtract(tau_k, tau_n))) <= ULPS * scale
        assert abs(wsq_k - wsq_n) <= ULPS * wsq_n
        assert all(type(v) is float for v in tau_k)


@pytest.mark.parametrize("adapt_centres,adapt_widths", [(True, True), (True, False),
                                                       (False, True), (False, False)])
def test_euler_step_kernel_agrees_with_numpy(adapt_centres, adapt_widths):
    rng = np.random.default_rng(5)
    net = _random_network(rng)
    for _ in range(100):
        x = rng.uniform(-2.0, 2.0, rbf.N_INPUTS)
        phi_, Z = rbf.gaussian(x, net.c, net.sigma)
        s = rng.normal(0.0, 1.0, 2)
        args = (net, phi_, Z, s, float(np.hypot(*s)), 1e-3, 3.0, 2.0, 4.0, 0.01,
                adapt_centres, adapt_widths, 0.05)
        fast = rbf.euler_step(*args)
        slow = rbf.euler_step(*args, kernel=False)
        np.testing.assert_array_equal(fast.W, slow.W)           # element-wise: exact
        for new, ref, old, on in ((fast.c, slow.c, net.c, adapt_centres),
                                  (fast.sigma, slow.sigma, net.sigma, adapt_widths)):
            if not on:
                assert new is old and ref is old
            # (W s)_j is the one sum: a few ulps of the step h K2 |(H W s)_jk|
            np.testing.assert_allclose(new, ref, rtol=0.0, atol=ULPS * (1.0 + np.abs(ref).max()))
        for a in fast:
            assert a.flags.c_contiguous and a.dtype == np.float64
        assert fast.W is not net.W


def test_euler_step_kernel_projection_keeps_nan_like_numpy_maximum():
    rng = np.random.default_rng(2)
    net = _random_network(rng, 4)
    phi_, Z = rbf.gaussian(np.zeros(rbf.N_INPUTS), net.c, net.sigma)
    Z[1, 3] = np.nan
    s = np.array([0.3, -0.2])
    fast = rbf.euler_step(net, phi_, Z, s, 0.36, 1e-3, 3.0, 2.0, 4.0, 0.01, True, True, 0.05)
    slow = rbf.euler_step(net, phi_, Z, s, 0.36, 1e-3, 3.0, 2.0, 4.0, 0.01, True, True, 0.05,
                          kernel=False)
    np.testing.assert_array_equal(np.isnan(fast.sigma), np.isnan(slow.sigma))
    assert np.isnan(fast.sigma[1, 3])
    assert np.all(fast.sigma[~np.isnan(fast.sigma)] >= 0.05)


def test_is_finite_kernel_agrees_with_numpy(monkeypatch):
    rng = np.random.default_rng(4)
    net = _random_network(rng, 5)
    cases = [net]
    for name, bad in (("W", np.inf), ("c", np.nan), ("sigma", -np.inf), ("W", 1e200)):
        arrays = net._asdict()
        arrays[name] = arrays[name].copy()
        arrays[name][2, 1] = bad
        cases.append(rbf.Network(**arrays))
    fast = [rbf.is_finite(n) for n in cases]
    monkeypatch.setattr(rbf, "_KERNEL", None)
    assert fast == [rbf.is_finite(n) for n in cases] == [True, False, False, False, False]


def test_arrays_the_kernel_cannot_take_fall_back_to_numpy():
    """Non-contiguous or non-float64 arrays: the numpy code runs (same values)."""
    rng = np.random.default_rng(3)
    net = _random_network(rng, 6)
    c_strided = np.asfortranarray(net.c)
    x = rng.uniform(-1.0, 1.0, rbf.N_INPUTS)
    got = rbf.hidden_layer(x, c_strided, net.sigma, net.W)
    ref = rbf.hidden_layer(x, net.c, net.sigma, net.W, kernel=False)
    np.testing.assert_array_equal(got[0], ref[0])
    assert got[2] == ref[2]
    x32 = x.astype(np.float32)
    got = rbf.hidden_layer(x32, net.c, net.sigma, net.W)
    ref = rbf.hidden_layer(x32, net.c, net.sigma, net.W, kernel=False)
    np.testing.assert_array_equal(got[0], ref[0])


def test_controller_evaluate_and_adapt_agree_both_ways(monkeypatch):
    p = laws.ControllerParams()
    rng = np.random.default_rng(9)
    net_k = net_p = laws.initial_network(p)
    for k in range(200):
        meas = tuple(rng.uniform(-0.3, 0.3, 6).tolist())
        out_k, smp_k = laws.evaluate(k * 1e-3, meas, net_k, p)
        net_k = laws.adapt(net_k, smp_k, p, 1e-3)
        with monkeypatch.context() as m:
            m.setattr(rbf, "_KERNEL", None)
            out_p, smp_p = laws.evaluate(k * 1e-3, meas, net_p, p)
            net_p = laws.adapt(net_p, smp_p, p, 1e-3)
        np.testing.assert_allclose(laws.flatten(out_k), laws.flatten(out_p), rtol=0, atol=1e-12)
        for a, b in zip(net_k, net_p):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ whole runs
_INPROCESS = """\
import json, sys
import numpy as np
from fmu_controller import rbf
from fmu_plant import dynamics
from orchestrator.analysis.inprocess import run_inprocess
from orchestrator.cosim.system import Scenario
r = run_inprocess(Scenario(stop_time=float(sys.argv[1])))
np.savez(sys.argv[2], **{k: v for k, v in r.data.items()})
print(json.dumps({"plant": dynamics._KERNEL is not None, "controller": rbf._KERNEL is not None}))
"""


def _run(code, *args, pure=False, env=None):
    env = {**os.environ, **(env or {})}
    env.pop(native.PURE_PYTHON_ENV, None)
    if pure:
        env[native.PURE_PYTHON_ENV] = "1"
    proc = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _max_difference(a, b):
    """Largest |a - b| over every output, each scaled by max(1, its largest |b|)."""
    with np.load(a) as da, np.load(b) as db:
        assert set(da.files) == set(db.files)
        return max(float(np.max(np.abs(da[k] - db[k])) / max(1.0, np.max(np.abs(db[k]))))
                   for k in da.files)


def test_paper_run_in_process_same_results_with_and_without_kernels(tmp_path):
    """The 20 s paper run (tau_f on, 1 ms): every recorded output within 1e-12 (relative
    to its own size where that exceeds 1: torques of up to ~40 N m differ by up to
    ~2.4e-12 N m, from the reordered sums of the network, see rbf.hidden_layer)."""
    used = _run(_INPROCESS, 20.0, tmp_path / "k.npz")
    assert used == {"plant": True, "controller": True}
    used = _run(_INPROCESS, 20.0, tmp_path / "p.npz", pure=True)
    assert used == {"plant": False, "controller": False}
    assert _max_difference(tmp_path / "k.npz", tmp_path / "p.npz") <= 1e-12


def test_without_a_compiler_a_source_checkout_falls_back_to_python(tmp_path):
    used = _run(_INPROCESS, 0.1, tmp_path / "n.npz",
                env={"CC": "/nonexistent/cc", "XDG_CACHE_HOME": str(tmp_path / "cache")})
    assert used == {"plant": False, "controller": False}
    ref = _run(_INPROCESS, 0.1, tmp_path / "p.npz", pure=True)
    assert ref == used
    assert _max_difference(tmp_path / "n.npz", tmp_path / "p.npz") == 0.0


def test_a_failed_compile_is_reported_not_raised(tmp_path):
    bad = tmp_path / "_kernel.c"
    bad.write_text("this is not C\n")
    why = native.build(bad, tmp_path / "out" / "_kernel.so")
    assert why and "error" in why.lower()
    assert not (tmp_path / "out" / "_kernel.so").exists()
    assert not list((tmp_path / "out").iterdir())           # no partial file left


def test_the_build_takes_the_kernel_from_the_cache_and_builds_without_one(tmp_path,
                                                                         monkeypatch):
    """The FMU build copies the kernel from the cache (compiled there once: the entry a
    source checkout uses too); when the cache folder cannot be written it compiles into
    the FMU's package directly, with the same bytes."""
    from spacerobot_build.stage import build_kernel

    pkg = REPO / "fmu_plant"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    entry = native.cache_path(pkg / "_kernel.c", "fmu_plant")
    assert not entry.exists()
    for staged in "abc":
        (tmp_path / staged).mkdir()
    first = build_kernel(pkg, tmp_path / "a")
    assert entry.is_file() and first.read_bytes() == entry.read_bytes()
    stamp = entry.stat().st_mtime_ns
    second = build_kernel(pkg, tmp_path / "b")                 # a cache hit: no compile
    assert entry.stat().st_mtime_ns == stamp and second.read_bytes() == entry.read_bytes()
    (tmp_path / "not_a_folder").write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "not_a_folder"))
    third = build_kernel(pkg, tmp_path / "c")
    assert third.read_bytes() == entry.read_bytes()


def test_another_compiler_is_another_cache_entry(tmp_path, monkeypatch):
    source = REPO / "fmu_plant" / "_kernel.c"
    here = native.cache_path(source, "fmu_plant")
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\nexec cc \"$@\"\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    assert native.cache_path(source, "fmu_plant") != here
    monkeypatch.setenv("CC", str(tmp_path / "missing-cc"))
    assert native.cache_path(source, "fmu_plant") != here


def test_the_fmus_carry_the_compiled_kernel_and_not_its_source(built_fmus):
    for key, pkg in (("plant", "fmu_plant"), ("controller", "fmu_controller")):
        names = zipfile.ZipFile(built_fmus[key]).namelist()
        assert any(n.startswith(f"resources/{pkg}_") and n.endswith(f"/_kernel{native.EXT_SUFFIX}")
                   for n in names), names
        assert not any(n.endswith(".c") for n in names), names


_THROUGH_FMUS = """\
import json, sys
import numpy as np
from orchestrator.cosim.system import Scenario, run_scenario
r = run_scenario(Scenario(stop_time=float(sys.argv[2])), sys.argv[1])
assert r.complete, r.error
np.savez(sys.argv[3], **{k: v for k, v in r.data.items()})
used = {n.split('.')[0].rsplit('_', 1)[0]: sys.modules[n]._KERNEL is not None
        for n in list(sys.modules) if n.startswith(('fmu_plant_', 'fmu_controller_'))
        and n.endswith(('.dynamics', '.rbf'))}
print(json.dumps(used))
"""


def test_paper_run_through_the_fmus_same_results_with_and_without_kernels(built_fmus, tmp_path):
    build_dir = built_fmus["plant"].parent
    used = _run(_THROUGH_FMUS, build_dir, 2.0, tmp_path / "k.npz")
    assert used == dict.fromkeys(PACKAGES, True)
    used = _run(_THROUGH_FMUS, build_dir, 2.0, tmp_path / "p.npz", pure=True)
    assert used == dict.fromkeys(PACKAGES, False)
    assert _max_difference(tmp_path / "k.npz", tmp_path / "p.npz") <= 1e-12

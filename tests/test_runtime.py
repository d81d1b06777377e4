"""The FMU runtime and the model cores without building an FMU (fast unit tests).

docs/design.md, section 11: :class:`fmu_runtime.core.ModelCore` holds the life cycle, the
step checks and the FMU state of every model; the cores of the plant and the controller
fill in hooks. These tests drive the cores as the FMI adapters do, in this process.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_controller import interface as ctrl_itf
from fmu_controller import slave_core as ctrl_core
from fmu_plant import interface as plant_itf
from fmu_plant import slave_core as plant_core
from fmu_runtime import core
from fmu_runtime.table import VariableTable, check_bounds

CORES = {"plant": (plant_core, plant_itf), "controller": (ctrl_core, ctrl_itf)}


class Toy(core.ModelCore):
    """The smallest model: x' = u, one step adds u h."""

    model_name = "Toy"
    state_format = "Toy-state-1"

    def __init__(self, error, words=core.FMI2_WORDS):
        super().__init__(error, words)
        self.x, self.u, self.fail_init = 0.0, 1.0, False

    def _initialise(self):
        if self.fail_init:
            self._error("bad parameter")
            return False
        return True

    def _advance(self, t, h):
        if not math.isfinite(self.u):
            self._error("doStep refused: u is not finite")
            return False
        self.x += self.u * h
        return True

    def _snapshot(self):
        return {"x": self.x, "arr": np.array([[1.0, 2.0], [3.0, 1.0 / 3.0]])}

    def _state_problem(self, state):
        return None if core.is_number(state.get("x")) else "'x' must be a finite number"

    def _restore(self, state):
        self.x = state["x"]
        if state.get("explode"):
            raise ValueError("cannot restore")


@pytest.fixture
def toy():
    errors = []
    return Toy(errors.append), errors


def test_life_cycle_in_order(toy):
    m, errors = toy
    m.setup(2.0)
    m.enter_initialization_mode()
    m.exit_initialization_mode()
    assert m.initialized and m.time == 2.0
    m.do_step(2.0, 0.5)
    assert m.x == 0.5 and m.time == 2.5 and errors == []
    m.terminate()
    assert m.terminated and not m.initialized


@pytest.mark.parametrize("call", ["setup", "exit", "step"])
def test_calls_out_of_order_are_refused_and_change_nothing(toy, call):
    m, errors = toy
    if call == "setup":
        m.enter_initialization_mode()
        m.setup(5.0)
        assert m.time == 0.0 and "not allowed in the initialization phase" in errors[-1]
    elif call == "exit":
        m.exit_initialization_mode()
        assert m.phase == core.INSTANTIATED and "exitInitializationMode" in errors[-1]
    else:
        m.do_step(0.0, 1e-3)
        assert m.x == 0.0 and "not initialised" in errors[-1]
    assert errors[-1].startswith("Toy: ")


def test_failed_initialisation_refuses_steps(toy):
    m, errors = toy
    m.fail_init = True
    m.enter_initialization_mode()
    m.exit_initialization_mode()
    assert m.phase == core.FAILED and errors == ["Toy: bad parameter"]
    m.do_step(0.0, 1e-3)
    assert "invalid parameters at exitInitializationMode" in errors[-1] and m.x == 0.0


def test_a_failed_initialisation_may_be_exited_again_once_fixed(toy):
    """As the shims' state machine allows: after a failed exitInitializationMode the
    instance is still initialising; the host fixes the parameters and exits again."""
    m, errors = toy
    m.fail_init = True
    m.enter_initialization_mode()
    m.exit_initialization_mode()
    assert m.phase == core.FAILED and errors == ["Toy: bad parameter"]
    m.exit_initialization_mode()                      # still bad: fails again, reported
    assert m.phase == core.FAILED and errors == ["Toy: bad parameter"] * 2
    m.fail_init = False
    m.exit_initialization_mode()
    assert m.initialized and errors == ["Toy: bad parameter"] * 2
    m.do_step(0.0, 1e-3)
    assert m.x == 1e-3 and len(errors) == 2
    m.exit_initialization_mode()                      # once stepping: out of order again
    assert m.initialized and "exitInitializationMode is not allowed" in errors[-1]


@pytest.mark.parametrize("t, h, word", [(0.0, 0.0, "step size"), (0.0, math.nan, "step size"),
                                        (0.0, -1.0, "step size"), (0.1, 1e-3, "communication point"),
                                        (math.inf, 1e-3, "communication point")])
def test_step_checks(toy, t, h, word):
    m, errors = toy
    m.enter_initialization_mode()
    m.exit_initialization_mode()
    m.do_step(t, h)
    assert word in errors[-1] and m.x == 0.0 and m.time == 0.0


def test_a_refused_advance_keeps_the_time(toy):
    m, errors = toy
    m.enter_initialization_mode()
    m.exit_initialization_mode()
    m.u = math.nan
    m.do_step(0.0, 1e-3)
    assert m.time == 0.0 and "u is not finite" in errors[-1]


def test_after_terminate_steps_and_parameters_are_refused(toy):
    m, errors = toy
    m.enter_initialization_mode()
    m.exit_initialization_mode()
    m.terminate()
    m.do_step(0.0, 1e-3)
    assert "terminated" in errors[-1]
    assert not m.may_set_parameter("k", fixed=False) and "terminated" in errors[-1]


def test_fixed_parameters_only_before_initialisation(toy):
    m, errors = toy
    assert m.may_set_parameter("k", fixed=True)
    m.enter_initialization_mode()
    m.exit_initialization_mode()
    assert m.may_set_parameter("k", fixed=False)
    assert not m.may_set_parameter("k", fixed=True) and "fixed" in errors[-1]


def test_state_round_trip_is_exact_and_bad_states_are_refused(toy):
    m, errors = toy
    m.enter_initialization_mode()
    m.exit_initialization_mode()
    m.do_step(0.0, 0.1)
    data = core.state_to_bytes(m.get_state())
    back = core.state_from_bytes(data)
    assert back["arr"].dtype == np.float64 and (back["arr"] == m._snapshot()["arr"]).all()
    m.do_step(0.1, 0.1)
    m.set_state(back)
    assert m.x == 0.1 and m.time == 0.1 and errors == []
    for bad, why in [(b"\xff", "cannot be read"), (b"[1]", "not a Toy state"),
                     (core.state_to_bytes({**back, "format": "Other-1"}), "format"),
                     (core.state_to_bytes({**back, "phase": "dancing"}), "phase"),
                     (core.state_to_bytes({**back, "time": None}), "time"),
                     (core.state_to_bytes({**back, "x": "a"}), "'x'")]:
        m.set_state(core.state_from_bytes(bad))
        assert why in errors[-1] and "state unchanged" in errors[-1], (bad, errors[-1])
        assert m.x == 0.1
    m.set_state({**back, "x": 7.0, "explode": True})     # fails half-way: rolled back
    assert m.x == 0.1 and "cannot restore" in errors[-1]


def test_check_bounds_names_the_parameter():
    table = [{"name": "k", "type": "Real", "gt": 0.0}, {"name": "n", "type": "Integer", "ge": 1,
                                                        "le": 5},
             {"name": "on", "type": "Boolean"}]
    good = {"k": 1.0, "n": 3, "on": True}
    check_bounds(table, good.get)
    for name, value, word in [("k", 0.0, "> 0"), ("k", math.nan, "finite"), ("k", True, "finite"),
                              ("n", 0, ">= 1"), ("n", 6, "<= 5"), ("n", 2.5, "Integer"),
                              ("on", "yes", "Boolean")]:
        with pytest.raises(ValueError, match=f"parameter {name} must .*{word}"):
            check_bounds(table, {**good, name: value}.get)


@pytest.mark.parametrize("key", CORES)
def test_tables_give_one_output_order(key):
    mod, itf = CORES[key]
    table = VariableTable(itf.MODEL_NAME, itf.VARIABLES)
    assert [table.names[vr] for vr in table.outputs] == [v["name"] for v in itf.OUTPUTS]
    with pytest.raises(ValueError, match="order"):
        table.output_index(list(reversed([v["name"] for v in itf.OUTPUTS])))


def _initialised(key, **params):
    mod, itf = CORES[key]
    errors = []
    c = mod.CORE(errors.append, core.FMI2_WORDS)
    c.enter_initialization_mode()
    names = [v["name"] for v in itf.VARIABLES]
    for k, value in params.items():
        kind = itf.VARIABLES[names.index(k)].get("type", "Real")
        setter = c.set_reals if kind == "Real" else c.set_integers
        setter([names.index(k)], [value if kind == "Real" else int(value)])
    c.exit_initialization_mode()
    return c, errors, names


@pytest.mark.parametrize("key", CORES)
def test_core_state_restore_continues_bit_identically(key):
    c, errors, names = _initialised(key)
    h = 1e-3
    outputs = [names.index(v["name"]) for v in CORES[key][1].OUTPUTS]
    inputs = [names.index(v["name"]) for v in CORES[key][1].INPUTS]
    for k in range(5):
        c.set_reals(inputs, [0.01 * (k + 1)] * len(inputs))
        c.do_step(k * h, h)
    saved = core.state_from_bytes(core.state_to_bytes(c.get_state()))
    run = []
    for _ in range(2):
        for k in range(5, 10):
            c.set_reals(inputs, [0.02 * k] * len(inputs))
            c.get_reals(outputs)
            c.do_step(k * h, h)
        run.append(c.get_reals(outputs))
        c.set_state(saved)
    assert run[0] == run[1] and errors == []


@pytest.mark.parametrize("key, name, value", [("plant", "K1", -1.0), ("plant", "m0", -5.0),
                                              ("plant", "max_substep", 0.0),
                                              ("controller", "n_hidden", 0.0)])
def test_invalid_parameters_fail_initialisation_naming_them(key, name, value):
    c, errors, _ = _initialised(key, **{name: value})
    assert c.phase == core.FAILED and any(name in e for e in errors), errors
    c.do_step(0.0, 1e-3)
    assert "not initialised" in errors[-1]


@pytest.mark.parametrize("name", ["L1", "b0", "a1"])
def test_plant_parameters_whose_outputs_overflow_are_refused(name):
    c, errors, _ = _initialised("plant", **{name: 1e308})
    assert c.phase == core.FAILED
    assert "non-finite outputs" in errors[-1] and errors[-1].startswith("SpaceRobotPlant: ")


def test_plant_model_exchange_view_refuses_a_failed_instance():
    c, errors, _ = _initialised("plant", K1=-1.0)
    n = len(errors)
    assert all(math.isnan(v) for v in c.state_derivatives())
    assert len(errors) == n + 1 and "not initialised" in errors[-1]

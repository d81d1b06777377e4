"""One value-coercion module: the same text means the same thing on every path.

Covers :mod:`orchestrator.values` itself, the one routing function
(:func:`orchestrator.cosim.system.route_parameters`), and that the FMU path and
the in-process path give the same typed value for the same text.
"""
from __future__ import annotations

import pytest

from orchestrator import values
from orchestrator.analysis.inprocess import CATALOGUE, parameters_of
from orchestrator.cosim.master import Slave
from orchestrator.cosim.system import CONTROLLER, PLANT, route_parameters, variable_catalogue
from orchestrator.errors import ConfigurationError


@pytest.mark.parametrize("text", ["1", "true", "TRUE", " on ", "yes", "Yes", True, 1, 1.0])
def test_true_words(text):
    assert values.to_bool(text, "x") is True


@pytest.mark.parametrize("text", ["0", "false", "Off", "no", False, 0, 0.0])
def test_false_words(text):
    assert values.to_bool(text, "x") is False


@pytest.mark.parametrize("text", ["maybe", "", "2", 2, 0.5, None, "1.5"])
def test_unrecognised_boolean_is_an_error_naming_the_parameter(text):
    with pytest.raises(ConfigurationError, match=r"parameter controller\.enable_fast: expected "
                                                 r"a Boolean"):
        values.to_bool(text, "controller.enable_fast")


@pytest.mark.parametrize("text,expected", [("35", 35), ("35.0", 35), (35.0, 35), (7, 7)])
def test_integers(text, expected):
    got = values.to_int(text, "n")
    assert got == expected and type(got) is int


@pytest.mark.parametrize("text", ["3.5", "three", True, float("nan"), float("inf"), None])
def test_bad_integers(text):
    with pytest.raises(ConfigurationError, match="parameter n_hidden: expected an integer"):
        values.to_int(text, "n_hidden")


def test_reals():
    assert values.to_real("2.5e2", "K1") == 250.0
    assert values.to_real(3, "K1") == 3.0
    for bad in ("stiff", True, None):
        with pytest.raises(ConfigurationError, match="parameter K1: expected a real number"):
            values.to_real(bad, "K1")


@pytest.mark.parametrize("value,base,expected", [(None, 1e-3, 1), (1e-3, 1e-3, 1),
                                                 (3e-3, 1e-3, 3), (20.0, 1e-3, 20000),
                                                 (0.01, 1e-3, 10)])
def test_step_multiple(value, base, expected):
    assert values.step_multiple(value, base, "plant step") == expected


@pytest.mark.parametrize("value,base,message", [
    (1.5e-3, 1e-3, "plant step 0.0015 s must be an integer multiple of the base step"),
    (5e-4, 1e-3, "must be an integer multiple"),
    (0.0, 1e-3, "plant step must be a finite number > 0 s"),
    (float("nan"), 1e-3, "plant step must be a finite number > 0 s"),
    (float("inf"), 1e-3, "plant step must be a finite number > 0 s"),
    (1e-3, 0.0, "base step must be a finite number > 0 s"),
])
def test_bad_step_multiple(value, base, message):
    with pytest.raises(ConfigurationError, match=message):
        values.step_multiple(value, base, "plant step")


def test_routing_types_values_and_names_the_culprit():
    routed = route_parameters({"plant.K1": "250", "enable_fast": "off", "n_hidden": "12",
                               "m_payload": 2}, CATALOGUE)
    assert routed[PLANT] == {"K1": 250.0, "m_payload": 2.0}
    assert routed[CONTROLLER] == {"enable_fast": False, "n_hidden": 12}
    with pytest.raises(ConfigurationError, match="ambiguous: write plant.K1 or controller.K1"):
        route_parameters({"K1": 1.0}, CATALOGUE)
    with pytest.raises(ConfigurationError, match="unknown parameter 'bogus'"):
        route_parameters({"bogus": 1.0}, CATALOGUE)
    with pytest.raises(ConfigurationError, match="no FMU named 'robot'"):
        route_parameters({"robot.K1": 1.0}, CATALOGUE)
    with pytest.raises(ConfigurationError, match=r"plant has no parameter gamma \(no such variable\)"):
        route_parameters({"plant.gamma": 1.0}, CATALOGUE)
    with pytest.raises(ConfigurationError, match="parameter controller.enable_nn: expected a "
                                                 "Boolean"):
        route_parameters({"enable_nn": "maybe"}, CATALOGUE)


def test_fmu_catalogue_equals_the_tables(built_fmus):
    """The routing catalogue read from the built FMUs is the in-process one (same tables)."""
    slaves = [Slave(PLANT, built_fmus["plant"]), Slave(CONTROLLER, built_fmus["controller"])]
    assert variable_catalogue(slaves) == CATALOGUE


@pytest.mark.parametrize("word,expected", [("yes", True), ("on", True), ("no", False),
                                           ("0", False)])
def test_same_word_same_meaning_in_process_and_through_the_fmu(built_fmus, word, expected):
    """``enable_fast=yes`` is on in both runners (it was off in the in-process one)."""
    _, cp = parameters_of({"enable_fast": word})
    assert cp.enable_fast is expected
    s = Slave(CONTROLLER, built_fmus["controller"])
    routed = route_parameters({"enable_fast": word}, variable_catalogue([s]))
    s.parameters.update(routed[CONTROLLER])
    s.instantiate(0.0, 1.0)
    try:
        s.initialize(0.0)
        ref = s.vars["enable_fast"].valueReference
        assert bool(s.fmu.getBoolean([ref])[0]) is expected
    finally:
        s.terminate()

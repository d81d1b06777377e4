"""Each FMU's parameters are written once (docs/design.md, section 1).

The built FMUs' start values, types and units must equal the dataclass
defaults and the interface tables for every parameter (the FMI 2.0 and the FMI 3.0
builds, from ``project_fmus``), and the dataclasses must have exactly the tables'
fields. Nothing here is copied by hand: both sides are read from the code and from
the built modelDescription.
"""
from __future__ import annotations

import dataclasses

import pytest
from fmpy import read_model_description

from fmu_controller import interface as ctrl_itf
from fmu_controller import laws
from fmu_plant import dynamics as dyn
from fmu_plant import interface as plant_itf

CASES = {"plant": (plant_itf, dyn.PlantParams), "controller": (ctrl_itf, laws.ControllerParams)}


def _start(var):
    if var.type in ("Real", "Float64"):
        return float(var.start)
    if var.type in ("Integer", "Int32"):
        return int(var.start)
    if var.type == "Boolean":
        return {"true": True, "false": False}[var.start]
    raise AssertionError(f"unexpected type {var.type}")


@pytest.mark.parametrize("key", CASES)
def test_fmu_start_values_equal_dataclass_defaults(project_fmus, fmi, key):
    """Every parameter's start value (the text of the modelDescription, read as its type:
    "true"/"false" for a Boolean) is the dataclass default, of the same Python type; its
    type (in the version's names), description and unit are the table's."""
    itf, params_type = CASES[key]
    md = read_model_description(str(project_fmus[key]))
    declared = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    defaults = params_type()
    table = {v["name"]: v for v in itf.PARAMETERS}
    assert set(declared) == set(table)
    for name, var in declared.items():
        got = _start(var)
        assert got == getattr(defaults, name), name
        assert type(got) is type(getattr(defaults, name)), name
        assert var.type == fmi.type_name(table[name]["type"]), name
        assert var.description == table[name]["description"], name
        assert var.unit == table[name]["unit"], name       # None for Integer and Boolean


@pytest.mark.parametrize("key", CASES)
def test_dataclass_fields_are_the_table(key):
    itf, params_type = CASES[key]
    names = [f.name for f in dataclasses.fields(params_type)]
    table = [v["name"] for v in itf.PARAMETERS]
    extra = {"controller": ["x_lo", "x_hi"], "plant": []}[key]   # not FMU parameters
    assert names == table + extra
    params_type().validate()                   # the defaults satisfy the table's bounds


@pytest.mark.parametrize("key", CASES)
def test_bounds_in_the_table_are_enforced(key):
    itf, params_type = CASES[key]
    checked = 0
    for var in itf.PARAMETERS:
        # a value just outside each bound: on a "gt" bound itself, 1 below "ge", 1 above "le"
        outside = [var[k] + d for k, d in (("gt", 0), ("ge", -1), ("le", 1)) if k in var]
        for bad in outside:
            bad = int(bad) if var["type"] == "Integer" else float(bad)
            with pytest.raises(ValueError, match=f"parameter {var['name']} must be"):
                params_type(**{var["name"]: bad}).validate()
            checked += 1
    assert checked >= {"plant": 19, "controller": 20}[key]

"""A model's interface table read once: value-reference dispatch and parameter bounds.

docs/design.md, sections 4 and 11. An interface table (``<model>/interface.py``, pure data) is a
list of dicts with ``name``, ``causality`` ("input" | "output" | "parameter"), ``type``
("Real" | "Integer" | "Boolean"), ``variability``, ``start`` and, for parameters, optional
bounds ``gt`` / ``ge`` / ``le``. The value reference of a variable is its position in the list,
in both FMI versions (an adapter's own variables, such as FMI 3.0's ``time``, come after).
"""
from __future__ import annotations

import math


class VariableTable:
    """The dispatch maps of one interface table (read-only, shared by every instance).

    Attributes: ``names`` (list, by value reference), ``vr`` (name -> value reference),
    ``causality`` and ``type`` (lists, by value reference), ``inputs`` / ``outputs`` /
    ``parameters`` (value references in table order), ``fixed`` (frozenset of the value
    references of fixed parameters), ``all`` (frozenset of every value reference).
    """

    def __init__(self, model_name, variables):
        self.model_name = model_name
        self.names = [v["name"] for v in variables]
        self.vr = {n: i for i, n in enumerate(self.names)}
        self.causality = [v["causality"] for v in variables]
        self.type = [v.get("type", "Real") for v in variables]
        self.inputs = [i for i, c in enumerate(self.causality) if c == "input"]
        self.outputs = [i for i, c in enumerate(self.causality) if c == "output"]
        self.parameters = [i for i, c in enumerate(self.causality) if c == "parameter"]
        self.fixed = frozenset(i for i, v in enumerate(variables)
                               if v["causality"] == "parameter" and v.get("variability") == "fixed")
        self.all = frozenset(range(len(self.names)))

    def output_index(self, output_names):
        """vr -> position in ``output_names`` (a model's output order), checked against the
        table: the same names, the table's order (one definition of the output order)."""
        table = [self.names[vr] for vr in self.outputs]
        if list(output_names) != table:
            raise ValueError(f"{self.model_name}: the model's outputs {list(output_names)} are "
                             f"not the table's outputs in the table's order {table}")
        return {vr: i for i, vr in enumerate(self.outputs)}

    def unknown(self, call, vrs, type_word, kind="Real"):
        """The message of ``call`` given value references that are not ``kind`` variables
        (``type_word``: the FMI name of that type in the caller's version)."""
        known = [vr for vr, t in enumerate(self.type) if t == kind]
        bad = [vr for vr in vrs if vr not in known]
        span = (f"{known[0]}..{known[-1]}" if known and known == list(range(known[0], known[-1] + 1))
                else str(known))
        return (f"{call}: unknown value reference(s) {bad} (the {type_word} variables are "
                f"{span}); call ignored")


def check_bounds(variables, get):
    """Raise ValueError naming the first parameter of ``variables`` (a model's PARAMETERS)
    whose value ``get(name)`` is not of its type, not finite, or outside its bounds
    ``gt`` (>), ``ge`` (>=), ``le`` (<=). The one bound validation of every model."""
    for var in variables:
        name, kind = var["name"], var.get("type", "Real")
        v = get(name)
        if kind == "Boolean":
            if not (isinstance(v, (bool, int)) or type(v).__name__ == "bool_"):
                raise ValueError(f"parameter {name} must be a Boolean, got {v!r}")
            continue
        if kind == "Integer":
            if isinstance(v, bool) or not (isinstance(v, int) or _is_numpy_integer(v)):
                raise ValueError(f"parameter {name} must be an Integer, got {v!r}")
        elif (isinstance(v, bool) or not isinstance(v, (int, float)) and not _is_numpy_number(v)
              or not math.isfinite(v)):
            raise ValueError(f"parameter {name} must be a finite number, got {v!r}")
        if "gt" in var and not v > var["gt"]:
            raise ValueError(f"parameter {name} must be > {var['gt']:g}, got {v!r}")
        if "ge" in var and not v >= var["ge"]:
            raise ValueError(f"parameter {name} must be >= {var['ge']:g}, got {v!r}")
        if "le" in var and not v <= var["le"]:
            raise ValueError(f"parameter {name} must be <= {var['le']:g}, got {v!r}")


def _is_numpy_integer(v):
    return type(v).__module__ == "numpy" and "int" in type(v).__name__


def _is_numpy_number(v):
    return type(v).__module__ == "numpy" and ("float" in type(v).__name__
                                              or "int" in type(v).__name__)

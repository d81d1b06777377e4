"""The interface table of an FMU package (``<pkg>/interface.py``): its checks, the unit
grammar and how start values are written (step 1 of build_fmus.py)."""
from __future__ import annotations

import math
import re
from types import ModuleType

from .common import BuildError

#: Exponent attributes of the FMI 2.0 ``BaseUnit`` element, in schema order.
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

#: Unit symbols known to :func:`parse_unit`, as exponents of ``BASE_UNITS``
#: (coherent SI units only: ``factor`` is always 1, no prefixes).
UNIT_SYMBOLS = {
    "kg": {"kg": 1},
    "m": {"m": 1},
    "s": {"s": 1},
    "A": {"A": 1},
    "K": {"K": 1},
    "mol": {"mol": 1},
    "cd": {"cd": 1},
    "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "Hz": {"s": -1},
}

_CAUSALITIES = ("input", "output", "parameter")
_TYPES = ("Real", "Integer", "Boolean")
_UNIT_FACTOR = re.compile(r"([A-Za-z]+)(-?[0-9]+)?")


def parse_unit(unit: str) -> dict[str, int]:
    """Return the SI base-unit exponents of a unit string (zero ones omitted).

    Grammar: ``"1"`` (dimensionless), or ``numerator[/denominator]`` where each
    side is ``"1"`` or factors joined by ``"."``, a factor being a symbol of
    :data:`UNIT_SYMBOLS` with an optional integer exponent: ``"N.m.s/rad"``,
    ``"kg.m2/s"``, ``"rad/s2"``, ``"1/s"``. Raises :class:`BuildError` naming
    the unit if it does not follow the grammar or uses an unknown symbol.
    """
    exponents = dict.fromkeys(BASE_UNITS, 0)
    parts = unit.split("/") if isinstance(unit, str) else []
    if not 1 <= len(parts) <= 2:
        raise BuildError(f"malformed unit {unit!r} (use e.g. 'N.m.s/rad', '1/s' or '1')")
    for sign, part in zip((1, -1), parts):
        if part == "1":
            continue
        for factor in part.split("."):
            match = _UNIT_FACTOR.fullmatch(factor)
            if match is None or match.group(1) not in UNIT_SYMBOLS:
                raise BuildError(
                    f"unknown unit {unit!r}: cannot read {factor!r}; known symbols: "
                    f"{', '.join(UNIT_SYMBOLS)} (with integer exponents, '.' and one '/')")
            power = int(match.group(2) or 1)
            for base, exponent in UNIT_SYMBOLS[match.group(1)].items():
                exponents[base] += sign * power * exponent
    return {base: e for base, e in exponents.items() if e != 0}


def time_derivative_unit(unit: str) -> str:
    """The unit of the time derivative of a quantity of ``unit``: "rad" -> "rad/s",
    "rad/s" -> "rad/s2", "kg.m2/s" -> "kg.m2/s2" (the grammar of :func:`parse_unit`)."""
    num, _, den = unit.partition("/")
    if not den or den == "1":
        return f"{num}/s"
    factors = den.split(".")
    for i, factor in enumerate(factors):
        match = _UNIT_FACTOR.fullmatch(factor)
        if match is not None and match.group(1) == "s":
            factors[i] = f"s{int(match.group(2) or 1) + 1}"
            return f"{num}/{'.'.join(factors)}"
    return f"{num}/{den}.s"


def check_table(interface: ModuleType, pkg: str) -> None:
    """Fail with a message naming the culprit if the interface table is unusable."""
    for attr in ("MODEL_NAME", "MODEL_DESCRIPTION", "VARIABLES"):
        if not getattr(interface, attr, None):
            raise BuildError(f"{pkg}/interface.py: {attr} is missing or empty")
    names = [var.get("name") for var in interface.VARIABLES]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise BuildError(f"{pkg}/interface.py: duplicate variable names {duplicates}")
    inputs = {var["name"] for var in interface.VARIABLES if var.get("causality") == "input"}

    for var in interface.VARIABLES:
        where = f"{pkg}/interface.py: variable {var.get('name')!r}"
        causality, vtype = var.get("causality"), var.get("type")
        variability = var.get("variability")
        if causality not in _CAUSALITIES:
            raise BuildError(f"{where}: causality must be one of {_CAUSALITIES}")
        if vtype not in _TYPES:
            raise BuildError(f"{where}: type must be one of {_TYPES}")
        if not isinstance(var.get("description"), str) or not var["description"].strip():
            raise BuildError(f"{where} has no description")
        if causality == "parameter":
            allowed = ("fixed", "tunable")
        else:
            allowed = ("continuous", "discrete") if vtype == "Real" else ("discrete",)
        if variability not in allowed:
            raise BuildError(f"{where}: variability {variability!r} not allowed for a "
                             f"{vtype} {causality} (use one of {allowed})")
        if causality != "output":
            start = var.get("start")
            if start is None or (vtype == "Real" and not math.isfinite(start)):
                raise BuildError(f"{where}: an {causality} needs a finite start value")
        else:
            depends_on = var.get("depends_on")
            if not isinstance(depends_on, (tuple, list)) or not set(depends_on) <= inputs:
                raise BuildError(f"{where}: depends_on must be a tuple of input names, "
                                 f"not {depends_on!r}")
        if vtype == "Real":
            if "unit" not in var:
                raise BuildError(f"{where} has no unit")
            try:
                parse_unit(var["unit"])
            except BuildError as exc:
                raise BuildError(f"{where}: {exc}") from None


def format_start(var: dict) -> str:
    if var["type"] == "Real":
        return repr(float(var["start"]))
    if var["type"] == "Boolean":
        return "true" if var["start"] else "false"
    return str(int(var["start"]))


def same_start(slave_value: str | None, var: dict) -> bool:
    if slave_value is None:
        return False
    if var["type"] == "Real":
        return math.isclose(float(slave_value), float(var["start"]), rel_tol=1e-12)
    if var["type"] == "Boolean":
        return slave_value == format_start(var)
    return int(slave_value) == int(var["start"])

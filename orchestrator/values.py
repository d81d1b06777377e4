"""One place that turns user-given values into FMI-typed values (docs/design.md, section 6).

Every path that takes a value from a person or a file -- ``--set NAME=VALUE``,
a sweep design, an SSP parameter set, the in-process runner -- coerces it
here, so the same text means the same thing everywhere, and a value that is
not understood is an error naming the parameter.

* Boolean: ``True``/``False``; the integers/floats 1 and 0; the strings
  ``1 true on yes`` and ``0 false off no`` (any case, surrounding blanks ignored).
* Integer: an int, a float with an integral value, or a string of either.
* Real: an int or float (not a Boolean), or a string that ``float()`` reads.
  Finiteness and bounds are the FMU's to judge (it names its own limits).

:func:`finite_time` checks a time in seconds (stop time, steps, intervals, limits);
:func:`step_multiple` is the one check that a step is an integer multiple of a
base step.
"""
from __future__ import annotations

import math
import numbers

from orchestrator.errors import ConfigurationError

TRUE_WORDS = ("1", "true", "on", "yes")
FALSE_WORDS = ("0", "false", "off", "no")
FMI_TYPES = ("Real", "Integer", "Boolean", "String")


def to_bool(value, name: str) -> bool:
    """``value`` as a Boolean, or ConfigurationError naming ``name``."""
    if isinstance(value, bool):
        return value
    if isinstance(value, numbers.Real) and value in (0, 1):
        return bool(value)
    if isinstance(value, str):
        word = value.strip().lower()
        if word in TRUE_WORDS:
            return True
        if word in FALSE_WORDS:
            return False
    raise ConfigurationError(f"parameter {name}: expected a Boolean (true/false, on/off, "
                             f"yes/no or 1/0), got {value!r}")


def to_int(value, name: str) -> int:
    """``value`` as an Integer (an integral number or its text), or ConfigurationError."""
    if not isinstance(value, bool):
        try:
            f = float(value.strip() if isinstance(value, str) else value)
        except (TypeError, ValueError):
            f = math.nan
        if math.isfinite(f) and f == int(f):
            return int(f)
    raise ConfigurationError(f"parameter {name}: expected an integer, got {value!r}")


def to_real(value, name: str) -> float:
    """``value`` as a Real (a number or its text; not a Boolean), or ConfigurationError."""
    if not isinstance(value, bool):
        try:
            return float(value.strip() if isinstance(value, str) else value)
        except (TypeError, ValueError):
            pass
    raise ConfigurationError(f"parameter {name}: expected a real number, got {value!r}")


def coerce(value, fmi_type: str, name: str):
    """``value`` converted to the Python type of the FMI type ``fmi_type``."""
    if fmi_type == "Real":
        return to_real(value, name)
    if fmi_type == "Integer":
        return to_int(value, name)
    if fmi_type == "Boolean":
        return to_bool(value, name)
    if fmi_type == "String":
        return str(value)
    raise ConfigurationError(f"parameter {name}: unsupported FMI type {fmi_type!r} "
                             f"(one of {', '.join(FMI_TYPES)})")


def parse_text(text: str):
    """A value written on the command line or in a design file, before its type is known.

    Numbers become floats; anything else stays text, to be coerced by
    :func:`coerce` once the parameter's FMI type is known.
    """
    text = text.strip()
    try:
        return float(text)
    except ValueError:
        return text


def step_multiple(value: float | None, base: float, what: str) -> int:
    """``value / base`` as an integer >= 1, or ConfigurationError naming ``what``.

    ``what`` names the quantity ("plant step", "output interval", "stop time").
    ``None`` means "the base step" (1). A ratio within 1e-9 (relative) of an
    integer counts as that integer (0.003 / 0.001 is not exact in binary).
    """
    if value is None:
        return 1
    if not (isinstance(base, numbers.Real) and math.isfinite(base) and base > 0):
        raise ConfigurationError(f"base step must be a finite number > 0 s, got {base!r}")
    if isinstance(value, bool) or not (isinstance(value, numbers.Real) and math.isfinite(value)
                                       and value > 0):
        raise ConfigurationError(f"{what} must be a finite number > 0 s, got {value!r}")
    m = value / base
    if round(m) < 1 or abs(round(m) - m) > 1e-9 * max(1.0, m):
        raise ConfigurationError(f"{what} {value} s must be an integer multiple of the "
                                 f"base step {base} s")
    return int(round(m))


def finite_time(value, what: str, *, positive: bool = True, minimum: float | None = 0.0):
    """A finite time in seconds: > 0 (``positive``) or >= ``minimum`` (None: any finite)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{what} must be a number of seconds, got {value!r}") from None
    if not math.isfinite(x):
        raise ConfigurationError(f"{what} must be finite, got {value!r}")
    if positive and minimum is not None and not x > 0:
        raise ConfigurationError(f"{what} must be > 0 s, got {value!r}")
    if not positive and minimum is not None and x < minimum:
        raise ConfigurationError(f"{what} must be >= {minimum:g} s, got {value!r}")
    return x

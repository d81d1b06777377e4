"""Parameter-study designs: grid axes, random (Monte Carlo / Latin hypercube) draws, case ids.

A design has

* ``grid``: axes ``NAME -> [values]``; the cases are their full factorial product
  (the first axis varies slowest);
* ``random``: distributions ``NAME -> uniform | loguniform | normal | choice``, drawn
  ``samples`` times with ``numpy.random.default_rng(seed)`` (``method="mc"``) or as a
  Latin hypercube (``method="lhs"``). With grid axes as well, every grid point gets the
  same ``samples`` draws (common random numbers: gains are compared on the same payloads);
* ``fixed``: parameters held for every case;
* a grid or random name may tie parameters: 'plant.K1,plant.K2' gives both joints the
  same stiffness in each case (one column each in the table);
* ``settings``: the simulation settings of every case (stop time, steps, algorithm, ...).

Parameter names are 'plant.NAME', 'controller.NAME' or a NAME that is a parameter of one
FMU only (:func:`orchestrator.cosim.system.resolve_parameter`); :func:`resolve` turns them into
'fmu.NAME' and checks each value against the FMU variable's type.

The case id is a stable hash of what decides the simulation: the case's parameter values
(fixed and varied, resolved names) and the settings. The design's seed or sample count do
not enter it, so the same simulation reached by a larger design (more samples with the
same seed: the first draws are the same) is not run again on resume.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import asdict, dataclass, field

from orchestrator import values
from orchestrator.cosim.system import RunSettings
from orchestrator.errors import ConfigurationError

CASE_ID_VERSION = 1
METHODS = ("mc", "lhs")
# the most cases a design may have unless raised (--max-cases, max_cases in [sweep]): each
# case is a Python object of about 1 kB while the sweep runs, and 100,000 cases of the
# default 20 s take about a week of one core. A grid axis may not have more points either:
# the check comes before any value or case is made (a --dry-run of 10^8 points fails at once)
DEFAULT_MAX_CASES = 100_000
# metric columns plotted when the sweep is given none
DEFAULT_PLOTS = ("joints.1.rms_e", "joints.2.rms_e")
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice")


@dataclass
class Settings(RunSettings):
    """The run settings shared by every case (:class:`orchestrator.cosim.system.RunSettings`)
    and the start of the metrics window ``t_from`` [s] (None: ``metrics.T_FROM``)."""

    t_from: float | None = None

    def check(self):
        for name in ("stop_time", "base_step", "output_interval"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigurationError(f"sweep setting {name} must be a number > 0, got {v!r}")
        if self.algorithm not in ("gauss-seidel", "jacobi"):
            raise ConfigurationError(f"algorithm must be gauss-seidel or jacobi, got "
                                     f"{self.algorithm!r}")
        return self


def split_names(name: str) -> list[str]:
    """'plant.K1,plant.K2' -> both names: tied parameters take the same value in a case."""
    return [n.strip() for n in name.split(",") if n.strip()]


@dataclass
class Axis:
    """A grid axis: explicit values. ``name`` may tie several parameters: 'plant.K1,plant.K2'."""

    name: str
    values: list

    @property
    def names(self) -> list[str]:
        return split_names(self.name)


@dataclass
class Dist:
    """A random parameter: ``kind`` in DISTRIBUTIONS with ``args``.

    uniform (lo, hi); loguniform (lo, hi), lo > 0; normal (mean, std); choice (v1, v2, ...).
    ``name`` may tie several parameters ('plant.K1,plant.K2'): one draw sets them all.
    """

    name: str
    kind: str
    args: tuple

    @property
    def names(self) -> list[str]:
        return split_names(self.name)

    def __post_init__(self):
        self.args = tuple(self.args)
        k, a = self.kind, self.args
        if k not in DISTRIBUTIONS:
            raise ConfigurationError(f"random parameter {self.name}: unknown distribution {k!r} "
                                     f"(use {', '.join(DISTRIBUTIONS)})")
        if k == "choice":
            if not a:
                raise ConfigurationError(f"random parameter {self.name}: choice needs values")
            return
        if len(a) != 2:
            raise ConfigurationError(f"random parameter {self.name}: {k} takes 2 numbers, "
                                     f"got {list(a)}")
        try:
            a = self.args = (float(a[0]), float(a[1]))
        except (TypeError, ValueError):
            raise ConfigurationError(f"random parameter {self.name}: {k} takes 2 numbers, "
                                     f"got {list(self.args)}") from None
        if not all(math.isfinite(x) for x in a):
            raise ConfigurationError(f"random parameter {self.name}: non-finite bound {list(a)}")
        if k in ("uniform", "loguniform") and not a[0] < a[1]:
            raise ConfigurationError(f"random parameter {self.name}: {k} needs lo < hi, got "
                                     f"{list(a)}")
        if k == "loguniform" and a[0] <= 0:
            raise ConfigurationError(f"random parameter {self.name}: loguniform needs lo > 0")
        if k == "normal" and not a[1] > 0:
            raise ConfigurationError(f"random parameter {self.name}: normal needs std > 0")

    @property
    def continuous(self) -> bool:
        return self.kind != "choice"

    def ppf(self, u: float):
        """The value at probability u in [0, 1) (inverse CDF); MC and LHS both use it."""
        k, a = self.kind, self.args
        if k == "uniform":
            return a[0] + (a[1] - a[0]) * u
        if k == "loguniform":
            return math.exp(math.log(a[0]) + (math.log(a[1]) - math.log(a[0])) * u)
        if k == "normal":
            u = min(max(u, 1e-12), 1.0 - 1e-12)
            import statistics  # with its random, decimal, fractions: only here

            return statistics.NormalDist(a[0], a[1]).inv_cdf(u)
        return a[min(int(u * len(a)), len(a) - 1)]


@dataclass
class Design:
    grid: list = field(default_factory=list)        # [Axis]
    random: list = field(default_factory=list)      # [Dist]
    samples: int = 0
    seed: int = 0
    method: str = "mc"
    fixed: dict = field(default_factory=dict)
    settings: Settings = field(default_factory=Settings)
    types: dict = field(default_factory=dict)       # resolved name -> FMI type (by resolve)
    max_cases: int = DEFAULT_MAX_CASES              # the cap of size() (not part of a case)

    def size(self) -> int:
        """Design points (before duplicates are dropped): the grid's product times the
        samples, computed without making them."""
        n = math.prod(len(ax.values) for ax in self.grid)
        k = self.samples
        ok = isinstance(k, int) and not isinstance(k, bool) and k > 0   # else check() says
        return n * (k if self.random and ok else 1)

    def check_size(self):
        """ConfigurationError when the design has more points than ``max_cases``."""
        check_max_cases(self.max_cases)
        n = self.size()
        if n > self.max_cases:
            dims = " x ".join([f"{len(ax.values)} ({ax.name})" for ax in self.grid] +
                              ([f"{self.samples:,} samples"] if self.random else []))
            raise ConfigurationError(
                f"the design has {n:,} cases ({dims}), more than the limit of "
                f"{self.max_cases:,}: use fewer points, or raise the limit with --max-cases "
                f"(max_cases in [sweep])")
        return self

    def check(self):
        self.settings.check()
        self.check_size()
        if self.method not in METHODS:
            raise ConfigurationError(f"method must be one of {METHODS}, got {self.method!r}")
        if not isinstance(self.samples, int) or self.samples < 0:
            raise ConfigurationError(f"samples must be an integer >= 0, got {self.samples!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigurationError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.random and self.samples < 1:
            raise ConfigurationError("random parameters need a number of samples "
                                     "(--samples N or samples = N in [sweep])")
        if self.samples and not self.random:
            raise ConfigurationError("samples given but no random parameters (--random NAME=...)")
        for ax in self.grid:
            if not ax.values:
                raise ConfigurationError(f"grid axis {ax.name} has no values")
        names = self.varied
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigurationError(f"parameter(s) given twice in the design: {', '.join(dup)}")
        both = sorted(set(names) & set(self.fixed))
        if both:
            raise ConfigurationError(f"parameter(s) both varied and fixed: {', '.join(both)}")
        return self

    @property
    def varied(self) -> list[str]:
        """Every varied parameter name (tied names one by one)."""
        return [n for ax in self.grid for n in ax.names] + \
            [n for d in self.random for n in d.names]

    def to_dict(self) -> dict:
        return dict(grid={ax.name: list(ax.values) for ax in self.grid},
                    random={d.name: {d.kind: list(d.args)} for d in self.random},
                    samples=self.samples, seed=self.seed, method=self.method,
                    fixed=dict(self.fixed), settings=asdict(self.settings))


def check_max_cases(n) -> int:
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigurationError(f"max_cases must be an integer >= 1, got {n!r}")
    return n


@dataclass
class Case:
    index: int
    case_id: str
    parameters: dict      # resolved 'fmu.NAME' -> canonical value (fixed + varied)


# ---------------------------------------------------------------- values and text specs
def grid_values(name: str, spec, max_points: int = DEFAULT_MAX_CASES) -> list:
    """Values of a grid axis from a list, a {start, stop, num[, log]} table or a text spec.

    Text: 'v1,v2,...' (a list), 'lo:hi:n' (n points, linear), 'lo:hi:n:log' (geometric),
    or one value. More than ``max_points`` points is a ConfigurationError, raised before
    any value is made.
    """
    vals = _grid_values(name, spec, max_points)
    if len(vals) > max_points:
        raise ConfigurationError(f"grid axis {name}: {len(vals):,} points, more than the "
                                 f"limit of {max_points:,} cases (--max-cases)")
    return vals


def _grid_values(name, spec, max_points):
    if isinstance(spec, dict):
        unknown = set(spec) - {"start", "stop", "num", "log", "values"}
        if unknown:
            raise ConfigurationError(f"grid axis {name}: unknown key(s) {sorted(unknown)} "
                                     f"(use values = [...] or start, stop, num, log)")
        if "values" in spec:
            return _grid_values(name, spec["values"], max_points)
        try:
            return _spaced(name, float(spec["start"]), float(spec["stop"]), spec["num"],
                           bool(spec.get("log", False)), max_points)
        except KeyError as exc:
            raise ConfigurationError(f"grid axis {name}: missing {exc.args[0]} "
                                     f"(need start, stop, num)") from None
    if isinstance(spec, (list, tuple)):
        return list(spec)
    if isinstance(spec, str):
        s = spec.strip()
        if not s:
            raise ConfigurationError(f"grid axis {name}: empty specification")
        if "," in s:
            return [values.parse_text(p) for p in s.split(",") if p.strip()]
        if ":" in s:
            parts = [p.strip() for p in s.split(":")]
            log = parts[-1].lower() == "log"
            if log:
                parts = parts[:-1]
            if len(parts) != 3:
                raise ConfigurationError(f"grid axis {name}: expected lo:hi:n or lo:hi:n:log, "
                                         f"got {spec!r}")
            try:
                lo, hi, num = float(parts[0]), float(parts[1]), float(parts[2])
            except ValueError:
                raise ConfigurationError(f"grid axis {name}: expected numbers in {spec!r}") \
                    from None
            return _spaced(name, lo, hi, num, log, max_points)
        return [values.parse_text(s)]
    return [spec]


def _spaced(name, lo, hi, num, log, max_points=DEFAULT_MAX_CASES):
    try:
        whole = not isinstance(num, bool) and math.isfinite(float(num)) and \
            float(num) == int(float(num)) and int(float(num)) >= 1
    except (TypeError, ValueError):
        whole = False
    if not whole:
        raise ConfigurationError(f"grid axis {name}: the number of points must be an integer "
                                 f">= 1, got {num!r}")
    num = int(float(num))
    if num > max_points:
        raise ConfigurationError(f"grid axis {name}: {num:,} points, more than the limit of "
                                 f"{max_points:,} cases: use fewer points, or raise the "
                                 f"limit with --max-cases (max_cases in [sweep])")
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ConfigurationError(f"grid axis {name}: non-finite bound")
    import numpy as np  # here, not at module level: the command line's parser needs none

    if log:
        if lo <= 0 or hi <= 0:
            raise ConfigurationError(f"grid axis {name}: a log-spaced axis needs bounds > 0")
        vals = np.geomspace(lo, hi, num)
    else:
        vals = np.linspace(lo, hi, num)
    return [float(v) for v in vals]


def random_dist(name: str, spec) -> Dist:
    """A Dist from a TOML value or a text spec.

    TOML: {uniform = [lo, hi]}, {loguniform = [lo, hi]}, {normal = [mean, std]},
    {choice = [...]}, or [lo, hi] (uniform).
    Text: 'lo:hi' (uniform), 'lo:hi:log' (loguniform), 'uniform:lo:hi', 'loguniform:lo:hi',
    'normal:mean:std', 'v1,v2,...' or 'choice:v1,v2,...' (each equally likely).
    """
    if isinstance(spec, dict):
        if len(spec) != 1:
            raise ConfigurationError(f"random parameter {name}: give one distribution, e.g. "
                                     f"{{uniform = [0, 20]}}, got {spec!r}")
        (kind, args), = spec.items()
        if not isinstance(args, (list, tuple)):
            args = [args]
        return Dist(name, kind, tuple(args))
    if isinstance(spec, (list, tuple)):
        return Dist(name, "uniform", tuple(spec))
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigurationError(f"random parameter {name}: cannot read {spec!r}")
    s = spec.strip()
    head, _, rest = s.partition(":")
    if head.lower() == "choice":
        return Dist(name, "choice", tuple(values.parse_text(p) for p in rest.split(",") if p.strip()))
    if "," in s:
        return Dist(name, "choice", tuple(values.parse_text(p) for p in s.split(",") if p.strip()))
    parts = [p.strip() for p in s.split(":")]
    if parts[0].lower() in DISTRIBUTIONS:
        kind, nums = parts[0].lower(), parts[1:]
    elif parts[-1].lower() == "log":
        kind, nums = "loguniform", parts[:-1]
    else:
        kind, nums = "uniform", parts
    if len(nums) != 2:
        raise ConfigurationError(f"random parameter {name}: expected lo:hi, lo:hi:log, "
                                 f"normal:mean:std or v1,v2,..., got {spec!r}")
    try:
        args = tuple(float(x) for x in nums)
    except ValueError:
        raise ConfigurationError(f"random parameter {name}: expected numbers in {spec!r}") \
            from None
    return Dist(name, kind, args)


# ---------------------------------------------------------------- TOML
_SWEEP_KEYS = {"samples", "seed", "method", "stop_time", "step", "base_step", "plant_step",
               "controller_step", "algorithm", "output_interval", "t_from"}
RUN_KEYS = {"out", "workers", "scheduler", "plot", "plot_axes", "parquet", "build_dir",
            "max_cases"}


def design_from_toml(data: dict, max_cases: int | None = None) -> tuple[Design, dict]:
    """(Design, run options) from a parsed TOML document.

    Tables: [sweep] (design and simulation settings, and run options out, workers,
    scheduler, plot, plot_axes, parquet, build_dir), [fixed], [grid], [random].
    """
    unknown = set(data) - {"sweep", "fixed", "grid", "random"}
    if unknown:
        raise ConfigurationError(f"sweep file: unknown table(s) {sorted(unknown)}; use [sweep], "
                                 f"[fixed], [grid], [random]")
    sw = dict(data.get("sweep", {}))
    bad = set(sw) - _SWEEP_KEYS - RUN_KEYS
    if bad:
        raise ConfigurationError(f"sweep file: unknown key(s) in [sweep]: {sorted(bad)}; known: "
                                 f"{sorted(_SWEEP_KEYS | RUN_KEYS)}")
    run = {k: sw.pop(k) for k in list(sw) if k in RUN_KEYS}
    if max_cases is None:
        max_cases = check_max_cases(run.get("max_cases", DEFAULT_MAX_CASES))
    for table in ("grid", "random", "fixed"):
        if not isinstance(data.get(table, {}), dict):
            raise ConfigurationError(f"sweep file: [{table}] must be a table of NAME = ...")
    st = Settings()
    if "step" in sw and "base_step" in sw:
        raise ConfigurationError("sweep file: give step or base_step, not both")
    for key, attr in (("stop_time", "stop_time"), ("step", "base_step"),
                      ("base_step", "base_step"), ("plant_step", "plant_step"),
                      ("controller_step", "controller_step"), ("algorithm", "algorithm"),
                      ("output_interval", "output_interval"), ("t_from", "t_from")):
        if key in sw:
            setattr(st, attr, sw[key])
    d = Design(grid=[Axis(n, grid_values(n, v, max_cases))
                     for n, v in data.get("grid", {}).items()],
               random=[random_dist(n, v) for n, v in data.get("random", {}).items()],
               samples=sw.get("samples", 0), seed=sw.get("seed", 0),
               method=sw.get("method", "mc"), fixed=dict(data.get("fixed", {})), settings=st,
               max_cases=max_cases)
    return d, run


# ---------------------------------------------------------------- resolution against FMUs
def resolve(design: Design, slaves) -> Design:
    """The design with 'fmu.NAME' names and values checked against the FMUs' variables."""
    from orchestrator.cosim.system import resolve_parameter, variable_catalogue

    catalogue = variable_catalogue(slaves)

    def name_of(n):
        fmu, var = resolve_parameter(n, catalogue)
        return f"{fmu}.{var}", catalogue[fmu][var][1]

    types = {}

    def full(n):
        """Resolved name(s) of a possibly tied name: 'a,b' -> 'fmu.a,fmu.b' (one FMI type)."""
        rs = []
        for part in split_names(n):
            r, t = name_of(part)
            types[r] = t
            rs.append(r)
        if not rs:
            raise ConfigurationError(f"empty parameter name {n!r}")
        kinds = {types[r] for r in rs}
        if len(kinds) > 1:
            raise ConfigurationError(f"tied parameters {', '.join(rs)} have different types "
                                     f"({', '.join(sorted(kinds))})")
        return ",".join(rs)

    def first(r):
        return r.split(",")[0]

    design.check_size()             # before anything is made of an oversized design
    out = Design(samples=design.samples, seed=design.seed, method=design.method,
                 settings=design.settings, types=types, max_cases=design.max_cases)
    for ax in design.grid:
        r = full(ax.name)
        out.grid.append(Axis(r, [canonical(r, x, types[first(r)]) for x in ax.values]))
    for d in design.random:
        r = full(d.name)
        if d.continuous and types[first(r)] == "Boolean":
            raise ConfigurationError(f"random parameter {r} is Boolean: give its values "
                                     f"(e.g. {d.name}=true,false) instead of a {d.kind} "
                                     f"distribution")
        args = d.args if d.continuous else tuple(canonical(r, x, types[first(r)])
                                                 for x in d.args)
        out.random.append(Dist(r, d.kind, args))
    for n, v in design.fixed.items():
        r = full(n)
        if "," in r:
            raise ConfigurationError(f"fixed parameter {n}: give each parameter its own value")
        if r in out.fixed:
            raise ConfigurationError(f"fixed parameter {r} given twice")
        out.fixed[r] = canonical(r, v, types[r])
    return out.check()


def canonical(name: str, value, vtype: str, draw: bool = False):
    """The value as the FMU variable's type: float (Real), int (Integer), bool (Boolean),
    read by :func:`orchestrator.values.coerce` (the same words mean the same everywhere).

    ``draw``: the value comes from a continuous distribution; an Integer is rounded.
    """
    vtype = "Integer" if vtype == "Enumeration" else vtype
    if vtype == "Integer" and draw:
        value = round(values.to_real(value, name))
    x = values.coerce(value, vtype, name)
    if vtype == "Real" and not math.isfinite(x):
        raise ConfigurationError(f"parameter {name}: non-finite value {value!r}")
    return x


# ---------------------------------------------------------------- cases
def draws(design: Design) -> list[tuple]:
    """The ``samples`` random draws, one tuple (in ``design.random`` order) each."""
    if not design.random:
        return [()]
    import numpy as np

    n, k = design.samples, len(design.random)
    rng = np.random.default_rng(design.seed)
    if design.method == "mc":
        u = rng.random((n, k))     # row-major: the first rows do not depend on n
    else:                          # Latin hypercube: one draw per stratum, per column
        u = np.empty((n, k))
        for j in range(k):
            u[:, j] = (rng.permutation(n) + rng.random(n)) / n
    types = design.types
    out = []
    for row in u:
        vals = []
        for d, x in zip(design.random, row):
            v = d.ppf(float(x))
            vals.append(canonical(d.name, v, types.get(d.names[0], "Real"), draw=True)
                        if d.continuous else v)
        out.append(tuple(vals))
    return out


def case_id(parameters: dict, settings: Settings) -> str:
    blob = json.dumps({"v": CASE_ID_VERSION, "parameters": parameters,
                       "settings": asdict(settings)}, sort_keys=True, allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cases(design: Design) -> tuple[list[Case], int]:
    """(unique cases in design order, number of duplicates dropped)."""
    design.check_size()
    rnd = draws(design)
    out, seen, dup = [], set(), 0
    grid_names = [ax.names for ax in design.grid]
    rnd_names = [d.names for d in design.random]
    for gp in itertools.product(*[ax.values for ax in design.grid]):
        for dr in rnd:
            params = dict(design.fixed)
            for names, v in zip(grid_names + rnd_names, gp + dr):
                params.update((n, v) for n in names)
            cid = case_id(params, design.settings)
            if cid in seen:
                dup += 1
                continue
            seen.add(cid)
            out.append(Case(len(out), cid, params))
    return out, dup

"""Parameter studies on Dask: grid sweeps and Monte Carlo over plant and controller parameters.

``spacerobot sweep`` (orchestrator/cli/sweep.py) and :func:`run_sweep` run every case of a
:class:`~orchestrator.sweep.design.Design` as a co-simulation through the two FMUs in
Dask worker processes: a ``LocalCluster`` (one thread per worker process: the FMUs run
Python in the worker's interpreter, so threads would share one GIL) or an existing
cluster by scheduler address.

* The FMUs travel as bytes in a worker plugin (:class:`orchestrator.sweep.plugin.FMUPlugin`)
  registered on the scheduler: no shared file system is needed, and a worker that is
  restarted or joins later installs them too. Each worker process extracts them once.
* Results are appended to ``OUT/sweep.csv`` as they arrive (flushed and fsync'ed per case);
  a rerun of the same command skips every case id already in the table (resume).
  The case id hashes the case's parameters and the simulation settings.
* A case that fails (an FMU error, divergence, a bad parameter value, a worker that died
  while running it ``distributed.scheduler.allowed-failures`` times) is a row with its
  status and error; the sweep goes on. A worker killed mid-sweep loses no finished row:
  rows are on disk before the next result is taken, and Dask reruns the cases that were
  running on the dead worker.
* A Dask task runs a batch of cases (about ``BATCH_SECONDS`` of them, one after another:
  ``worker.run_cases``), so Dask's own cost per task is shared; every case still has its
  own row, wall-time limit and outcome. The cases of a batch lost with its worker that may
  have killed it run again one at a time, with nothing else in flight, so only the case
  that kills its worker becomes an error row.
* At the end the table is rewritten in design order (so the same design and seed give
  the same file apart from the wall-time and worker columns), optionally as Parquet,
  and the chosen metrics are plotted.
"""
from __future__ import annotations

import itertools
import json
import logging
import math
import os
import sys
import time
import uuid
from collections import deque
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path

from orchestrator.cosim.master import INTERRUPT
from orchestrator.errors import ConfigurationError, WorkersLost, did_you_mean
from orchestrator.sweep.design import DEFAULT_PLOTS, Design, Settings, resolve
from orchestrator.sweep.design import cases as design_cases
from orchestrator.sweep.table import Table, read, rewrite, write_parquet
from orchestrator.sweep.worker import (
    START_TOPIC,
    _local_root,
    file_sha256,
    install_fmu,
    metric_columns,
    run_case,
    run_cases,
)

TABLE = "sweep.csv"
META = "sweep.json"
STATUSES = ("ok", "diverged", "failed", "error", "timeout")
# default per-case wall-time limit: generous against the ~0.3 s of wall time per simulated
# second a case needs here (docs/history.md), so only a case that hangs or crawls reaches it
CASE_TIMEOUT_MIN = 60.0            # s
CASE_TIMEOUT_PER_SIM_SECOND = 30.0  # s of wall time per s of simulated time
# a worker whose case is still running this long after the limit (stuck inside one FMU
# call, which the run's own between-steps check cannot stop) is restarted
HARD_TIMEOUT_GRACE = 10.0          # s
# the sweep's own LocalCluster with no worker this long (they died and its nannies did not
# replace them) is given up: WorkersLost instead of waiting forever. An external
# scheduler's cluster may legitimately have none for a while (workers join later).
NO_WORKER_TIMEOUT = 60.0           # s
# the client's loop checks for a SIGINT, hung cases and lost workers at least this often
POLL_INTERVAL = 0.05               # s


def default_case_timeout(stop_time: float) -> float:
    """The per-case wall-time limit [s] when none is given: max(60 s, 30 x stop time)."""
    return max(CASE_TIMEOUT_MIN, CASE_TIMEOUT_PER_SIM_SECOND * float(stop_time))
ROLES = ("plant", "controller")
NONDETERMINISTIC = ("wall_time", "sim_wall_time", "worker")
# cases submitted to the cluster at a time (a sliding window: the scheduler holds a few
# hundred tasks, not the whole study, and an interrupted sweep has little to cancel)
MIN_IN_FLIGHT = 64
IN_FLIGHT_PER_THREAD = 8


@dataclass
class SweepResult:
    table: Path
    meta: Path
    total: int                      # unique cases of the design
    duplicates: int                 # design points that repeat another case (run once)
    skipped: int                    # already in the table when the sweep started
    ran: int                        # run by this call
    counts: dict                    # status -> number of the design's cases in the table
    wall_time: float
    extra_rows: int = 0             # rows of the table that are not cases of this design
    plots: list = field(default_factory=list)
    parquet: Path | None = None
    warnings: list = field(default_factory=list)
    interrupted: bool = False       # a SIGINT stopped it; the unfinished cases run on resume
    case_timeout: float | None = None
    first_error: str | None = None  # the error of the first case (design order) not ok


def _stderr(msg: str):
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------- progress
class Progress:
    """A one-line progress bar with ETA (redrawn on a terminal, a line per ~5 % otherwise)."""

    def __init__(self, total: int, stream=None, width: int = 28):
        self.total, self.width = total, width
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done = 0
        self.bad = 0
        self.start()
        self._last = -1.0
        self._last_pct = -1

    def start(self):
        """(Re)start the clock: when the cases are submitted, after the cluster is up."""
        self.t0 = time.perf_counter()

    def update(self, status: str):
        self.done += 1
        self.bad += status != "ok"
        self.draw()

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        if self.done:
            eta = el / self.done * (self.total - self.done)
            eta_s = f"ETA {_hms(eta)}"
        else:
            eta_s = "ETA --"
        bad = f", {self.bad} not ok" if self.bad else ""
        return (f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total}"
                f"{bad}  {_hms(el)} elapsed, {eta_s}")

    def draw(self, final: bool = False):
        now = time.perf_counter()
        if self.tty:
            if final or now - self._last > 0.1 or self.done == self.total:
                self.stream.write("\r" + self.line() + ("\n" if final else ""))
                self.stream.flush()
                self._last = now
            return
        pct = int(100 * self.done / self.total) if self.total else 100
        if final or pct // 5 != self._last_pct // 5:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._last_pct = pct


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--"
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else \
        f"{s // 60}:{s % 60:02d}"


# ---------------------------------------------------------------- the sweep
def columns_of(design: Design) -> tuple[list[str], list[str], list[str]]:
    """(all columns, input columns, metric columns) of a resolved design's table."""
    inputs = list(design.fixed) + design.varied
    metrics = metric_columns(design.settings.t_from)
    cols = (["case", "case_id"] + inputs + ["status", "error"] + metrics +
            ["wall_time", "sim_wall_time", "worker"] + [f"{r}_sha256" for r in ROLES])
    return cols, inputs, metrics


def prepare(design: Design, fmus: dict):
    """(resolved design, cases, duplicates, shas) after reading both FMUs' descriptions."""
    from orchestrator.cosim.master import Slave

    missing = [r for r in ROLES if r not in fmus]
    if missing:
        raise ConfigurationError(f"FMU path(s) missing for {', '.join(missing)}")
    from orchestrator.cosim.system import check_roles

    slaves = [Slave(r, fmus[r]) for r in ROLES]
    check_roles(slaves)
    rd = resolve(design, slaves)
    check_settings(rd.settings)
    cs, dup = design_cases(rd)
    shas = {r: file_sha256(fmus[r]) for r in ROLES}
    return rd, cs, dup, shas


def metrics_window(st: Settings) -> tuple[float, str | None]:
    """(t_from the cases' metrics use, a note when it is not the one asked for).

    With no t_from given, the default window start (orchestrator.analysis.metrics.T_FROM, 2 s) is
    used when it fits the stop time; for shorter cases the window is the whole run
    [0, T], said in a warning and in sweep.json (a table of empty RMS columns would help
    nobody). A t_from that is given and does not fit is refused by check_settings."""
    from orchestrator.analysis.metrics import T_FROM

    if st.t_from is not None:
        return float(st.t_from), None
    if T_FROM <= st.stop_time - st.output_interval + 1e-12:     # two samples at least
        return T_FROM, None
    return 0.0, (f"metrics window [0 s, T]: the default start {T_FROM:g} s leaves fewer than "
                 f"two samples before the stop time {st.stop_time:g} s (give --t-from to "
                 f"choose)")


def check_settings(st: Settings):
    """Fail before any case runs when the settings cannot work for any case.

    The same checks as orchestrator.cosim.system.Scenario.multiple and Master.run (which would
    otherwise record the same ConfigurationError on every row).
    """
    from orchestrator.cosim.system import Scenario

    sc = Scenario(stop_time=st.stop_time, base_step=st.base_step, plant_step=st.plant_step,
                  controller_step=st.controller_step)
    m = [sc.multiple(st.plant_step, "plant"), sc.multiple(st.controller_step, "controller")]
    for value, what in ((st.stop_time, "stop time"), (st.output_interval, "output interval")):
        n = value / st.base_step
        if round(n) < 1 or abs(round(n) - n) > 1e-9 * max(1.0, n):
            raise ConfigurationError(f"{what} {value} s is not a positive multiple of the base "
                                     f"step {st.base_step} s")
    n = int(round(st.stop_time / st.base_step))
    for k, who in zip(m, ROLES):
        if n % k:
            raise ConfigurationError(f"{who} step {k * st.base_step} s does not divide the stop "
                                     f"time {st.stop_time} s")
    if st.t_from is not None and not (isinstance(st.t_from, (int, float)) and
                                      math.isfinite(st.t_from) and st.t_from >= 0):
        raise ConfigurationError(f"t_from must be a number >= 0, got {st.t_from!r}")
    if st.t_from is not None and st.t_from > st.stop_time - st.output_interval + 1e-12:
        raise ConfigurationError(f"the metrics window starts at t_from = {st.t_from:g} s, "
                                 f"less than one output interval ({st.output_interval:g} s) "
                                 f"before the stop time {st.stop_time:g} s: no RMS/max could "
                                 f"be computed (give --t-from below the stop time)")
    from orchestrator.cosim.master import check_record_size

    n_rec = int(round(st.stop_time / st.output_interval)) + 1
    check_record_size(n_rec, 60, hint="record less often (output interval)")


def run_sweep(design: Design, fmus: dict, out, *, scheduler: str | None = None,
              workers: int | None = None, client=None, retry_failed: bool = False,
              overwrite: bool = False, progress=True, on_result=None, plots=DEFAULT_PLOTS,
              plot_axes=None, parquet: bool = False, run: bool = True,
              restart_workers: bool = False, log=_stderr,
              case_timeout: float | None = None,
              connect_timeout: float | None = None) -> SweepResult:
    """Run (or resume) a sweep; return its summary.

    ``fmus``: {'plant': path, 'controller': path}. Execution: ``client`` (a
    distributed.Client) if given, else ``scheduler`` (an address), else a LocalCluster
    of ``workers`` processes with one thread each (default: one per core);
    ``workers=0`` runs the cases in this process without Dask. ``on_result(row)`` is
    called after each row is on disk. ``run=False`` runs nothing (plots and the final
    table only). ``restart_workers``: restart the cluster's workers when one of them has
    already run another build of these FMUs' models (pythonfmu keeps a model's Python code
    per process); without it that is a ConfigurationError. ``case_timeout`` [s]: the
    wall-time limit of one case (default :func:`default_case_timeout`; 0: none); a case
    past it is a 'timeout' row (its run stops at the next step; a worker stuck in one FMU
    call is restarted). SIGINT (inside :data:`orchestrator.cosim.master.INTERRUPT`, which the
    command line uses) stops the sweep: the finished rows are kept, the interrupted cases
    are not recorded and run on resume (``SweepResult.interrupted``); so do SIGTERM and
    SIGHUP. ``connect_timeout`` [s]: how long connecting to ``scheduler`` may take (default
    :data:`CONNECT_TIMEOUT`). Raises
    ConfigurationError for a bad design, FMU, table or cluster.
    """
    t_start = time.perf_counter()
    out = Path(out)
    if client is None and scheduler:
        scheduler = scheduler_address(scheduler)
    elif client is None:
        check_workers(workers)
    rd, cs, dup, shas = prepare(design, fmus)
    if case_timeout is None:
        case_timeout = default_case_timeout(rd.settings.stop_time)
    elif not (isinstance(case_timeout, (int, float)) and math.isfinite(case_timeout)
              and case_timeout >= 0):
        raise ConfigurationError(f"case timeout must be a number of seconds >= 0 (0: none), "
                                 f"got {case_timeout!r}")
    limit = case_timeout or None
    cols, inputs, mcols = columns_of(rd)
    plots = list(plots or [])
    bad_plots = [p for p in plots if p not in cols]
    if bad_plots:
        raise ConfigurationError(f"unknown plot metric(s) {', '.join(bad_plots)}"
                                 f"{did_you_mean(bad_plots[0], mcols)}; metrics are: "
                                 f"{', '.join(mcols)}")
    if plot_axes:
        named = [(a, _resolved_name(a, rd)) for a in plot_axes]
        bad = [a for a, r in named if r is None]
        if bad:
            short = {v: v for v in rd.varied} | {v.split(".", 1)[1]: v for v in rd.varied}
            raise ConfigurationError(f"plot axis/axes {', '.join(bad)} not varied in the design"
                                     f"{did_you_mean(bad[0], short, shown=short)} "
                                     f"({', '.join(rd.varied) or 'nothing varied'})")
        plot_axes = [r for _, r in named]
    table_path, meta_path = out / TABLE, out / META
    warnings = []

    def warn(msg):
        warnings.append(msg)
        if log:
            log(f"warning: {msg}")

    out.mkdir(parents=True, exist_ok=True)
    if overwrite and table_path.exists():
        os.replace(table_path, table_path.with_name(TABLE + ".bak"))
    header, rows = read(table_path)
    if header and header != cols:
        raise ConfigurationError(
            f"{table_path} has other columns than this sweep (it holds another design: "
            f"{_diff(header, cols)}); use another --out, or --overwrite to start it afresh "
            f"(the old table is kept as {TABLE}.bak)")
    if rows:
        check_resume(table_path, meta_path, rd, fmus, rows)
    _refuse_other_study(meta_path, rd, rows, overwrite)
    other = {(r.get("plant_sha256"), r.get("controller_sha256")) for r in rows} - \
        {(shas["plant"][:16], shas["controller"][:16])}
    if other:
        warn(f"{table_path} has rows made with other FMU builds (sha256 "
             f"{', '.join('/'.join(map(str, o)) for o in sorted(other, key=str))}); they are "
             f"kept and not rerun (--retry-failed reruns only cases not ok; --overwrite starts "
             f"afresh)")
    if retry_failed:
        keep = [r for r in rows if r.get("status") == "ok"]
        if len(keep) != len(rows):
            rewrite(table_path, cols, keep)
            rows = keep
    done = {r["case_id"] for r in rows}
    todo = [c for c in cs if c.case_id not in done]
    window_note = metrics_window(rd.settings)[1]
    if window_note and run and todo:
        warn(window_note)
    skipped = len(cs) - len(todo)
    _write_meta(meta_path, rd, fmus, shas, cols, len(cs), dup, None)

    ran = 0
    if run and todo:
        if log:
            log(f"sweep: {len(cs)} cases" + (f" ({dup} duplicate design points dropped)"
                                             if dup else "") +
                (f", {skipped} already in {table_path}" if skipped else "") +
                f", running {len(todo)}")
        ran, interrupted = _execute(rd, todo, shas, fmus, table_path, cols, client=client,
                                    scheduler=scheduler, workers=workers, progress=progress,
                                    on_result=on_result, warn=warn,
                                    restart_workers=restart_workers, limit=limit,
                                    connect_timeout=connect_timeout)
    else:
        interrupted = False
    # final table: rows in design order, then any rows of other designs
    header, rows = read(table_path)
    if not header:
        Table(table_path, cols).open().close()
        header, rows = read(table_path)
    order = {c.case_id: c.index for c in cs}
    seen, mine, extra = set(), [], []
    for r in rows:
        if r["case_id"] in seen:
            continue
        seen.add(r["case_id"])
        (mine if r["case_id"] in order else extra).append(r)
    mine.sort(key=lambda r: order[r["case_id"]])
    rewrite(table_path, cols, mine + extra)
    counts = {s: sum(r["status"] == s for r in mine) for s in STATUSES}
    res = SweepResult(table=table_path, meta=meta_path, total=len(cs), duplicates=dup,
                      skipped=skipped, ran=ran, counts=counts,
                      wall_time=time.perf_counter() - t_start, extra_rows=len(extra),
                      warnings=warnings, interrupted=interrupted, case_timeout=limit,
                      first_error=next((r.get("error") for r in mine
                                        if r["status"] in ("failed", "error")
                                        and r.get("error")), None))
    if extra:
        warn(f"{len(extra)} row(s) of {table_path} are not cases of this design (kept)")
    if parquet:
        res.parquet = write_parquet(table_path, out / "sweep.parquet")
        if res.parquet is None:
            warn("Parquet not written: pyarrow is not installed (pip install pyarrow)")
    if plots and mine and not interrupted:
        from orchestrator.sweep.plots import plot_metric

        grid = [ax.names[0] for ax in rd.grid]        # tied parameters: the first one
        rnd = [d.names[0] for d in rd.random]
        labels = {x.names[0]: " = ".join(x.names) for x in rd.grid + rd.random}
        scales = {d.names[0]: d.axis_scale() for d in rd.random}
        for m in plots:
            res.plots.append(plot_metric(mine, m, grid, rnd, out / f"plot_{_safe(m)}.png",
                                         axes=plot_axes, labels=labels, scales=scales))
    _write_meta(meta_path, rd, fmus, shas, cols, len(cs), dup, res)
    return res


#: What makes a design another study (the settings and fixed parameters are compared by the
#: resume check, which names the one that differs).
_STUDY_KEYS = ("grid", "random", "samples", "seed", "method")


def _extends(old: dict, new: dict) -> bool:
    """True if design ``new`` only adds grid values to design ``old`` (same axes, every old
    value kept, the same random part): its cases include the old ones, a resume."""
    if {k: old.get(k) for k in _STUDY_KEYS if k != "grid"} != \
            {k: new.get(k) for k in _STUDY_KEYS if k != "grid"}:
        return False
    og, ng = old.get("grid") or {}, new.get("grid") or {}
    return list(og) == list(ng) and all(
        {repr(v) for v in og[name]} <= {repr(v) for v in ng[name]} for name in og)


def _refuse_other_study(meta_path: Path, rd: Design, rows, overwrite: bool) -> None:
    """A folder whose table holds rows of another design (sweep.json's) is not added to:
    two studies never mix in one table unless --overwrite starts afresh. A design that only
    adds grid values to the old one resumes it."""
    if not rows or overwrite or not meta_path.exists():
        return
    try:
        old = json.loads(meta_path.read_text()).get("design")
    except (ValueError, OSError, AttributeError):
        return
    if not isinstance(old, dict):
        return
    new = json.loads(json.dumps(rd.to_dict()))
    old_study = {k: old.get(k) for k in _STUDY_KEYS}
    new_study = {k: new.get(k) for k in _STUDY_KEYS}
    if old_study == new_study or _extends(old_study, new_study):
        return
    keys = [k for k in _STUDY_KEYS if old_study[k] != new_study[k]]
    raise ConfigurationError(
        f"{meta_path.parent} holds another study ({meta_path.name}: its "
        f"{', '.join(keys) or 'design'} differ{'s' if len(keys) == 1 else ''} from this "
        f"sweep's); use another --out, or --overwrite to start it afresh (the old table is "
        f"kept as {TABLE}.bak)")


# a setting of the sweep -> the command-line option that sets it (for messages)
SETTING_OPTIONS = {"stop_time": "--stop-time", "base_step": "--step",
                   "plant_step": "--plant-step", "controller_step": "--controller-step",
                   "algorithm": "--algorithm", "output_interval": "--output-interval",
                   "t_from": "--t-from"}


def _same(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b or a == b and type(a) is type(b)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return a == b


def check_resume(table_path: Path, meta_path: Path, rd: Design, fmus: dict, rows: list):
    """Refuse to resume into a table made with other settings (ConfigurationError naming
    the setting): every setting that changes a case's result must be what the table was
    made with, as recorded in sweep.json (stop time, steps, algorithm, output interval,
    metrics window, each fixed parameter's value, each FMU's FMI version), and the fixed
    parameters' values in the table's own rows. A larger or smaller design with the same
    settings resumes (its case ids tell the cases apart)."""
    from orchestrator.sweep.table import fmt

    fix = (f"use another --out, or --overwrite to start afresh (the old table is kept as "
           f"{TABLE}.bak)")

    def refuse(what, had, now):
        raise ConfigurationError(f"{table_path} was made with {what} = {had!r}, this sweep has "
                                 f"{now!r}: resuming would mix two designs in one table; {fix}")

    for name in rd.fixed:             # the table's own record
        want = fmt(rd.fixed[name])
        had = {r.get(name) for r in rows} - {want}
        if had:
            refuse(f"the fixed parameter {name} (--set)", sorted(had)[0], want)
    if meta_path.exists() and not meta_path.is_file():
        raise ConfigurationError(f"{meta_path} is not a regular file: the settings of the rows "
                                 f"of {table_path} are unknown; {fix}")
    try:
        meta = json.loads(meta_path.read_bytes().decode("utf-8"))
        old = meta["design"]
        old_settings, old_fixed = dict(old["settings"]), dict(old["fixed"])
    except FileNotFoundError:
        raise ConfigurationError(f"{table_path} has rows but {meta_path} is missing: the "
                                 f"settings they were made with are unknown; {fix}") from None
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ConfigurationError(f"{meta_path} cannot be read ({type(exc).__name__}: {exc}): "
                                 f"the settings of the rows of {table_path} are unknown; "
                                 f"{fix}") from None
    now = asdict(rd.settings)
    now.pop("t_from")                 # the window the rows hold, default or given:
    window, had = metrics_window(rd.settings)[0], meta.get("metrics_t_from", None)
    if had is not None and not _same(had, window):
        refuse("the metrics window start t_from (--t-from)", had, window)
    for key, value in now.items():
        if key in old_settings and not _same(old_settings[key], value):
            opt = SETTING_OPTIONS.get(key)
            refuse(f"{key}" + (f" ({opt})" if opt else ""), old_settings[key], value)
    for key in sorted(set(old_fixed) | set(rd.fixed)):
        a, b = old_fixed.get(key, "(not fixed)"), rd.fixed.get(key, "(not fixed)")
        if not _same(a, b):
            refuse(f"the fixed parameter {key} (--set)", a, b)
    old_fmus = meta.get("fmus") if isinstance(meta.get("fmus"), dict) else {}
    for role in ROLES:
        had = (old_fmus.get(role) or {}).get("fmi") if isinstance(old_fmus.get(role),
                                                                    dict) else None
        version = fmi_version(fmus[role])
        if had is not None and had != version:
            refuse(f"the {role} FMU's FMI version", had, version)


def fmi_version(path) -> str:
    """The fmiVersion of an FMU's modelDescription ('2.0', '3.0')."""
    from orchestrator.checks import model_description

    return str(model_description(path).fmiVersion)


def _resolved_name(a, rd):
    if a in rd.varied:
        return a
    hits = [v for v in rd.varied if v.split(".", 1)[1] == a]
    return hits[0] if len(hits) == 1 else None


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in name)


def _diff(a, b):
    sa, sb = set(a), set(b)
    parts = []
    if sa - sb:
        parts.append("only in the table: " + ", ".join(sorted(sa - sb)))
    if sb - sa:
        parts.append("only in this sweep: " + ", ".join(sorted(sb - sa)))
    return "; ".join(parts) or "same columns in another order"


def _write_meta(path, rd: Design, fmus, shas, cols, n, dup, res: SweepResult | None):
    from orchestrator.output.results import package_versions

    meta = dict(design=rd.to_dict(), types=rd.types, columns=cols, cases=n, duplicates=dup,
                metrics_t_from=metrics_window(rd.settings)[0],
                fmus={r: dict(path=str(fmus[r]), sha256=shas[r], fmi=fmi_version(fmus[r]))
                      for r in ROLES},
                nondeterministic_columns=list(NONDETERMINISTIC), versions=package_versions())
    try:        # from the package metadata: importing Dask costs seconds a serial sweep saves
        meta["versions"]["distributed"] = metadata.version("distributed")
    except metadata.PackageNotFoundError:
        pass
    if res is not None:
        meta["summary"] = dict(counts=res.counts, skipped=res.skipped, ran=res.ran,
                               interrupted=res.interrupted, case_timeout_s=res.case_timeout,
                               wall_time_s=res.wall_time, extra_rows=res.extra_rows,
                               plots=[str(p) for p in res.plots],
                               parquet=str(res.parquet) if res.parquet else None)
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(meta, indent=2))
    os.replace(tmp, path)


def _row(case, outcome: dict, shas: dict) -> dict:
    row = {"case": case.index, "case_id": case.case_id}
    row.update(case.parameters)
    row.update(outcome.get("metrics", {}))
    for k in ("status", "error", "wall_time", "sim_wall_time", "worker"):
        row[k] = outcome.get(k)
    for r in ROLES:
        row[f"{r}_sha256"] = shas[r][:16]
    return row


def _lost(exc: BaseException) -> dict:
    """The row outcome of a case whose task raised on the client (not a case failure)."""
    name = type(exc).__name__
    try:
        text = str(exc)
    except Exception:
        text = repr(exc.args)
    hint = " (the worker process died while running this case, e.g. killed or out of " \
           "memory, as often as Dask allows)" if name == "KilledWorker" else ""
    return dict(status="error", error=f"{name}: {text}{hint}", metrics={},
                wall_time=math.nan, sim_wall_time=math.nan, worker=None)


def _execute(rd, todo, shas, fmus, table_path, cols, *, client, scheduler, workers, progress,
             on_result, warn, restart_workers=False, limit=None,
             connect_timeout=None) -> tuple[int, bool]:
    """Run the cases; returns (rows recorded, interrupted)."""
    settings = asdict(rd.settings)
    settings["t_from"] = metrics_window(rd.settings)[0]   # the window the rows hold
    bar = None
    if progress:
        bar = Progress(len(todo), stream=None if progress is True else progress)
    ran = 0
    with Table(table_path, cols) as table, INTERRUPT:
        def record(case, outcome):
            nonlocal ran
            if outcome.get("status") == "interrupted" or INTERRUPT.requested:
                return False        # not a result: the case runs again on resume
            row = _row(case, outcome, shas)
            table.append(row)
            ran += 1
            if bar:
                bar.update(row["status"])
            if on_result:
                on_result(row)
            return True

        if workers == 0 and client is None and scheduler is None:
            root = _local_root()
            for r in ROLES:
                install_fmu(shas[r], Path(fmus[r]).name, root, source=fmus[r])
            if bar:
                bar.start()
            for c in todo:
                if INTERRUPT.requested:
                    break
                record(c, run_case(c.parameters, settings, shas, limit))
        else:
            _execute_dask(rd, todo, shas, fmus, settings, record, client=client,
                          scheduler=scheduler, workers=workers, warn=warn,
                          restart_workers=restart_workers, started=bar.start if bar else None,
                          limit=limit, connect_timeout=connect_timeout)
        if bar:
            bar.draw(final=True)
        interrupted = INTERRUPT.requested
    return ran, interrupted


# imported once by the server process the sweep's own workers are forked from
WORKER_PRELOAD = ("distributed", "orchestrator.sweep.worker")


#: the Dask configuration of the sweep's own LocalCluster (see local_cluster)
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False,
                        "distributed.admin.system-monitor.interval": "5s",
                        "distributed.admin.tick.interval": "1s"}


@contextmanager
def local_cluster(n_workers: int):
    """The sweep's LocalCluster, closed on exit: n worker processes with one thread each (the
    FMUs run Python in the worker's interpreter: threads would share its GIL), nannies that
    restart a worker that dies, the HTTP endpoint on a free port, warnings and errors logged
    only.

    While it is open its workers are forked from one server process that has imported Dask
    and this package's worker code (multiprocessing's "forkserver", where the platform has
    it and the Dask configuration keeps its default "spawn"): a new worker, also one
    restarted after a crash, a hard timeout or recycling, costs about 0.1-0.3 s of CPU
    instead of the 1.2-2.5 s a fresh interpreter needs to import them (with and without
    compiled bytecode; docs/design.md, section 6). Dask's dashboard bookkeeping is thinned
    (:data:`LOCAL_CLUSTER_CONFIG`). The SPACEROBOT_* variables of this process's environment
    are passed to the workers at their start (a forked worker inherits the server's
    environment, not this process's current one)."""
    import multiprocessing

    import dask
    from distributed import LocalCluster

    env = {k: v for k, v in os.environ.items() if k.startswith("SPACEROBOT_")}
    with ExitStack() as stack:
        # Dask's own bookkeeping, thinned for the dashboard the sweep does not show: no
        # statistical profiler in the workers (it samples the case thread's stack every
        # 10 ms under the GIL: about 3 % of a case's wall time), the system monitor (psutil:
        # CPU, memory, disk and network counters) every 5 s instead of 0.5 s and the
        # event-loop watchdog's tick every 1 s instead of 20 ms, in the workers, the
        # nannies and the scheduler. On 2 cores the scheduler's process then takes a
        # quarter less CPU from the workers (measured: docs/design.md, section 6). Dask's
        # memory monitor keeps its interval. The nannies pass this on to the workers, also
        # to restarted ones; a user's own cluster keeps its configuration.
        stack.enter_context(dask.config.set(LOCAL_CLUSTER_CONFIG))
        if dask.config.get("distributed.worker.multiprocessing-method") == "spawn" and \
                "forkserver" in multiprocessing.get_all_start_methods():
            stack.enter_context(dask.config.set(
                {"distributed.worker.multiprocessing-method": "forkserver"}))
            from distributed.utils import get_mp_context

            # after Dask's own list (set once); no effect once the server runs
            get_mp_context().set_forkserver_preload(list(WORKER_PRELOAD))
        cluster = stack.enter_context(LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=":0",
            silence_logs=logging.WARNING, env=env))
        yield cluster


#: a task runs cases for about this long [s] (a batch, worker.run_cases), at most
#: MAX_BATCH of them: Dask's cost per task, ~4 ms here, is shared by the batch
BATCH_SECONDS = 0.5
MAX_BATCH = 16


class _BatchSizer:
    """How many cases the next task runs (``size``): 1 until an outcome's wall time is
    known (:meth:`seen`), then ``BATCH_SECONDS`` of cases at their mean wall time, at most
    ``MAX_BATCH``, and small enough that the window (in cases) holds two batches per
    worker thread and that what is left is shared among the threads. ``suspects``: cases
    of a task that was lost with its worker, from the one it was running on (which of them
    killed it?); each runs alone, with nothing else in flight (see ``_execute_dask``)."""

    def __init__(self, window: int, threads: int):
        self.window, self.threads = window, threads
        self.suspects: set = set()
        self._n, self._total = 0, 0.0

    def seen(self, wall_time):
        if isinstance(wall_time, (int, float)) and math.isfinite(wall_time) and wall_time > 0:
            self._n += 1
            self._total += wall_time

    @property
    def known(self) -> bool:
        """True once an outcome's wall time is known (batches are sized from then on)."""
        return self._n > 0

    def size(self, left: int, next_case_id: str) -> int:
        if not self._n or next_case_id in self.suspects:
            return 1
        by_time = int(BATCH_SECONDS / (self._total / self._n))
        return max(1, min(MAX_BATCH, by_time, self.window // (2 * self.threads),
                          left // self.threads))

    def take(self, queue) -> list:
        """The next batch, taken from the front of ``queue`` (a deque of cases): ``size``
        cases, but a suspect only alone and never after another case."""
        n = min(self.size(len(queue), queue[0].case_id), len(queue))
        n = next((i for i in range(1, n) if queue[i].case_id in self.suspects), n)
        return [queue.popleft() for _ in range(n)]


def _timeout_outcome(limit, elapsed, worker) -> dict:
    return dict(status="timeout", error=f"the case was still running after {elapsed:.0f} s "
                f"of wall time (limit {limit:g} s, --case-timeout) inside one FMU call; its "
                f"worker was restarted", metrics={}, wall_time=elapsed,
                sim_wall_time=math.nan, worker=worker)


def _execute_dask(rd, todo, shas, fmus, settings, record, *, client, scheduler, workers, warn,
                  restart_workers=False, started=None, limit=None, connect_timeout=None):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigurationError("the sweep needs dask.distributed: pip install "
                                 "'spacerobot[sweep]' (or --workers 0 to run in this "
                                 "process)") from None
    own = ExitStack()               # what this call starts, closed in reverse order
    cluster = None                  # our own LocalCluster, if we started one
    pending = {}
    try:
        if client is None:
            if scheduler:
                client = connect(scheduler, connect_timeout)
                if client is None:          # a stop signal while connecting
                    return
            else:
                cluster = own.enter_context(
                    local_cluster(workers if workers else (os.cpu_count() or 1)))
                client = Client(cluster)
            own.callback(_quiet_close, client)
        _register_fmus(client, shas, fmus)
        _check_builds(client, shas, fmus, restart_workers)
        info = client.scheduler_info()
        ws = info.get("workers", {})
        if not ws:
            warn("the cluster has no workers yet: cases wait until workers connect")
        multi = sorted({w.get("nthreads", 1) for w in ws.values()} - {1})
        if multi:
            warn(f"workers with {multi} threads: a worker process runs one case at a time "
                 f"(the FMUs run Python under one GIL); start workers with --nthreads 1 and "
                 f"--nworkers N instead")
        # keys unique per call: a resumed sweep never meets the cancelled tasks of the last
        tag = uuid.uuid4().hex[:12]
        threads = sum(w.get("nthreads", 1) for w in ws.values()) or 1
        window = max(MIN_IN_FLIGHT, IN_FLIGHT_PER_THREAD * threads)     # in cases
        queue = deque(todo)         # not submitted yet, in design order
        by_key = {}                 # task key -> its batch of cases
        sizer = _BatchSizer(window, threads)
        suspects = sizer.suspects   # cases that may kill their worker: each runs alone
        seq = itertools.count()

        def submit_next():
            if not queue or suspect_in_flight():
                return None
            if queue[0].case_id in suspects and pending:
                return None         # a suspect runs alone: when nothing else is in flight
            batch = sizer.take(queue)
            f = client.submit(run_cases, [c.parameters for c in batch], settings, shas, limit,
                              key=f"spacerobot-case-{batch[0].case_id}-{tag}-{next(seq)}",
                              pure=False)
            by_key[f.key] = batch
            pending[f.key] = f
            return f

        def in_flight():            # cases submitted and not yet taken back
            return sum(len(by_key.get(k, ())) for k in pending)

        def suspect_in_flight():
            return any(by_key[k][0].case_id in suspects for k in pending if k in by_key)

        def refill(limit_cases=None):
            if limit_cases is None:     # two single cases per thread until an outcome is seen
                limit_cases = window if sizer.known else min(window, 2 * threads)
            while in_flight() < limit_cases:
                f = submit_next()
                if f is None:
                    return
                ac.add(f)

        def again(cases):
            """Cases a task did not return: to the front of the queue, in design order."""
            queue.extendleft(reversed(cases))

        # when and where each task's current case started: key -> (time, worker, index in
        # the batch). A worker announces the case it runs every worker.ANNOUNCE_INTERVAL
        # (worker.announce_running) with the time since its start, so the time is its start
        # on this clock (at most the message's latency late); a case that ended before the
        # worker's next announcement is never announced.
        starts = {}

        def on_start(event):
            _, msg = event
            if isinstance(msg, dict) and msg.get("key") in pending:
                elapsed = msg.get("elapsed", 0.0)
                if not (isinstance(elapsed, (int, float)) and 0.0 <= elapsed < math.inf):
                    elapsed = 0.0
                starts[msg["key"]] = (time.monotonic() - elapsed, msg.get("worker"),
                                      msg.get("index", 0))

        if limit:
            client.subscribe_topic(START_TOPIC, on_start)
        if started:
            started()
        ac = as_completed()
        # single cases first, two per thread, until the first outcomes tell how long a case
        # takes (_BatchSizer); then the window fills
        refill(min(window, 2 * threads))
        # poll (not block): a SIGINT only sets a flag, and hung cases must be seen
        last_check = time.monotonic()
        alone_since = None          # since when our own cluster has had no worker
        while not ac.is_empty():
            if INTERRUPT.requested:
                break
            if limit and time.monotonic() - last_check > 0.5:
                last_check = time.monotonic()
                _hard_timeouts(client, pending, by_key, starts, limit, record, again)
                refill()
            if cluster is not None:
                alone_since = _check_workers(cluster, alone_since)
            if not ac.has_ready():
                _wait_for_ready(ac, POLL_INTERVAL)
                continue
            for f in ac.next_batch(block=False):
                batch = by_key.pop(f.key, None)
                if batch is None:         # already recorded as a timeout
                    continue
                pending.pop(f.key, None)
                _, worker, index = starts.pop(f.key, (None, None, None))
                try:
                    outcomes = f.result()
                except Exception as exc:      # KilledWorker, CancelledError, ...
                    outcomes = _lost_batch(batch, index, exc, suspects)
                f.release()
                for c, outcome in zip(batch, outcomes):
                    if record(c, outcome):
                        sizer.seen(outcome.get("wall_time"))
                if INTERRUPT.requested:
                    break
                # the cases the task did not reach: it stopped after a case that asked for
                # recycling or that a SIGINT to the worker interrupted (that one is not
                # recorded and, as before batches, not run again in this call); or all the
                # cases of a lost batch
                again(batch[len(outcomes):])
                # worker.run_case: memory.should_recycle (run_cases stops after that case);
                # its worker named by the outcome (a short case is never announced), else by
                # the announcement
                recycled = next((o for o in outcomes if o.get("recycle")), None)
                address = recycled and (recycled.get("recycle_worker") or worker)
                if address:
                    try:
                        client.restart_workers([address], raise_for_error=False)
                    except Exception:
                        pass
            refill()                      # keep the window full, in design order
    finally:
        if pending and client is not None:      # interrupted: do not leave work queued
            try:
                client.cancel(list(pending.values()))
            except Exception:
                pass
        with ExitStack() as quiet:
            if cluster is not None:
                # closing our own cluster is not news to the user (docs/design.md, section 6)
                quiet.enter_context(_teardown_quiet(client))
            try:
                own.close()
            except Exception:
                pass


# connecting to a scheduler (--scheduler) gives up after this long [s]
CONNECT_TIMEOUT = 20.0
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def scheduler_address(text) -> str:
    """A Dask scheduler address checked for its form: SCHEME://HOST:PORT (SCHEME one of
    :data:`SCHEDULER_SCHEMES`) or HOST:PORT (tcp); ConfigurationError otherwise."""
    example = "e.g. tcp://10.0.0.5:8786 or 10.0.0.5:8786"
    if not isinstance(text, str) or not text.strip():
        raise ConfigurationError(f"--scheduler: expected a Dask scheduler address ({example}), "
                                 f"got {text!r}")
    addr = text.strip()
    scheme, sep, rest = addr.partition("://")
    if not sep:
        scheme, rest = "tcp", addr
    if scheme not in SCHEDULER_SCHEMES:
        raise ConfigurationError(f"--scheduler {text!r}: unknown protocol {scheme!r} (one of "
                                 f"{', '.join(SCHEDULER_SCHEMES)}; {example})")
    host, colon, port = rest.rpartition(":")
    if host.startswith("[") and host.endswith("]"):        # IPv6: [::1]:8786
        host = host[1:-1]
        ok_host = bool(host) and all(ch in "0123456789abcdefABCDEF:." for ch in host)
    else:
        ok_host = bool(host) and all(ch.isalnum() or ch in ".-_" for ch in host)
    if not colon or not ok_host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigurationError(f"--scheduler {text!r}: expected HOST:PORT with a port "
                                 f"1-65535 ({example})")
    return f"{scheme}://{rest}"


def connect(scheduler: str, timeout: float | None = None):
    """A distributed.Client of the scheduler at ``scheduler`` (checked by
    :func:`scheduler_address`), or None when a stop signal (:data:`INTERRUPT`) came while
    connecting. ConfigurationError when nothing answers as a Dask scheduler within
    ``timeout`` (default :data:`CONNECT_TIMEOUT`) s: no server, a server of another kind
    (an HTTP server's answer read as a Dask message), or one that accepts and never
    answers. The connection is made on a thread of its own, so this thread keeps checking
    the clock and the stop flag (a hung connect is left to its daemon thread)."""
    import threading

    from distributed import Client

    address = scheduler_address(scheduler)
    timeout = CONNECT_TIMEOUT if timeout is None else float(timeout)
    box = {}

    def attempt():
        try:
            box["client"] = Client(address, timeout=f"{timeout}s", set_as_default=False)
        except BaseException as exc:  # noqa: BLE001 - reported below, whatever it is
            box["error"] = exc

    _quiet_failed_clients()
    th = threading.Thread(target=attempt, name="spacerobot-connect", daemon=True)
    t0 = time.monotonic()
    th.start()
    while th.is_alive():
        th.join(POLL_INTERVAL)
        if INTERRUPT.requested:
            return None
        if th.is_alive() and time.monotonic() - t0 > timeout + 2.0:
            raise ConfigurationError(f"the Dask scheduler at {address} did not answer within "
                                     f"{timeout:g} s (is it a Dask scheduler, and reachable?)")
    if "error" in box:
        exc = box["error"]
        if not isinstance(exc, OSError):    # a MemoryError of a frame length read from an
            # HTTP answer, a decoding error, ...: the bytes that came back are not Dask's
            raise ConfigurationError(f"the server at {address} is not a Dask scheduler: what "
                                     f"it answered is not the Dask protocol (another service, "
                                     f"e.g. a web server, listens there?)")
        try:
            text = str(exc)
        except Exception:  # noqa: BLE001
            text = repr(exc.args)
        raise ConfigurationError(f"cannot connect to the Dask scheduler at {address} "
                                 f"({type(exc).__name__}: {_short(text)}; is it a Dask "
                                 f"scheduler, and reachable?)")
    return box["client"]


def _quiet_failed_clients():
    """A Client whose connection failed half-way closes itself when it is collected and,
    its scheduler being no scheduler, times out there: Python prints that as 'Exception
    ignored in Client.__del__' with a traceback, after the command's own message. Those
    (and only those) are dropped."""
    if getattr(sys.unraisablehook, "_spacerobot", False):
        return
    previous = sys.unraisablehook

    def hook(unraisable, _previous=previous):
        where = getattr(unraisable, "object", None)
        if "Client.__del__" in repr(where) or "Client.__del__" in str(
                getattr(unraisable, "err_msg", "")):
            return
        _previous(unraisable)

    hook._spacerobot = True
    sys.unraisablehook = hook


def _short(text: str, n: int = 300) -> str:
    text = " | ".join(ln.strip() for ln in text.splitlines() if ln.strip())
    return text if len(text) <= n else text[:n] + " ..."


# a local worker process needs about this much memory (Python, numpy, Dask, two FMUs),
# and more than a few per core only make them wait for each other: the sweep's own
# cluster is refused past max_local_workers()
WORKER_MEMORY = 256 * 2 ** 20      # bytes
WORKERS_PER_CORE = 4


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def max_local_workers() -> int:
    """The most worker processes the sweep's own cluster may start here: WORKERS_PER_CORE per
    core, and no more than the available memory holds at WORKER_MEMORY each (at least 1)."""
    cores = os.cpu_count() or 1
    n = WORKERS_PER_CORE * cores
    mem = _available_memory()
    if mem:
        n = min(n, mem // WORKER_MEMORY)
    return max(1, int(n))


def check_workers(workers) -> int | None:
    """``workers`` (None: one per core) if this machine can start them, else
    ConfigurationError saying how many it can."""
    if workers is None:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ConfigurationError(f"workers must be an integer >= 0, got {workers!r}")
    top = max_local_workers()
    if workers > top:
        raise ConfigurationError(
            f"--workers {workers}: this machine can start at most {top} local worker processes "
            f"({WORKERS_PER_CORE} per core of {os.cpu_count() or 1}, about "
            f"{WORKER_MEMORY // 2 ** 20} MiB each of the memory available); give fewer, or "
            f"run on a Dask cluster with --scheduler")
    return workers


def _wait_for_ready(ac, timeout):
    """Wait until a future of ``ac`` (a distributed.as_completed) is ready, at most
    ``timeout`` [s]: woken by as_completed's own thread condition, which it notifies for
    each finished future (what its blocking iteration waits on), so a result is taken as
    soon as it arrives, not up to a poll interval later. Without that attribute (another
    Dask), a plain sleep."""
    cond = getattr(ac, "thread_condition", None)
    if cond is None:
        time.sleep(timeout)
        return
    with cond:                  # notified under the same condition: no wake-up is missed
        if not ac.has_ready():
            cond.wait(timeout)


def _check_workers(cluster, alone_since):
    """When the sweep's own cluster has had no worker for NO_WORKER_TIMEOUT, raise
    WorkersLost; else return since when it has had none (None: it has workers)."""
    if cluster.scheduler_info.get("workers"):
        return None
    now = time.monotonic()
    if alone_since is None:
        return now
    if now - alone_since > NO_WORKER_TIMEOUT:
        raise WorkersLost(f"the sweep's local Dask cluster has had no worker process for "
                          f"{now - alone_since:.0f} s (they died and were not restarted, e.g. "
                          f"out of memory); the cases recorded so far are kept in the table: run "
                          f"the same command again to resume")
    return alone_since


def _quiet_close(obj):
    try:
        obj.close()
    except Exception:
        pass


def quiet_distributed_logs(level: int = logging.CRITICAL) -> dict:
    """Set the ``distributed`` loggers of this process to ``level``; returns their old
    levels (for :func:`_restore_levels`). Run on the workers by :func:`_teardown_quiet`."""
    names = ["distributed"] + [n for n in logging.root.manager.loggerDict
                               if n.startswith("distributed.")]
    old = {}
    for n in names:
        lg = logging.getLogger(n)
        old[n] = lg.level
        if n == "distributed" or lg.level != logging.NOTSET:
            lg.setLevel(level)
    return old


def _restore_levels(old: dict):
    for n, level in old.items():
        logging.getLogger(n).setLevel(level)


@contextmanager
def _teardown_quiet(client):
    """While the sweep's own cluster closes, its processes log nothing below CRITICAL.

    A worker whose heartbeat meets the scheduler closing logs that as an ERROR with a
    traceback, and the workers log each cancelled task as a WARNING: the race of an
    orderly shutdown, printed after a Ctrl-C or at the end of a sweep. The workers are
    closed with the cluster, so their levels are not restored; this process's are."""
    try:
        client.run(quiet_distributed_logs)
    except Exception:
        pass
    old = quiet_distributed_logs()
    try:
        yield
    finally:
        _restore_levels(old)


def _lost_batch(batch, index, exc, suspects) -> list[dict]:
    """The outcomes of a task that raised (its worker died as often as Dask allows).

    A suspect that ran alone (nothing else was in flight) killed its worker: its outcome is
    the error row. Otherwise none is recorded (an empty list: the caller queues the whole
    batch again) and the cases from the one the task last announced (``index``; the start
    if none) become ``suspects``. The cases before it finished; a worker announces the case
    it runs only every ``worker.ANNOUNCE_INTERVAL`` (a case that ends sooner may never be
    announced, and an announcement may be lost with the dying worker), so the culprit can
    only be later. A task that never started may only have been queued on that
    worker."""
    if len(batch) == 1 and batch[0].case_id in suspects:
        return [_lost(exc)]
    start = index if index is not None and 0 <= index < len(batch) else 0
    suspects.update(c.case_id for c in batch[start:])
    return []


def _hard_timeouts(client, pending, by_key, starts, limit, record, again):
    """Cases running past limit + grace are stuck inside one FMU call (the run's own check
    at each step would have stopped them): record a timeout row, cancel the task and
    restart its worker, which frees it (a thread cannot be stopped inside a C call). The
    other cases of that task's batch go back to the queue (``again``): those before the
    stuck one ran, but their outcomes went with the task."""
    now = time.monotonic()
    for key, (t0, worker, index) in list(starts.items()):
        if now - t0 < limit + HARD_TIMEOUT_GRACE or key not in pending:
            continue
        f = pending.pop(key)
        starts.pop(key, None)
        batch = by_key.pop(key)
        try:
            client.cancel([f])
        except Exception:
            pass
        if worker:
            try:
                client.restart_workers([worker], raise_for_error=False)
            except Exception:
                pass
        record(batch[index], _timeout_outcome(limit, now - t0, worker))
        again(batch[:index] + batch[index + 1:])


def _check_builds(client, shas, fmus, restart_workers):
    """Refuse (or restart) workers whose process already ran another build of our models."""
    from orchestrator.checks import model_description
    from orchestrator.sweep.worker import worker_info

    models = {model_description(fmus[r]).coSimulation.modelIdentifier: shas[r] for r in ROLES}

    def conflicts():
        out = {}
        for addr, info in client.run(worker_info).items():
            bad = [m for m, sha in info["ran"].items() if m in models and sha != models[m]]
            if bad:
                out[addr] = bad
        return out

    found = conflicts()
    if found and restart_workers:
        client.restart()
        found = conflicts()
    if found:
        raise ConfigurationError(
            f"worker(s) {', '.join(sorted(found))} already ran another build of "
            f"{', '.join(sorted({m for v in found.values() for m in v}))}: pythonfmu keeps a "
            f"model's Python code per process, so they would run the old code. Restart the "
            f"workers, or rerun with --restart-workers (restarts every worker of the cluster)")


def _register_fmus(client, shas, fmus):
    from orchestrator.sweep.plugin import FMUPlugin

    blobs = {r: (shas[r], Path(fmus[r]).name, Path(fmus[r]).read_bytes()) for r in ROLES}
    name = f"spacerobot-fmu-{shas['plant'][:12]}-{shas['controller'][:12]}"
    try:
        resp = client.register_plugin(FMUPlugin(blobs), name=name)
    except Exception as exc:
        raise ConfigurationError(f"installing the FMUs on the workers failed: "
                                 f"{type(exc).__name__}: {exc} (the workers need spacerobot "
                                 f"installed: pip install 'spacerobot[sweep]')") from None
    bad = {w: r for w, r in (resp or {}).items() if isinstance(r, dict) and
           r.get("status") not in (None, "OK")}
    if bad:
        raise ConfigurationError(f"installing the FMUs failed on worker(s) {bad}")

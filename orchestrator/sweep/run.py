"""Parameter studies on Dask: grid sweeps and Monte Carlo over plant and controller parameters.

``spacerobot sweep`` (see :func:`register`) and :func:`run_sweep` run every case of a
:class:`~orchestrator.sweep.design.Design` as a co-simulation through the two FMUs in
Dask worker processes: a ``LocalCluster`` (one thread per worker process: the FMUs run
Python in the worker's interpreter, so threads would share one GIL) or an existing
cluster by scheduler address.

* The FMUs travel as bytes in a worker plugin (:class:`orchestrator.sweep.worker.FMUPlugin`)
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
* At the end the table is rewritten in design order (so the same design and seed give
  the same file apart from the wall-time and worker columns), optionally as Parquet,
  and the chosen metrics are plotted.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import textwrap
import time
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path

from orchestrator.cosim.master import INTERRUPT
from orchestrator.errors import ConfigurationError
from orchestrator.sweep.design import (METHODS, Design, Settings, Axis, cases as design_cases,
                                       design_from_toml, grid_values, random_dist, resolve)
from orchestrator.sweep.table import Table, read, rewrite, write_parquet
from orchestrator.sweep.worker import (START_TOPIC, FMUPlugin, file_sha256, install_fmu,
                                       metric_columns, run_case, _local_root)

TABLE = "sweep.csv"
META = "sweep.json"
DEFAULT_PLOTS = ("joints.1.rms_e", "joints.2.rms_e")
STATUSES = ("ok", "diverged", "failed", "error", "timeout")
# default per-case wall-time limit: generous against the ~0.3 s of wall time per simulated
# second a case needs here (README), so only a case that hangs or crawls reaches it
CASE_TIMEOUT_MIN = 60.0            # s
CASE_TIMEOUT_PER_SIM_SECOND = 30.0  # s of wall time per s of simulated time
# a worker whose case is still running this long after the limit (stuck inside one FMU
# call, which the run's own between-steps check cannot stop) is restarted
HARD_TIMEOUT_GRACE = 10.0          # s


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
    slaves = [Slave(r, fmus[r]) for r in ROLES]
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
    if T_FROM < st.stop_time + 1e-12:
        return T_FROM, None
    return 0.0, (f"metrics window [0 s, T]: the default start {T_FROM:g} s is not before the "
                 f"stop time {st.stop_time:g} s (give --t-from to choose)")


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
    if st.t_from is not None and st.t_from >= st.stop_time:
        raise ConfigurationError(f"the metrics window starts at t_from = {st.t_from:g} s, not "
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
              case_timeout: float | None = None) -> SweepResult:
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
    are not recorded and run on resume (``SweepResult.interrupted``). Raises
    ConfigurationError for a bad design, FMU, table or cluster.
    """
    t_start = time.perf_counter()
    out = Path(out)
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
        raise ConfigurationError(f"unknown plot metric(s) {', '.join(bad_plots)}; metrics are: "
                                 f"{', '.join(mcols)}")
    if plot_axes:
        named = [(a, _resolved_name(a, rd)) for a in plot_axes]
        bad = [a for a, r in named if r is None]
        if bad:
            raise ConfigurationError(f"plot axis/axes {', '.join(bad)} not varied in the design "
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
                                    restart_workers=restart_workers, limit=limit)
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
                      warnings=warnings, interrupted=interrupted, case_timeout=limit)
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
        for m in plots:
            res.plots.append(plot_metric(mine, m, grid, rnd, out / f"plot_{_safe(m)}.png",
                                         axes=plot_axes, labels=labels))
    _write_meta(meta_path, rd, fmus, shas, cols, len(cs), dup, res)
    return res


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
                fmus={r: dict(path=str(fmus[r]), sha256=shas[r]) for r in ROLES},
                nondeterministic_columns=list(NONDETERMINISTIC), versions=package_versions())
    try:
        import distributed

        meta["versions"]["distributed"] = distributed.__version__
    except ImportError:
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
             on_result, warn, restart_workers=False, limit=None) -> tuple[int, bool]:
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
                          limit=limit)
        if bar:
            bar.draw(final=True)
        interrupted = INTERRUPT.requested
    return ran, interrupted


def local_cluster(n_workers: int):
    """The sweep's LocalCluster: n worker processes with one thread each (the FMUs run
    Python in the worker's interpreter: threads would share its GIL), nannies that restart
    a worker that dies, the HTTP endpoint on a free port, warnings and errors logged only."""
    from distributed import LocalCluster

    return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                        dashboard_address=":0", silence_logs=logging.WARNING)


def _timeout_outcome(limit, elapsed, worker) -> dict:
    return dict(status="timeout", error=f"the case was still running after {elapsed:.0f} s "
                f"of wall time (limit {limit:g} s, --case-timeout) inside one FMU call; its "
                f"worker was restarted", metrics={}, wall_time=elapsed,
                sim_wall_time=math.nan, worker=worker)


def _execute_dask(rd, todo, shas, fmus, settings, record, *, client, scheduler, workers, warn,
                  restart_workers=False, started=None, limit=None):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigurationError("the sweep needs dask.distributed: pip install "
                                 "'spacerobot[sweep]' (or --workers 0 to run in this "
                                 "process)") from None
    own = []
    pending = {}
    try:
        if client is None:
            if scheduler:
                try:
                    client = Client(scheduler, timeout="20s")
                except OSError as exc:
                    raise ConfigurationError(f"cannot connect to the Dask scheduler at "
                                             f"{scheduler}: {exc}") from None
            else:
                cluster = local_cluster(workers if workers else (os.cpu_count() or 1))
                own.append(cluster)
                client = Client(cluster)
            own.insert(0, client)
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
        window = max(MIN_IN_FLIGHT, IN_FLIGHT_PER_THREAD * threads)
        queue = iter(todo)
        by_key = {}

        def submit_next():
            c = next(queue, None)
            if c is None:
                return None
            f = client.submit(run_case, c.parameters, settings, shas, limit,
                              key=f"spacerobot-case-{c.case_id}-{tag}", pure=False)
            by_key[f.key] = c
            pending[f.key] = f
            return f

        # when and where each case started (the workers announce it, see run_case)
        starts = {}

        def on_start(event):
            _, msg = event
            if isinstance(msg, dict) and msg.get("key") in pending:
                starts[msg["key"]] = (time.monotonic(), msg.get("worker"))

        if limit:
            client.subscribe_topic(START_TOPIC, on_start)
        if started:
            started()
        while len(pending) < window and submit_next() is not None:
            pass
        ac = as_completed(list(pending.values()))
        # poll (not block): a SIGINT only sets a flag, and hung cases must be seen
        last_check = time.monotonic()
        while not ac.is_empty():
            if INTERRUPT.requested:
                break
            if limit and time.monotonic() - last_check > 0.5:
                last_check = time.monotonic()
                _hard_timeouts(client, pending, by_key, starts, limit, record, submit_next, ac)
            if not ac.has_ready():
                time.sleep(0.05)
                continue
            for f in ac.next_batch(block=False):
                c = by_key.pop(f.key, None)
                if c is None:             # already recorded as a timeout
                    continue
                try:
                    outcome = f.result()
                except Exception as exc:      # KilledWorker, CancelledError, ...
                    outcome = _lost(exc)
                pending.pop(f.key, None)
                starts.pop(f.key, None)
                f.release()
                if not record(c, outcome):
                    break
                nxt = submit_next()           # keep the window full, in design order
                if nxt is not None:
                    ac.add(nxt)
    finally:
        if pending and client is not None:      # interrupted: do not leave work queued
            try:
                client.cancel(list(pending.values()))
            except Exception:
                pass
        for o in own:
            try:
                o.close()
            except Exception:
                pass


def _hard_timeouts(client, pending, by_key, starts, limit, record, submit_next, ac):
    """Cases running past limit + grace are stuck inside one FMU call (the run's own check
    at each step would have stopped them): record a timeout row, cancel the task and
    restart its worker, which frees it (a thread cannot be stopped inside a C call)."""
    now = time.monotonic()
    for key, (t0, worker) in list(starts.items()):
        if now - t0 < limit + HARD_TIMEOUT_GRACE or key not in pending:
            continue
        f = pending.pop(key)
        starts.pop(key, None)
        c = by_key.pop(key)
        try:
            client.cancel([f])
        except Exception:
            pass
        if worker:
            try:
                client.restart_workers([worker], raise_for_error=False)
            except Exception:
                pass
        record(c, _timeout_outcome(limit, now - t0, worker))
        nxt = submit_next()
        if nxt is not None:
            ac.add(nxt)


def _check_builds(client, shas, fmus, restart_workers):
    """Refuse (or restart) workers whose process already ran another build of our models."""
    from fmpy import read_model_description

    from orchestrator.sweep.worker import worker_info

    models = {read_model_description(str(fmus[r]), validate=False).coSimulation
              .modelIdentifier: shas[r] for r in ROLES}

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


# ---------------------------------------------------------------- command line
def _kv(text: str, what: str):
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"{what} expects NAME=SPEC, got {text!r}")
    return name.strip(), value.strip()


def _grid_arg(text):
    name, spec = _kv(text, "--grid")
    try:
        return Axis(name, grid_values(name, spec))
    except ConfigurationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _random_arg(text):
    name, spec = _kv(text, "--random")
    try:
        return random_dist(name, spec)
    except ConfigurationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _set_arg(text):
    from orchestrator.sweep.design import parse_scalar

    name, value = _kv(text, "--set")
    return name, parse_scalar(value)


def _case_timeout_arg(text):
    try:
        x = float(text)
    except ValueError:
        x = -1.0
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f"--case-timeout expects seconds >= 0 (0: no limit), "
                                         f"got {text!r}")
    return x


def _workers_arg(text):
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"--workers expects an integer >= 0, got {text!r}")
    return n


EPILOG = """\
parameter names: plant.NAME, controller.NAME, or a NAME that only one FMU has
(K1 is in both: plant.K1 is a joint stiffness, controller.K1 an adaptation gain).
grid specs:   NAME=v1,v2,...   NAME=lo:hi:n   NAME=lo:hi:n:log
random specs: NAME=lo:hi (uniform)   NAME=lo:hi:log   NAME=normal:mean:std   NAME=v1,v2 (choice)
tied parameters take the same value in each case: --grid plant.K1,plant.K2=50:1000:6:log
examples:
  spacerobot sweep --grid m_payload=0:20:5 --grid plant.K1=50:1000:6:log --stop-time 10
  spacerobot sweep --random m_payload=0:20 --random plant.K1=50:1000 --samples 500 --seed 1
  spacerobot sweep study.toml --scheduler tcp://10.0.0.5:8786
A rerun of the same command resumes: cases already in OUT/sweep.csv are not run again.
"""


def register(subparsers):
    from orchestrator.checks import arg, finite_time

    p = subparsers.add_parser(
        "sweep", help="parameter study (grid / Monte Carlo) on Dask: one table of metrics",
        description=textwrap.fill(
            "Run a grid or seeded random design over plant and controller parameters, each "
            "case a co-simulation through the FMUs in Dask worker processes (a local cluster "
            "by default, --scheduler for an existing one). Writes OUT/sweep.csv (inputs, "
            "metrics, status, wall time; appended as cases finish, so an interrupted sweep "
            "resumes), OUT/sweep.json and OUT/plot_METRIC.png.", 79),
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", nargs="?", default=None,
                   help="TOML file with [sweep], [fixed], [grid], [random] tables; command "
                        "line options add to or override it")
    g = p.add_argument_group("design")
    g.add_argument("--grid", type=_grid_arg, action="append", default=[], metavar="NAME=SPEC",
                   help="a grid axis (the cases are the product of all axes)")
    g.add_argument("--random", type=_random_arg, action="append", default=[],
                   metavar="NAME=SPEC", help="a random parameter, drawn --samples times")
    g.add_argument("--samples", type=int, default=None,
                   help="number of random draws (per grid point when there are grid axes)")
    g.add_argument("--seed", type=int, default=None, help="seed of the draws (default 0)")
    g.add_argument("--method", choices=METHODS, default=None,
                   help="mc: independent draws (default); lhs: Latin hypercube")
    g.add_argument("--set", type=_set_arg, action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter held fixed for every case")
    s = p.add_argument_group("simulation of each case")
    s.add_argument("--stop-time", type=arg(finite_time, "--stop-time"), default=None,
                   help="[s] (default 20)")
    s.add_argument("--step", type=arg(finite_time, "--step"), default=None,
                   help="base communication step [s] (default 1e-3)")
    s.add_argument("--plant-step", type=arg(finite_time, "--plant-step"), default=None)
    s.add_argument("--controller-step", type=arg(finite_time, "--controller-step"),
                   default=None)
    s.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default=None)
    s.add_argument("--output-interval", type=arg(finite_time, "--output-interval"),
                   default=None,
                   help="recording interval [s] (default 1e-2)")
    s.add_argument("--t-from", type=arg(finite_time, "--t-from", positive=False),
                   default=None,
                   help="start of the window of the RMS/max metrics [s] (default 2)")
    r = p.add_argument_group("execution and output")
    r.add_argument("--out", default=None, help="output folder (default sweep_results)")
    r.add_argument("--workers", type=_workers_arg, default=None,
                   help="local worker processes, one thread each (default: one per core; "
                        "0: run in this process without Dask)")
    r.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="use an existing Dask cluster, e.g. tcp://host:8786")
    r.add_argument("--restart-workers", action="store_true",
                   help="restart the cluster's workers if one has run another build of the "
                        "FMUs (a worker process keeps the first build's Python code)")
    r.add_argument("--case-timeout", type=_case_timeout_arg, default=None, metavar="SECONDS",
                   help="wall-time limit of one case; a case past it is a 'timeout' row and "
                        "its worker is freed (default: max(60 s, 30 x stop time); 0: none)")
    r.add_argument("--retry-failed", action="store_true",
                   help="rerun the cases of the table whose status is not ok")
    r.add_argument("--overwrite", action="store_true",
                   help="start afresh (the old table is kept as sweep.csv.bak)")
    r.add_argument("--plot", action="append", default=None, metavar="METRIC",
                   help="metric column to plot (repeatable or comma separated; default "
                        f"{','.join(DEFAULT_PLOTS)})")
    r.add_argument("--plot-axes", default=None, metavar="X[,Y]",
                   help="parameters on the plot axes (default: the first two grid axes)")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--parquet", action="store_true", help="also write sweep.parquet (pyarrow)")
    r.add_argument("--dry-run", action="store_true",
                   help="list the cases and columns; run nothing")
    r.add_argument("--plot-only", action="store_true",
                   help="run nothing: rewrite the table and plot what it holds")
    r.add_argument("--no-progress", action="store_true")
    r.add_argument("--build-dir", default=None, help="folder of the FMUs (default build/; "
                                                     "built if missing or stale)")
    p.set_defaults(fn=cmd_sweep)
    return p


def design_from_args(args) -> tuple[Design, dict]:
    if args.config:
        path = Path(args.config)
        if not path.is_file():
            raise ConfigurationError(f"sweep file not found: {path}")
        try:
            import tomllib
        except ImportError:  # Python 3.10
            try:
                import tomli as tomllib
            except ImportError:
                raise ConfigurationError("reading TOML on Python 3.10 needs tomli "
                                         "(pip install tomli)") from None
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigurationError(f"{path}: invalid TOML: {exc}") from None
        design, run = design_from_toml(data)
    else:
        design, run = Design(), {}
    grid = {ax.name: ax for ax in design.grid}
    for ax in args.grid:
        grid[ax.name] = ax
    rnd = {d.name: d for d in design.random}
    for d in args.random:
        rnd[d.name] = d
    design.grid, design.random = list(grid.values()), list(rnd.values())
    for name, value in args.set:
        design.fixed[name] = value
    for attr, val in (("samples", args.samples), ("seed", args.seed), ("method", args.method)):
        if val is not None:
            setattr(design, attr, val)
    st = design.settings
    for attr, val in (("stop_time", args.stop_time), ("base_step", args.step),
                      ("plant_step", args.plant_step), ("controller_step", args.controller_step),
                      ("algorithm", args.algorithm), ("output_interval", args.output_interval),
                      ("t_from", args.t_from)):
        if val is not None:
            setattr(st, attr, val)
    for key in ("out", "workers", "scheduler", "build_dir", "plot_axes"):
        v = getattr(args, key)
        if v is not None:
            run[key] = v
    if args.plot is not None:
        run["plot"] = args.plot
    if args.parquet:
        run["parquet"] = True
    return design, run


def cmd_sweep(args):
    from orchestrator.fmus import DEFAULT_BUILD, ensure_built

    design, run = design_from_args(args)
    if not design.grid and not design.random:
        raise ConfigurationError("nothing to sweep: give --grid NAME=SPEC and/or --random "
                                 "NAME=SPEC, or a TOML file with [grid] / [random] "
                                 "(spacerobot sweep --help)")
    build_dir = Path(run.get("build_dir") or DEFAULT_BUILD)
    if args.build_dir is None and run.get("build_dir") is None:
        paths = ensure_built(build_dir)
    else:
        from orchestrator.cosim.system import fmu_paths

        paths = fmu_paths(build_dir)
    fmus = {r: paths[r] for r in ROLES}
    out = Path(run.get("out") or "sweep_results")
    if not args.dry_run:
        from orchestrator.checks import output_dir

        output_dir(out)
    plots = [] if args.no_plots else _split_list(run.get("plot") or list(DEFAULT_PLOTS))
    axes = _split_list(run.get("plot_axes")) if run.get("plot_axes") else None
    if args.dry_run:
        return _dry_run(design, fmus, out)
    workers = run.get("workers")
    if workers is not None and not (isinstance(workers, int) and workers >= 0):
        raise ConfigurationError(f"workers must be an integer >= 0, got {workers!r}")
    try:
        res = run_sweep(design, fmus, out, scheduler=run.get("scheduler"), workers=workers,
                        retry_failed=args.retry_failed, overwrite=args.overwrite,
                        restart_workers=args.restart_workers,
                        progress=not args.no_progress, plots=plots, plot_axes=axes,
                        parquet=bool(run.get("parquet")), run=not args.plot_only,
                        case_timeout=args.case_timeout)
    except KeyboardInterrupt:
        print(f"\nspacerobot sweep: interrupted; the finished cases are in {out / TABLE}: "
              f"run the same command again to resume", file=sys.stderr)
        return 130
    c = res.counts
    if res.interrupted:
        print(f"spacerobot sweep: interrupted after {res.ran} case(s) of this run; "
              f"{sum(c.values())} of {res.total} are in {res.table} (the interrupted ones are "
              f"not recorded): run the same command again to resume", file=sys.stderr)
        return 130
    print(f"sweep: {res.total} cases ({res.skipped} from an earlier run, {res.ran} run): "
          + ", ".join(f"{c[s]} {s}" for s in STATUSES if c[s]) + f" in {res.wall_time:.1f} s")
    missing = res.total - sum(c.values())
    if missing:
        print(f"sweep: {missing} case(s) have no row yet (--plot-only)")
    print(f"wrote {res.table} and {res.meta}" +
          (f" and {res.parquet}" if res.parquet else ""))
    for pth in res.plots:
        print(f"wrote {pth}")
    return 0


def _split_list(v):
    items = v if isinstance(v, (list, tuple)) else [v]
    return [x.strip() for it in items for x in str(it).split(",") if x.strip()]


def _dry_run(design, fmus, out):
    rd, cs, dup, shas = prepare(design, fmus)
    cols, inputs, mcols = columns_of(rd)
    header, rows = read(Path(out) / TABLE)
    done = {r["case_id"] for r in rows} if header == cols else set()
    print(f"{len(cs)} cases" + (f" ({dup} duplicates dropped)" if dup else "") +
          f", {sum(c.case_id in done for c in cs)} already in {Path(out) / TABLE}")
    print("inputs:  " + ", ".join(inputs))
    print("metrics: " + ", ".join(mcols))
    for c in cs[:10]:
        print(f"  {c.index:5d} {c.case_id} " +
              " ".join(f"{k}={v}" for k, v in c.parameters.items() if k in rd.varied))
    if len(cs) > 10:
        print(f"  ... {len(cs) - 10} more")
    return 0

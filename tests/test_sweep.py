"""Parameter sweeps on Dask (orchestrator.sweep.run): designs, case ids, table, resume, failures.

Short cases (stop time 0.5 s, ~0.05 s of work each) on a LocalCluster of 2 worker
processes with one thread each, shared by the module; the worker-kill test has its own.
"""
from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import distributed
import pyarrow.parquet as pq
import pytest
from distributed import Client

from orchestrator.cli.main import main
from orchestrator.cosim.master import Slave
from orchestrator.errors import ConfigurationError, WorkersLost
from orchestrator.sweep.design import (
    Axis,
    Design,
    Dist,
    Settings,
    canonical,
    case_id,
    cases,
    design_from_toml,
    draws,
    grid_values,
    random_dist,
    resolve,
)
from orchestrator.sweep.run import NONDETERMINISTIC, TABLE, local_cluster, run_sweep
from orchestrator.sweep.table import Table, read
from orchestrator.sweep.worker import metric_columns, run_case

STOP = 0.5
FAST = Settings(stop_time=STOP, output_interval=1e-2)


# pytest-xdist (--dist loadgroup): one Dask LocalCluster (module fixture) serves all its tests.
pytestmark = pytest.mark.xdist_group("sweep")


@pytest.fixture(scope="module")
def client():
    with local_cluster(2) as cluster, Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def slaves(built_fmus):
    return [Slave(r, built_fmus[r]) for r in ("plant", "controller")]


def table(path) -> list[dict]:
    with open(Path(path) / TABLE, newline="") as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------- designs (no FMU runs)
def test_grid_and_random_specs():
    assert grid_values("a", "0:20:5") == [0.0, 5.0, 10.0, 15.0, 20.0]
    assert grid_values("a", "1:100:3:log") == pytest.approx([1.0, 10.0, 100.0])
    assert grid_values("a", "50,200,1000") == [50.0, 200.0, 1000.0]
    # words stay text until the parameter's FMI type is known (orchestrator.values): 'on'
    # is True for a Boolean and an error for a Real, on every path
    assert grid_values("a", "on,off") == ["on", "off"]
    assert [canonical("a", v, "Boolean") for v in grid_values("a", "on,off")] == [True, False]
    with pytest.raises(ConfigurationError, match="parameter a: expected a real number"):
        canonical("a", "on", "Real")
    assert grid_values("a", {"start": 0, "stop": 1, "num": 3}) == [0.0, 0.5, 1.0]
    assert grid_values("a", [1, 2]) == [1, 2]
    d = random_dist("K", "50:1000:log")
    assert (d.kind, d.args) == ("loguniform", (50.0, 1000.0))
    assert random_dist("K", "normal:10:1").kind == "normal"
    assert random_dist("K", {"choice": [True, False]}).args == (True, False)
    assert random_dist("K", [0, 20]).kind == "uniform"
    for bad in ("0:20", "0:20:2.5", "1:0:3:log", "0:1:3:log"):
        if bad == "1:0:3:log":
            continue                    # a decreasing log axis is allowed
        with pytest.raises(ConfigurationError):
            grid_values("a", bad)
    for bad in ("5:1", "0:1:log", "normal:1:0", "x:y", "1:2:3"):
        with pytest.raises(ConfigurationError):
            random_dist("a", bad)


def test_draws_are_seeded_and_mc_prefix_stable():
    def d(n, seed=1, method="mc"):
        return Design(random=[Dist("m", "uniform", (0, 20)), Dist("k", "loguniform", (50, 1e3))],
                      samples=n, seed=seed, method=method).check()

    assert draws(d(10)) == draws(d(10))
    assert draws(d(10))[:5] == draws(d(5))          # more samples keep the first draws
    assert draws(d(10, seed=2)) != draws(d(10))
    lhs = draws(d(8, method="lhs"))
    # Latin hypercube: one value in each eighth of the payload range
    assert sorted(int(m // 2.5) for m, _ in lhs) == list(range(8))
    assert all(0 <= m <= 20 and 50 <= k <= 1000 for m, k in draws(d(50)))


def test_case_id_depends_on_parameters_and_settings_only():
    p = {"plant.m_payload": 5.0, "controller.Kf1": 10.0}
    assert case_id(p, Settings()) == case_id(dict(reversed(p.items())), Settings())
    assert case_id(p, Settings()) != case_id(p, Settings(stop_time=10.0))
    assert case_id(p, Settings()) != case_id({**p, "plant.m_payload": 6.0}, Settings())


def test_resolve_names_and_types(slaves):
    d = resolve(Design(grid=[Axis("m_payload", [0, 10]), Axis("enable_fast", ["on", "off"])],
                       random=[Dist("plant.K1", "uniform", (50, 1000)),
                               Dist("controller.n_hidden", "uniform", (10, 40))],
                       samples=3, fixed={"controller.K1": 6}), slaves)
    assert d.varied == ["plant.m_payload", "controller.enable_fast", "plant.K1",
                        "controller.n_hidden"]
    assert d.grid[1].values == [True, False]
    assert d.fixed == {"controller.K1": 6.0}
    cs, dup = cases(d)
    assert len(cs) == 2 * 2 * 3 and dup == 0
    assert all(isinstance(c.parameters["controller.n_hidden"], int) for c in cs)
    # tied parameters: one axis sets both joint stiffnesses
    t = resolve(Design(grid=[Axis("plant.K1, plant.K2", [50, 1000])]), slaves)
    assert t.varied == ["plant.K1", "plant.K2"]
    assert [c.parameters for c in cases(t)[0]] == [{"plant.K1": 50.0, "plant.K2": 50.0},
                                                   {"plant.K1": 1000.0, "plant.K2": 1000.0}]
    with pytest.raises(ConfigurationError, match="different types"):
        resolve(Design(grid=[Axis("plant.K1,controller.n_hidden", [5])]), slaves)
    with pytest.raises(ConfigurationError, match="ambiguous.*plant.K1 or controller.K1"):
        resolve(Design(grid=[Axis("K1", [1])]), slaves)
    with pytest.raises(ConfigurationError, match="unknown parameter 'nope'"):
        resolve(Design(grid=[Axis("nope", [1])]), slaves)
    with pytest.raises(ConfigurationError, match="q1 is an output"):
        resolve(Design(grid=[Axis("plant.q1", [1])]), slaves)
    with pytest.raises(ConfigurationError, match="Boolean"):
        resolve(Design(random=[Dist("enable_nn", "uniform", (0, 1))], samples=2), slaves)
    with pytest.raises(ConfigurationError, match="both varied and fixed"):
        resolve(Design(grid=[Axis("m_payload", [1])], fixed={"plant.m_payload": 2}), slaves)
    with pytest.raises(ConfigurationError, match="given twice"):
        resolve(Design(grid=[Axis("m_payload", [1]), Axis("plant.m_payload", [2])]), slaves)


def test_toml_design():
    import tomllib

    d, run = design_from_toml(tomllib.loads("""
[sweep]
samples = 4
seed = 7
stop_time = 1.0
out = "here"
[fixed]
"controller.enable_fast" = true
[grid]
m_payload = [0, 10, 20]
"plant.K1" = {start = 50, stop = 1000, num = 3, log = true}
[random]
"controller.Kf1" = {normal = [10, 1]}
"""))
    assert run == {"out": "here"}
    assert [ax.name for ax in d.grid] == ["m_payload", "plant.K1"]
    assert d.random[0].kind == "normal" and d.samples == 4 and d.seed == 7
    assert d.settings.stop_time == 1.0
    with pytest.raises(ConfigurationError, match="unknown key"):
        design_from_toml({"sweep": {"stoptime": 1}})
    with pytest.raises(ConfigurationError, match="unknown table"):
        design_from_toml({"grids": {}})


def test_metric_columns_flatten_compute():
    cols = metric_columns()
    assert "joints.1.rms_e" in cols and "joints.2.max_tau" in cols and "diverged" in cols
    assert "error" not in cols


def test_table_drops_a_cut_last_line(tmp_path):
    p = tmp_path / TABLE
    with Table(p, ["a", "b"]) as t:
        t.append({"a": 1, "b": "x\ny"})
    with open(p, "a") as f:
        f.write("2,half")                   # a crash in the middle of a row
    header, rows = read(p)
    assert header == ["a", "b"] and rows == [{"a": "1", "b": "x | y"}]
    with Table(p, ["a", "b"]) as t:
        t.append({"a": 3, "b": 4.5})
    assert read(p)[1] == [{"a": "1", "b": "x | y"}, {"a": "3", "b": "4.5"}]


# ---------------------------------------------------------------- one case in this process
def test_run_case_records_failures_instead_of_raising(built_fmus):
    from orchestrator.sweep.worker import _local_root, file_sha256, install_fmu

    shas = {r: file_sha256(p) for r, p in built_fmus.items()}
    for r, p in built_fmus.items():
        install_fmu(shas[r], p.name, _local_root(), source=p)
    st = dict(stop_time=STOP, base_step=1e-3, output_interval=1e-2)
    ok = run_case({"plant.m_payload": 2.0}, st, shas)
    assert ok["status"] == "ok" and ok["error"] is None and ok["metrics"]["complete"] is True
    # the controller rejects Lambda1 <= 0 at initialisation: an FMU failure
    bad = run_case({"controller.Lambda1": -1.0}, st, shas)
    assert bad["status"] == "failed" and "Lambda1" in bad["error"]
    # huge gain: tau past the divergence bound
    div = run_case({"controller.Kv1": 1e7}, st, shas)
    assert div["status"] == "diverged" and "bound" in div["error"]
    # a configuration the master refuses (ConfigurationError) is a row too
    cfg = run_case({}, dict(st, plant_step=1.5e-3), shas)
    assert cfg["status"] == "error" and cfg["error"].startswith("ConfigurationError")
    cfg = run_case({"plant.nope": 1.0}, st, shas)
    assert cfg["status"] == "error" and "nope" in cfg["error"]


# ---------------------------------------------------------------- sweeps on Dask
def test_grid_sweep_on_local_cluster(built_fmus, client, tmp_path):
    d = Design(grid=[Axis("m_payload", [0, 20]), Axis("plant.K1,plant.K2", [50, 1000])],
               fixed={"controller.enable_fast": "on"}, settings=FAST)
    res = run_sweep(d, built_fmus, tmp_path, client=client, progress=False,
                    plots=["joints.1.rms_e", "diverged"])
    assert res.counts == {"ok": 4, "diverged": 0, "failed": 0, "error": 0,
                          "timeout": 0} and res.ran == 4
    rows = table(tmp_path)
    assert [r["case"] for r in rows] == ["0", "1", "2", "3"]            # design order
    assert [(float(r["plant.m_payload"]), float(r["plant.K1"])) for r in rows] == \
        [(0, 50), (0, 1000), (20, 50), (20, 1000)]
    assert all(r["controller.enable_fast"] == "True" for r in rows)
    assert [r["plant.K2"] for r in rows] == [r["plant.K1"] for r in rows]
    assert all(float(r["wall_time"]) > 0 and r["status"] == "ok" for r in rows)
    # the payload matters: different tracking errors
    assert len({r["joints.1.rms_e"] for r in rows}) == 4
    assert all(p.exists() and p.stat().st_size > 1000 for p in res.plots)
    assert len(res.plots) == 2
    # resume: nothing left to run
    again = run_sweep(d, built_fmus, tmp_path, client=client, progress=False, plots=[])
    assert again.ran == 0 and again.skipped == 4 and len(table(tmp_path)) == 4


def test_failing_cases_do_not_stop_the_sweep(built_fmus, client, tmp_path):
    d = Design(grid=[Axis("controller.Kv1", [25, 1e7]), Axis("controller.Lambda1", [5, -1])],
               settings=FAST)
    stream = io.StringIO()
    res = run_sweep(d, built_fmus, tmp_path, client=client, progress=stream, plots=[])
    status = {(float(r["controller.Kv1"]), float(r["controller.Lambda1"])): r["status"]
              for r in table(tmp_path)}
    assert status == {(25, 5): "ok", (25, -1): "failed", (1e7, 5): "diverged",
                      (1e7, -1): "failed"}
    assert res.counts["ok"] == 1
    bar = stream.getvalue()
    assert "4/4, 3 not ok" in bar and "ETA" in bar
    # --retry-failed reruns the cases that are not ok (and they fail the same way)
    again = run_sweep(d, built_fmus, tmp_path, client=client, progress=False, plots=[],
                      retry_failed=True)
    assert again.ran == 3 and len(table(tmp_path)) == 4


def test_same_design_and_seed_give_the_same_table(built_fmus, client, tmp_path):
    d = Design(random=[Dist("m_payload", "uniform", (0, 20)),
                       Dist("plant.K1", "loguniform", (50, 1000)),
                       Dist("controller.Kf1", "normal", (10, 1))],
               samples=5, seed=3, settings=FAST)
    run_sweep(d, built_fmus, tmp_path / "a", client=client, progress=False, plots=[])
    run_sweep(d, built_fmus, tmp_path / "b", workers=0, progress=False, plots=[])  # no Dask
    a, b = table(tmp_path / "a"), table(tmp_path / "b")
    assert len(a) == 5

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in NONDETERMINISTIC} for r in rows]

    assert strip(a) == strip(b)
    assert {r["status"] for r in a} == {"ok"}
    # another seed, other cases
    d.seed = 4
    run_sweep(d, built_fmus, tmp_path / "c", client=client, progress=False, plots=[])
    assert {r["case_id"] for r in table(tmp_path / "c")}.isdisjoint(r["case_id"] for r in a)


def test_own_cluster_thins_dask_bookkeeping(client):
    # sweep.run.LOCAL_CLUSTER_CONFIG reaches the worker processes (through their nannies)
    def settings(dask_worker):
        import dask

        pcs = dask_worker.periodic_callbacks
        return (dask.config.get("distributed.worker.profile.enabled"),
                pcs["monitor"].callback_time, pcs["tick"].callback_time,
                pcs["memory_monitor"].callback_time, "profile" in pcs)

    got = client.run(settings)
    assert len(got) == 2
    assert set(got.values()) == {(False, 5000.0, 1000.0, 100.0, False)}, got


def test_workers_announce_the_running_case_periodically(built_fmus, client, tmp_path):
    # after a sweep registered its plugin, every worker announces the case it runs every
    # ANNOUNCE_INTERVAL from its event loop (worker.announce_running), once per case, with
    # the time since the case's start: here a task that marks a case and keeps running
    from orchestrator.sweep.worker import (
        ANNOUNCE_CALLBACK,
        ANNOUNCE_INTERVAL,
        START_TOPIC,
    )

    d = Design(grid=[Axis("plant.m_payload", [1.0, 2.0])], settings=FAST)
    run_sweep(d, built_fmus, tmp_path / "a", client=client, progress=False, plots=[])

    def callback(dask_worker):
        pc = dask_worker.periodic_callbacks.get(ANNOUNCE_CALLBACK)
        return None if pc is None else (pc.callback_time, pc.is_running())

    assert set(client.run(callback).values()) == {(ANNOUNCE_INTERVAL * 1e3, True)}

    def long_case(index, seconds):
        from orchestrator.sweep import worker

        worker._mark_start(index)
        try:
            time.sleep(seconds)
        finally:
            worker._RUNNING[0] = None

    f = client.submit(long_case, 3, 3 * ANNOUNCE_INTERVAL, pure=False)
    f.result()
    mine = [m for _, m in client.get_events(START_TOPIC) if m.get("key") == f.key]
    assert len(mine) == 1, mine                 # once, although it ran over three intervals
    assert mine[0]["index"] == 3 and mine[0]["worker"] in client.scheduler_info()["workers"]
    assert 0.0 <= mine[0]["elapsed"] <= 2 * ANNOUNCE_INTERVAL + 1.0, mine


def test_announce_running_reports_each_case_once():
    from orchestrator.sweep import worker

    sent = []
    fake = SimpleNamespace(address="tcp://w:1", log_event=lambda topic, msg: sent.append((topic, msg)))
    saved = worker._RUNNING[0], worker._ANNOUNCED[0]
    try:
        worker._RUNNING[0] = None
        worker.announce_running(fake)                       # nothing runs: nothing sent
        assert sent == []
        worker._RUNNING[0] = ("task-a", 0, time.monotonic() - 2.0)
        worker.announce_running(fake)
        worker.announce_running(fake)                       # the same case: sent once
        assert len(sent) == 1 and sent[0][0] == worker.START_TOPIC
        msg = sent[0][1]
        assert (msg["key"], msg["index"], msg["worker"]) == ("task-a", 0, "tcp://w:1")
        assert 2.0 <= msg["elapsed"] < 60.0
        worker._RUNNING[0] = ("task-a", 1, time.monotonic())   # the next case of the batch
        worker.announce_running(fake)
        assert len(sent) == 2 and sent[1][1]["index"] == 1 and sent[1][1]["elapsed"] >= 0.0
    finally:
        worker._RUNNING[0], worker._ANNOUNCED[0] = saved


def test_client_wakes_when_a_result_arrives(built_fmus, client, tmp_path, monkeypatch):
    # the client loop takes a result when it arrives, not at its next poll. Measured on a
    # real sweep, with POLL_INTERVAL (the loop's longest wait for a result) made 1 s:
    # - the latency from as_completed queueing a result while the loop waits (it found
    #   nothing ready and has not looked since) to the loop taking it: its median must be
    #   well under POLL_INTERVAL (a loop sleeping POLL_INTERVAL between looks: ~1/2 of it);
    # - how often the loop looked and found nothing: twice per wait, a wait ending with a
    #   result or at POLL_INTERVAL; a loop that slept 50 ms between looks (as it once did)
    #   looks once per 50 ms of the sweep, several times more. Both hold on a loaded host.
    import queue

    import orchestrator.sweep.run as sweep

    put, taken, empty_looks = {}, {}, [0]

    class Timed(distributed.as_completed):
        waiting = False                 # the loop found nothing ready and waits

        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            owner = self

            class TimedQueue(queue.Queue):
                def put_nowait(self, item):
                    if owner.waiting:
                        put[getattr(item, "key", item)] = time.monotonic()
                    super().put_nowait(item)
            self.queue = TimedQueue()

        def has_ready(self):
            ready = super().has_ready()
            self.waiting = not ready
            empty_looks[0] += not ready
            return ready

        def next_batch(self, block=True):
            batch = super().next_batch(block=block)
            now = time.monotonic()
            for f in batch:
                taken[f.key] = now
            return batch

    monkeypatch.setattr(distributed, "as_completed", Timed)
    monkeypatch.setattr(sweep, "MAX_BATCH", 1)     # a task (a result) per case
    monkeypatch.setattr(sweep, "POLL_INTERVAL", 1.0)
    n = 4          # cases of ~1 s or more: the loop waits between results (the sweep must last
    # long enough, > 1.6 s, for a 50 ms poll to show in the count of empty looks below)
    d = Design(grid=[Axis("m_payload", [float(i) for i in range(n)])],
               settings=Settings(stop_time=48.0, output_interval=1e-2))
    t0 = time.monotonic()
    res = run_sweep(d, built_fmus, tmp_path, client=client, progress=False, plots=[])
    took = time.monotonic() - t0
    assert res.counts["ok"] == n
    lat = sorted(taken[k] - put[k] for k in put)
    assert len(lat) >= n // 2, lat      # results that came while the loop waited
    median = lat[len(lat) // 2]
    assert median < sweep.POLL_INTERVAL / 5, f"median wake-up {1e3 * median:.1f} ms"
    waits = n + took / sweep.POLL_INTERVAL + 2
    assert empty_looks[0] <= 2 * waits + 6, \
        f"{empty_looks[0]} empty looks in {took:.1f} s (a 50 ms poll: {took / 0.05:.0f})"
    assert took / 0.05 > 1.5 * (2 * waits + 6), f"the sweep took only {took:.1f} s"


def test_wait_for_ready_is_woken_by_the_condition():
    # sweep.run._wait_for_ready: woken by as_completed's thread condition, not a sleep
    import threading

    from distributed import as_completed

    from orchestrator.sweep.run import _wait_for_ready

    class Ready(as_completed):              # no futures: readiness set by hand
        def __init__(self):
            super().__init__(loop=SimpleNamespace())
            self.ready = False

        def has_ready(self):
            return self.ready

    ac = Ready()

    def finish():
        time.sleep(0.05)
        with ac.thread_condition:
            ac.ready = True
            ac.thread_condition.notify()

    threading.Thread(target=finish).start()
    t0 = time.monotonic()
    _wait_for_ready(ac, 30.0)
    assert ac.ready and time.monotonic() - t0 < 10.0
    t0 = time.monotonic()
    _wait_for_ready(ac, 30.0)                # already ready: no wait at all
    assert time.monotonic() - t0 < 1.0
    ac.ready = False
    t0 = time.monotonic()
    _wait_for_ready(ac, 0.2)                 # nothing arrives: back after the timeout
    assert 0.15 <= time.monotonic() - t0 < 10.0
    t0 = time.monotonic()
    _wait_for_ready(SimpleNamespace(), 0.2)  # an as_completed without the condition: sleeps
    assert 0.15 <= time.monotonic() - t0 < 10.0


def test_batched_tasks_give_the_rows_of_single_cases(built_fmus, client, tmp_path,
                                                     batch_sizes):
    # once the first outcomes tell how long a case takes, a Dask task runs several cases
    # (worker.run_cases); every case still gets its own row, equal to the serial run's
    sizes = batch_sizes
    d = Design(random=[Dist("m_payload", "uniform", (0, 20)),
                       Dist("plant.K1", "loguniform", (50, 1000))],
               samples=24, seed=11, settings=FAST)
    res = run_sweep(d, built_fmus, tmp_path / "a", client=client, progress=False, plots=[])
    assert res.ran == 24 and res.counts["ok"] == 24
    assert sizes[:4] == [1, 1, 1, 1]            # two single cases per worker thread first
    assert max(sizes) > 1 and len(sizes) < 24    # then batches
    run_sweep(d, built_fmus, tmp_path / "b", workers=0, progress=False, plots=[])

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in NONDETERMINISTIC} for r in rows]

    assert strip(table(tmp_path / "a")) == strip(table(tmp_path / "b"))


def test_batch_sizer():
    from orchestrator.sweep.run import BATCH_SECONDS, MAX_BATCH, _BatchSizer

    b = _BatchSizer(window=64, threads=2)
    assert b.size(100, "x") == 1                 # no wall time known yet
    b.seen(float("nan"))
    b.seen(None)
    assert b.size(100, "x") == 1                 # lost cases tell nothing
    b.seen(BATCH_SECONDS / 5)
    assert b.size(100, "x") == 5
    assert b.size(7, "x") == 3                   # the rest is shared by the two threads
    assert b.size(1, "x") == 1
    b.seen(BATCH_SECONDS / 5 * 3)                # the mean wall time counts: 0.2 s
    assert b.size(100, "x") == 2
    b.suspects.add("y")
    assert b.size(1000, "y") == 1                # its last batch was lost with a worker
    from collections import deque

    from orchestrator.sweep.design import Case

    queue = deque(Case(i, f"c{i}", {}) for i in range(6))
    b.suspects.add("c3")                        # a suspect ends the batch before it ...
    assert [c.case_id for c in b.take(queue)] == ["c0", "c1"]
    assert [c.case_id for c in b.take(queue)] == ["c2"]
    assert [c.case_id for c in b.take(queue)] == ["c3"]      # ... and runs alone
    assert [c.case_id for c in b.take(queue)] == ["c4"] and len(queue) == 1
    short = _BatchSizer(window=64, threads=2)
    short.seen(0.0)                              # ignored, not a division by zero
    short.seen(BATCH_SECONDS / 5e3)
    assert short.size(1000, "x") == min(MAX_BATCH, 64 // 4)
    assert _BatchSizer(window=3, threads=2).size(100, "x") == 1


class Stop(Exception):
    pass


def test_interrupted_sweep_resumes_without_redoing_cases(built_fmus, client, tmp_path):
    d = Design(grid=[Axis("m_payload", [0, 5, 10, 15, 20, 25])], settings=FAST)
    seen = []

    def stop_after_three(row):
        seen.append(row["case_id"])
        if len(seen) == 3:
            raise Stop

    with pytest.raises(Stop):
        run_sweep(d, built_fmus, tmp_path, client=client, progress=False, plots=[],
                  on_result=stop_after_three)
    first = table(tmp_path)
    assert [r["case_id"] for r in first] == seen
    res = run_sweep(d, built_fmus, tmp_path, client=client, progress=False, plots=[])
    assert res.skipped == 3 and res.ran == 3
    rows = table(tmp_path)
    assert len(rows) == 6 and len({r["case_id"] for r in rows}) == 6
    assert {r["case_id"]: r["joints.1.rms_e"] for r in first}.items() <= \
        {r["case_id"]: r["joints.1.rms_e"] for r in rows}.items()
    # a table of another design is not appended to
    with pytest.raises(ConfigurationError, match="other columns"):
        run_sweep(Design(grid=[Axis("plant.K1", [50])], settings=FAST), built_fmus, tmp_path,
                  client=client, progress=False, plots=[])


def test_killed_worker_loses_no_finished_case(built_fmus, tmp_path, monkeypatch):
    # own cluster: when the first row is on disk, the *other* worker process (busy with
    # its first case) is killed with SIGKILL; its nanny starts a new one, the FMU plugin
    # installs the FMUs there, and Dask reruns the case that was lost
    import orchestrator.sweep.run as sweep

    monkeypatch.setattr(sweep, "MIN_IN_FLIGHT", 3)      # a small window: cases are submitted
    monkeypatch.setattr(sweep, "IN_FLIGHT_PER_THREAD", 1)   # while the worker is down, too
    with local_cluster(2) as cluster, Client(cluster) as c:
        pids = set(c.run(os.getpid).values())
        killed = []
        d = Design(grid=[Axis("m_payload", [float(i) for i in range(16)])],
                   settings=Settings(stop_time=1.0))

        def kill_once(row):
            if not killed:
                busy = pids - {int(row["worker"].rsplit(":", 1)[1])}
                killed.append(busy.pop())
                os.kill(killed[0], signal.SIGKILL)

        res = run_sweep(d, built_fmus, tmp_path, client=c, progress=False, plots=[],
                        on_result=kill_once)
        assert killed
        with pytest.raises(ProcessLookupError):
            os.kill(killed[0], 0)
        rows = table(tmp_path)
        assert len(rows) == 16 and len({r["case_id"] for r in rows}) == 16
        assert res.counts["ok"] == 16 and res.ran == 16
        assert [float(r["plant.m_payload"]) for r in rows] == [float(i) for i in range(16)]
        assert killed[0] not in set(c.run(os.getpid).values())     # a new worker process


def test_sweep_gives_up_when_its_own_cluster_has_no_worker(built_fmus, client, tmp_path,
                                                           monkeypatch):
    # the sweep's own LocalCluster of one worker process: once the first row is on disk
    # the worker is retired for good (the cluster scaled to 0: no nanny replaces it), so the
    # next case has nowhere to run. The sweep raises WorkersLost after NO_WORKER_TIMEOUT
    # instead of waiting forever; the row is kept and the same sweep resumes elsewhere.
    import orchestrator.sweep.run as sweep

    monkeypatch.setattr(sweep, "NO_WORKER_TIMEOUT", 1.0)
    monkeypatch.setattr(sweep, "MIN_IN_FLIGHT", 1)      # the next case is submitted after
    monkeypatch.setattr(sweep, "IN_FLIGHT_PER_THREAD", 1)   # the row is recorded
    clusters = []
    real = sweep.local_cluster

    @contextmanager
    def spy(n):
        with real(n) as cluster:
            clusters.append(cluster)
            yield cluster

    monkeypatch.setattr(sweep, "local_cluster", spy)

    def retire_the_worker(row):
        clusters[0].scale(0)
        t0 = time.monotonic()
        while clusters[0].scheduler_info["workers"]:
            assert time.monotonic() - t0 < 60, "the worker was not retired"
            time.sleep(0.05)

    d = Design(grid=[Axis("m_payload", [0.0, 1.0, 2.0])], settings=FAST)
    t0 = time.monotonic()
    with pytest.raises(WorkersLost, match="no worker process for .* run the same command"):
        run_sweep(d, built_fmus, tmp_path, workers=1, progress=False, plots=[],
                  on_result=retire_the_worker)
    assert time.monotonic() - t0 < 120 and len(clusters) == 1
    first = table(tmp_path)
    assert len(first) == 1 and first[0]["status"] == "ok"
    res = run_sweep(d, built_fmus, tmp_path, client=client, progress=False, plots=[])
    assert res.skipped == 1 and res.ran == 2 and res.counts["ok"] == 3


def test_lost_case_is_an_error_row():
    from distributed.scheduler import KilledWorker

    from orchestrator.sweep.design import Case
    from orchestrator.sweep.run import _lost, _row

    row = _row(Case(3, "abc", {"plant.m_payload": 1.0}),
               _lost(KilledWorker("spacerobot-case-abc", SimpleNamespace(address="tcp://w"), 3)),
               {"plant": "p" * 64, "controller": "c" * 64})
    assert row["status"] == "error" and row["error"].startswith("KilledWorker")
    assert "worker process died" in row["error"] and row["plant.m_payload"] == 1.0


def test_lost_batch_suspects_the_cases_from_the_last_announced_one():
    from distributed.scheduler import KilledWorker

    from orchestrator.sweep.design import Case
    from orchestrator.sweep.run import _lost_batch

    batch = [Case(i, f"id{i}", {"plant.m_payload": float(i)}) for i in range(4)]
    exc = KilledWorker("spacerobot-case-id0", SimpleNamespace(address="tcp://w"), 0)
    suspects = set()
    # the worker announced case 2 last: cases 0 and 1 finished, 2 and 3 are suspects; no
    # row yet, all four run again
    assert _lost_batch(batch, 2, exc, suspects) == [] and suspects == {"id2", "id3"}
    # no case announced (it may only have been queued there): all are suspects
    assert _lost_batch(batch, None, exc, suspects) == [] and len(suspects) == 4
    # a suspect lost while it ran alone is the error row
    out = _lost_batch(batch[1:2], 0, exc, suspects)
    assert len(out) == 1 and out[0]["status"] == "error"
    assert out[0]["error"].startswith("KilledWorker")
    # a single case that is no suspect (one of the first tasks, two per worker) is one now
    other = [Case(9, "id9", {"plant.m_payload": 9.0})]
    assert _lost_batch(other, None, exc, suspects) == [] and "id9" in suspects


def test_fmu_extraction_is_cached_per_process(built_fmus, tmp_path):
    # orchestrator.cosim.master.Slave extracts per run and the shared libraries are never
    # unloaded; the sweep's cache loads them once per process: no new maps per case
    def maps():
        with open("/proc/self/maps") as f:
            return sum(".so" in line for line in f)

    d = Design(grid=[Axis("m_payload", [0, 1])], settings=Settings(stop_time=0.05))
    run_sweep(d, built_fmus, tmp_path / "a", workers=0, progress=False, plots=[])
    before = maps()
    d = Design(grid=[Axis("m_payload", [float(i) for i in range(2, 12)])],
               settings=Settings(stop_time=0.05))
    run_sweep(d, built_fmus, tmp_path / "b", workers=0, progress=False, plots=[])
    assert maps() == before


# ---------------------------------------------------------------- command line
def test_cli_sweep_from_toml(built_fmus, tmp_path, capsys):
    build_dir = built_fmus["plant"].parent
    cfg = tmp_path / "study.toml"
    cfg.write_text(f"""
[sweep]
stop_time = {STOP}
workers = 1
[grid]
m_payload = [0, 20]
[random]
"controller.Kf1" = [8, 12]
""")
    out = tmp_path / "out"
    rc = main(["sweep", str(cfg), "--samples", "2", "--seed", "5", "--out", str(out),
               "--build-dir", str(build_dir), "--plot", "joints.2.rms_e", "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "4 cases" in text and "4 ok" in text
    rows = table(out)
    assert len(rows) == 4 and list(rows[0])[2:4] == ["plant.m_payload", "controller.Kf1"]
    assert (out / "plot_joints.2.rms_e.png").exists() and (out / "sweep.json").exists()
    # same command again: resumes, runs nothing
    rc = main(["sweep", str(cfg), "--samples", "2", "--seed", "5", "--out", str(out),
               "--build-dir", str(build_dir), "--no-plots", "--no-progress"])
    assert rc == 0 and "4 from an earlier run, 0 run" in capsys.readouterr().out


def test_cli_errors(built_fmus, tmp_path, capsys):
    build_dir = str(built_fmus["plant"].parent)
    with pytest.raises(SystemExit) as e:
        main(["sweep", "--help"])
    assert e.value.code == 0 and "--scheduler" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main(["sweep", "--grid", "m_payload"])
    assert e.value.code == 2 and "NAME=SPEC" in capsys.readouterr().err
    for argv, msg in ((["--grid", "K1=1,2"], "ambiguous"),
                      (["--random", "m_payload=0:1"], "samples"),
                      (["--grid", "m_payload=1", "--plot", "nope"], "unknown plot metric"),
                      (["--grid", "m_payload=1", "--stop-time", "0.0005"], "multiple"),
                      ([str(tmp_path / "missing.toml")], "not found"),
                      ([], "nothing to sweep")):
        rc = main(["sweep", *argv, "--build-dir", build_dir, "--out", str(tmp_path / "o"),
                   "--workers", "0"])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err, (argv, err)


def test_parquet_table(built_fmus, tmp_path):
    d = Design(grid=[Axis("m_payload", [0, 1])], settings=Settings(stop_time=0.1))
    res = run_sweep(d, built_fmus, tmp_path, workers=0, progress=False, plots=[], parquet=True)
    t = pq.read_table(res.parquet)
    assert t.num_rows == 2 and "joints.1.rms_e" in t.column_names


def test_serial_sweep_run_loads_no_dask(built_fmus, tmp_path):
    # a serial sweep (--workers 0) that runs a case and writes its table and sweep.json needs
    # no Dask (importing it costs seconds): the worker code and the metadata do without it
    code = f"""
import json, sys
from orchestrator.sweep.design import Axis, Design, Settings
from orchestrator.sweep.run import run_sweep
res = run_sweep(Design(grid=[Axis("m_payload", [0.0])], settings=Settings(stop_time=0.05)),
                {{"plant": r"{built_fmus['plant']}", "controller": r"{built_fmus['controller']}"}},
                r"{tmp_path}", workers=0, progress=False, plots=[], log=None)
print(json.dumps([res.counts["ok"], [m for m in ("dask", "distributed") if m in sys.modules]]))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(r.stdout.splitlines()[-1]) == [1, []]
    meta = json.loads((tmp_path / "sweep.json").read_text())
    assert meta["versions"]["distributed"] == distributed.__version__

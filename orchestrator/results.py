"""Writing and reading run results: a CSV with units in the header and a JSON to rerun it."""
from __future__ import annotations

import csv
import json
import platform
import sys
from importlib import metadata
from pathlib import Path

import numpy as np

from orchestrator.master import Result

PACKAGES = ("spacerobot", "fmpy", "pythonfmu", "numpy", "matplotlib")


def package_versions() -> dict:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for p in PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    return out


def write_result(result: Result, out_dir, name: str = "result", extra: dict | None = None) -> dict:
    """Write ``<name>.csv`` and ``<name>.json`` into out_dir; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / f"{name}.csv", out / f"{name}.json"
    cols = list(result.data)
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time [s]"] + [f"{c} [{result.units.get(c, '')}]" for c in cols])
        arr = np.column_stack([result.time] + [result.data[c] for c in cols])
        for row in arr:
            w.writerow([repr(float(x)) for x in row])
    meta = dict(result.meta)
    meta.update(complete=result.complete, status=result.status, error=result.error,
                diverged=result.diverged,
                wall_time_s=result.wall_time, samples=len(result.time),
                versions=package_versions(), csv=csv_path.name)
    if extra:
        meta.update(extra)
    json_path.write_text(json.dumps(meta, indent=2, default=_jsonable))
    return {"csv": csv_path, "json": json_path}


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x)}")


def read_result(csv_path) -> Result:
    """Read a CSV written by :func:`write_result` (and its JSON beside it, if present)."""
    csv_path = Path(csv_path)
    if csv_path.is_dir():
        cands = sorted(csv_path.glob("*.csv"))
        if not cands:
            raise FileNotFoundError(f"no result CSV in {csv_path}")
        csv_path = cands[0]
    with open(csv_path, newline="") as f:
        header = next(csv.reader(f))
    arr = np.loadtxt(csv_path, delimiter=",", skiprows=1, ndmin=2)
    names, units = [], {}
    for h in header[1:]:
        n, _, u = h.partition(" [")
        names.append(n)
        units[n] = u.rstrip("]")
    meta = {}
    jp = csv_path.with_suffix(".json")
    if jp.exists():
        meta = json.loads(jp.read_text())
    return Result(time=arr[:, 0], data={n: arr[:, i + 1] for i, n in enumerate(names)},
                  units=units, complete=meta.get("complete", True), error=meta.get("error"),
                  diverged=meta.get("diverged"), wall_time=meta.get("wall_time_s", 0.0),
                  meta=meta, stop_reason=meta.get("status") if meta.get("status") in
                  ("interrupted", "timeout") else None)

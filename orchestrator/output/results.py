"""Writing and reading run results: a CSV with units in the header and a JSON to rerun it."""
from __future__ import annotations

import csv
import functools
import io
import json
import platform
import sys
from importlib import metadata
from pathlib import Path

import numpy as np

from orchestrator.checks import writing
from orchestrator.cosim.result import Result
from orchestrator.errors import ConfigurationError

PACKAGES = ("spacerobot", "fmpy", "pythonfmu", "numpy", "matplotlib")


@functools.lru_cache(maxsize=1)
def _versions() -> tuple:
    """(name, version) of this Python, the platform and :data:`PACKAGES`: read once per
    process (each case of a paper run records them)."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for p in PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    return tuple(out.items())


def package_versions() -> dict:
    """{"python", "platform", and each of :data:`PACKAGES`: its version or None}."""
    return dict(_versions())


def write_result(result: Result, out_dir, name: str = "result", extra: dict | None = None) -> dict:
    """Write ``<name>.csv`` and ``<name>.json`` into out_dir; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / f"{name}.csv", out / f"{name}.json"
    cols = list(result.data)
    with writing(csv_path), open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time [s]"] + [f"{c} [{result.units.get(c, '')}]" for c in cols])
        arr = np.column_stack([result.time] + [result.data[c] for c in cols])
        # the rows as csv.writer writes them (a float's repr never needs quoting), in one go
        f.writelines(",".join(map(repr, row)) + "\r\n" for row in arr.tolist())
    meta = dict(result.meta)
    meta.update(complete=result.complete, status=result.status, error=result.error,
                diverged=result.diverged,
                wall_time_s=result.wall_time, samples=len(result.time),
                versions=package_versions(), csv=csv_path.name)
    if extra:
        meta.update(extra)
    with writing(json_path):
        json_path.write_text(json.dumps(meta, indent=2, default=_jsonable))
    return {"csv": csv_path, "json": json_path}


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x)}")


def read_result(csv_path) -> Result:
    """Read a CSV written by :func:`write_result` (and its JSON beside it, if present).

    ConfigurationError, naming the file and the line, for anything that is not such a
    CSV: a folder without one or with more than one (the message names them: which one
    is not guessed), an empty or binary file, a header without data rows, a
    row with the wrong number of values (a truncated file) or a non-number."""
    csv_path = Path(csv_path)
    if csv_path.is_dir():
        cands = sorted(csv_path.glob("*.csv"))
        if not cands:
            raise ConfigurationError(f"no result CSV in {csv_path}")
        if len(cands) > 1:
            shown = ", ".join(str(c) for c in cands[:5]) + (", ..." if len(cands) > 5 else "")
            raise ConfigurationError(f"{csv_path} holds {len(cands)} CSV files ({shown}): "
                                     f"give the one to read")
        csv_path = cands[0]
    if not csv_path.is_file():
        raise ConfigurationError(f"{csv_path}: no such file")
    try:
        text = csv_path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigurationError(f"{csv_path} is not a result CSV (not text)") from None
    lines = list(csv.reader(io.StringIO(text, newline="")))
    if not lines:
        raise ConfigurationError(f"{csv_path} is empty")
    header = lines[0]
    if not header or not header[0].startswith("time"):
        raise ConfigurationError(f"{csv_path} is not a result CSV (its first column is not "
                                 f"'time [s]')")
    rows = lines[1:]
    if not rows:
        raise ConfigurationError(f"{csv_path} has a header but no data rows")
    width = len(header)
    for k, row in enumerate(rows, start=2):
        if len(row) != width:
            raise ConfigurationError(f"{csv_path} line {k} has {len(row)} values, expected "
                                     f"{width}: the file is truncated or corrupt")
    try:
        arr = np.array(rows, dtype=float).reshape(len(rows), width)
    except ValueError:
        bad = next(k for k, row in enumerate(rows, start=2) if not _numbers(row))
        raise ConfigurationError(f"{csv_path} line {bad} holds a value that is not a "
                                 f"number") from None
    names, units = [], {}
    for h in header[1:]:
        n, _, u = h.partition(" [")
        names.append(n)
        units[n] = u.rstrip("]")
    meta = {}
    jp = csv_path.with_suffix(".json")
    if jp.is_file():
        try:
            meta = json.loads(jp.read_text())
        except (ValueError, UnicodeDecodeError) as exc:
            raise ConfigurationError(f"{jp}: not valid JSON ({exc}); move it away to read "
                                     f"the CSV alone") from None
    return Result(time=arr[:, 0], data={n: arr[:, i + 1] for i, n in enumerate(names)},
                  units=units, complete=meta.get("complete", True), error=meta.get("error"),
                  diverged=meta.get("diverged"), wall_time=meta.get("wall_time_s", 0.0),
                  meta=meta, stop_reason=meta.get("status") if meta.get("status") in
                  ("interrupted", "timeout") else None)


def _numbers(row) -> bool:
    try:
        [float(x) for x in row]
        return True
    except ValueError:
        return False

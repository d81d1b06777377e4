"""The sweep table: one CSV row per finished case, appended and flushed as cases finish.

Crash safety: each row is written whole, flushed and fsync'ed before the next result is
taken; a row cut by a crash of the writing process (no final newline) is dropped when
the table is opened again. The final rewrite (rows in design order) goes to a temporary
file that replaces the table atomically. Error texts are kept on one line.
"""
from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

from orchestrator.errors import ConfigurationError


def fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if hasattr(v, "item"):          # numpy scalar
        return fmt(v.item())
    return " | ".join(str(v).splitlines())


def to_float(s: str) -> float:
    if s in ("", None):
        return math.nan
    if s == "True":
        return 1.0
    if s == "False":
        return 0.0
    try:
        return float(s)
    except ValueError:
        return math.nan


def read(path) -> tuple[list[str], list[dict]]:
    """(header, rows as dicts of strings); a cut last line is ignored."""
    path = Path(path)
    if not path.exists():
        return [], []
    if not path.is_file():          # a folder, a device (/dev/zero reads forever), a FIFO
        raise ConfigurationError(f"{path} is not a regular file, not a sweep table")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigurationError(f"{path} is not a sweep table (not UTF-8 text: byte "
                                 f"{exc.start}); use another --out, or --overwrite to start "
                                 f"afresh (the old file is kept as {path.name}.bak)") from None
    if not text:
        return [], []
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    try:
        r = csv.reader(io.StringIO(text, newline=""))
        header = next(r, [])
        rows = [dict(zip(header, line)) for line in r if len(line) == len(header)]
    except csv.Error as exc:
        raise ConfigurationError(f"{path} is not a sweep table ({exc}); use another --out, "
                                 f"or --overwrite to start afresh") from None
    return header, rows


class Table:
    """Append-only CSV with a fixed header."""

    def __init__(self, path, columns: list[str]):
        self.path = Path(path)
        self.columns = list(columns)
        self._f = None

    def open(self):
        """Open for appending; write the header if the file is new; drop a cut last line."""
        from orchestrator.checks import writing

        self.path.parent.mkdir(parents=True, exist_ok=True)
        with writing(self.path):
            return self._open()

    def _open(self):
        if self.path.exists() and self.path.stat().st_size:
            with open(self.path, "rb+") as f:
                data = f.read()
                if not data.endswith(b"\n"):
                    f.truncate(data.rfind(b"\n") + 1)
            self._f = open(self.path, "a", newline="")
        else:
            self._f = open(self.path, "w", newline="")
            csv.writer(self._f).writerow(self.columns)
            self._sync()
        self._w = csv.writer(self._f)
        return self

    def append(self, row: dict):
        from orchestrator.checks import writing

        with writing(self.path):
            self._w.writerow([fmt(row.get(c)) for c in self.columns])
            self._sync()

    def _sync(self):
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self):
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()


def rewrite(path, header: list[str], rows: list[dict]):
    """Replace the table by ``rows`` (dicts of strings) atomically."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    from orchestrator.checks import writing

    with writing(tmp), open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([r.get(c, "") for c in header])
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_parquet(csv_path, parquet_path) -> Path | None:
    """The table as Parquet when pyarrow is installed; None otherwise."""
    try:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq
    except ImportError:
        return None
    header, _ = read(csv_path)
    # error and worker are text; keep every column's type as pyarrow infers it otherwise
    opts = pacsv.ConvertOptions(column_types={c: "string" for c in header
                                              if c in ("case_id", "error", "worker", "status")
                                              or c.endswith("_sha256")},
                                strings_can_be_null=True)
    table = pacsv.read_csv(str(csv_path), convert_options=opts)
    pq.write_table(table, str(parquet_path))
    return Path(parquet_path)

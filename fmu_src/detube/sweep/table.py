"""The results table: ``results.csv`` (a line a case, appended and flushed as results arrive: the journal a rerun
reads to skip what is done, by content hash) and ``results.parquet`` (rewritten whole, atomically, every few seconds
and at the end). Columns: the case's number and hash, its inputs, its outputs, then ``TAIL``."""
import csv
import io
import json
import os
import shutil
import time
from pathlib import Path

from .base import SweepError, numeric

#: the last columns: status (ok, failed, lost), error message, run time and CPU time of the case on its worker, the
#: worker, and the worker process's resident memory after the case (MB)
TAIL = {"status": "str", "error": "str", "run_s": "float", "cpu_s": "float", "worker": "str", "rss_mb": "float"}
PARQUET_EVERY_S = 5.0

_ARROW = {"float": "float64", "int": "int64", "bool": "bool_", "str": "string", "json": "string"}


def column_types(sweep):
    """Column name -> type. Inputs by their values; outputs by the kind (prefixed ``out.`` when a parameter of the
    kind has the same name, e.g. the curve's ``nodes``)."""
    types = {"case": "int", "hash": "str"}
    params = sorted({k for c in sweep.cases for k in c}, key=lambda k: (k not in sweep.varied, k))
    for k in params:
        vals = [c[k] for c in sweep.cases if k in c]
        types[k] = ("bool" if all(isinstance(v, bool) for v in vals) else
                    "int" if all(isinstance(v, int) and not isinstance(v, bool) for v in vals) else
                    "float" if numeric(sweep.cases, k) else "str")
    outs = sweep.kind.outputs()
    for o in sweep.outputs:
        types[f"out.{o}" if o in types or o in sweep.kind.parameters() else o] = outs[o]
    types.update(TAIL)
    return types


def _cell(v, t):
    if v is None:
        return ""
    if t == "json":
        return json.dumps(v)
    if t == "bool":
        return "true" if v else "false"
    if t == "float":
        return repr(float(v))
    return str(v)


def _uncell(s, t):
    if s == "":
        return None
    if t == "float":
        return float(s)
    if t == "int":
        return int(s)
    if t == "bool":
        return s == "true"
    return s


class ResultTable:
    """``results.csv`` (appended, a line a case, flushed a batch at a time: the journal a rerun reads) and
    ``results.parquet`` (rewritten from all rows, through a temporary file and a rename, so a reader never sees
    half a file). Reading a folder writes nothing: the files are made with the first row added, so a sweep that
    stops before any case (a scheduler that does not answer) leaves no empty table."""

    def __init__(self, folder, types):
        self.folder = Path(folder)
        self.types = types
        self.csv = self.folder / "results.csv"
        self.parquet = self.folder / "results.parquet"
        self.rows = {}
        self.fh = self.writer = None
        cols = list(types)
        if self.csv.exists() and self.csv.stat().st_size:
            raw = self.csv.read_bytes()
            if not raw.endswith(b"\n"):  # the parent was killed in the middle of a line: drop that line
                raw = raw[: raw.rfind(b"\n") + 1]
                self.csv.write_bytes(raw)
            reader = csv.reader(io.StringIO(raw.decode()))
            head = next(reader, None)
            if head != cols:
                raise SweepError(f"{self.csv} holds the results of another sweep (columns {head}); "
                                 "use another --out")
            for rec in reader:
                if len(rec) == len(cols):
                    row = {k: _uncell(s, t) for (k, t), s in zip(types.items(), rec)}
                    self.rows[row["hash"]] = row
        self._last_parquet, self._parquet_s = time.monotonic(), 0.0  # the first snapshot after PARQUET_EVERY_S

    def _open(self):
        if self.fh is not None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        if self.rows:
            self.fh = open(self.csv, "a", newline="")
        else:
            self.fh = open(self.csv, "w", newline="")
            csv.writer(self.fh).writerow(list(self.types))
        self.writer = csv.writer(self.fh)

    def add(self, row):
        """Append ``row``; it reaches the file at the next ``flush()`` (the rows of one batch in one system call)."""
        self._open()
        self.writer.writerow([_cell(row.get(k), t) for k, t in self.types.items()])
        self.rows[row["hash"]] = row
        if time.monotonic() - self._last_parquet > max(PARQUET_EVERY_S, 20 * self._parquet_s):
            self.write_parquet()  # at most 5% of the time goes to snapshots, however long the table

    def flush(self):
        if self.fh is not None:
            self.fh.flush()

    def sorted_rows(self):
        return sorted(self.rows.values(), key=lambda r: (r["case"] is None, r["case"]))

    def write_parquet(self):
        import pyarrow as pa
        import pyarrow.parquet as pq

        t0 = time.monotonic()
        schema = pa.schema([(k, getattr(pa, _ARROW[t])()) for k, t in self.types.items()])
        rows = [{k: (_cell(r.get(k), t) if t == "json" and r.get(k) is not None else r.get(k))
                 for k, t in self.types.items()} for r in self.sorted_rows()]
        tmp = self.parquet.with_suffix(".parquet.part")
        pq.write_table(pa.Table.from_pylist(rows, schema=schema), tmp)
        os.replace(tmp, self.parquet)
        self._last_parquet = time.monotonic()
        self._parquet_s = self._last_parquet - t0

    def close(self):
        """Write the final Parquet and a compacted CSV (one line per case, in case order); nothing when the table
        holds no row."""
        if self.fh is not None:
            self.fh.close()
        if not self.rows:
            return
        self.write_parquet()
        tmp = self.csv.with_suffix(".csv.part")
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(self.types))
            for r in self.sorted_rows():
                w.writerow([_cell(r.get(k), t) for k, t in self.types.items()])
        os.replace(tmp, self.csv)


def write_reference(sweep, folder):
    """``reference.csv`` beside the sweep file: the inputs, outputs and status of every case of ``folder``'s table
    (not the hash, run time, worker or its memory, which change from run to run), for the tests to compare against;
    and the figures as ``reference-map.png``, ``reference-lines.png``."""
    types = {k: t for k, t in column_types(sweep).items() if k not in ("hash", "run_s", "cpu_s", "worker", "rss_mb")}
    rows = sorted(read_results(folder), key=lambda r: r["case"])
    path = sweep.path.parent / "reference.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(types))
        for r in rows:
            w.writerow([r[k] if t == "json" and r[k] is not None else _cell(r.get(k), t) for k, t in types.items()])
    for fig in ("map.png", "lines.png"):
        if (Path(folder) / fig).exists():
            shutil.copy(Path(folder) / fig, sweep.path.parent / f"reference-{fig}")
    return path


def read_csv_table(path, types):
    """Rows of a CSV written by this module, typed by ``types`` (column -> type)."""
    with open(path, newline="") as fh:
        rd = csv.reader(fh)
        head = next(rd)
        return [{k: _uncell(s, types.get(k, "str")) for k, s in zip(head, rec)} for rec in rd]


def read_results(folder):
    """The rows of a sweep's ``results.parquet`` as a list of dicts (JSON columns stay text)."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(folder) / "results.parquet").to_pylist()

"""The sweep's table: a row a point, kept as it fills and written atomically.

Three files in the output directory:

* ``rows.jsonl``: one JSON object per finished point, appended (and flushed) as each point
  comes back, so a sweep stopped in any way has lost at most the line being written (a
  truncated last line is ignored when read);
* ``sweep.parquet`` (pyarrow) and ``sweep.csv``: the table, written to a temporary file and
  renamed into place (never half written), every few seconds while the sweep runs and once at
  the end, also after Ctrl-C or an error.

Columns: ``point`` (the point's number in the sweep's order), ``point_id`` (digest of its
scenario), one column per axis (named by its key), ``status``, ``message``, the figures of
:mod:`.point`, ``planning_s``, ``worker``, ``reused_stages`` and ``planning_cpu_s``; rows sorted by ``point``.  A point that did not
plan has nulls for the figures it has not got.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from .point import FIGURES, META
from .spec import Axis

PARQUET, CSV, JOURNAL = "sweep.parquet", "sweep.csv", "rows.jsonl"
_TYPES = {"f": pa.float64(), "i": pa.int64(), "s": pa.string(), "b": pa.bool_()}
#: The table is rewritten at most this often while the sweep runs [s].
WRITE_EVERY_S = 5.0


def axis_type(axis: Axis) -> str:
    """The column type of an axis: "i", "f", "b" or "s" (arrays and mixed values: JSON text)."""
    vals = axis.values
    if all(isinstance(v, bool) for v in vals):
        return "b"
    if all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
        return "i"
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return "f"
    return "s"


def _param_cell(v: Any, kind: str) -> Any:
    if kind == "f":
        return float(v)
    if kind == "s" and not isinstance(v, str):
        return json.dumps(v)
    return v


def _atomic(path: Path, write) -> None:  # type: ignore[no-untyped-def]
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class SweepTable:
    """The rows of one sweep, by point_id; ``params`` gives each point's axis values."""

    def __init__(self, out: Path, axes: Sequence[Axis], params: dict[str, dict[str, Any]]) -> None:
        self.out = out
        self.axes = list(axes)
        self.params = params  # point_id -> {axis key: value}
        self.rows: dict[str, dict[str, Any]] = {}
        self.columns: list[tuple[str, str]] = (
            [META[0], META[1]] + [(a.key, axis_type(a)) for a in self.axes] + [META[2], META[3]]
            + list(FIGURES) + list(META[4:]))
        self._last_write = 0.0
        self._journal = None

    # ----------------------------------------------------------------- rows
    def load(self) -> int:
        """Rows already in the directory (``rows.jsonl`` and ``sweep.parquet``) for points of this
        sweep; returns how many."""
        found: dict[str, dict[str, Any]] = {}
        if (self.out / PARQUET).exists():
            for row in pq.read_table(self.out / PARQUET).to_pylist():
                found[row["point_id"]] = row
        if (self.out / JOURNAL).exists():
            for line in (self.out / JOURNAL).read_text(encoding="utf-8").splitlines():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:  # the line being written when the sweep stopped
                    continue
                found[row["point_id"]] = row
        for pid, row in found.items():
            if pid in self.params:
                self.rows[pid] = row
        return len(self.rows)

    def add(self, row: dict[str, Any]) -> None:
        """Record a finished point (journal line now; the table within WRITE_EVERY_S)."""
        self.rows[row["point_id"]] = row
        if self._journal is None:
            self._journal = open(self.out / JOURNAL, "a", encoding="utf-8")
        self._journal.write(json.dumps(row, allow_nan=False) + "\n")
        self._journal.flush()
        if time.monotonic() - self._last_write > WRITE_EVERY_S:
            self.write()

    def close(self) -> None:
        if self._journal is not None:
            self._journal.close()
            self._journal = None

    # ----------------------------------------------------------------- files
    def arrow(self) -> pa.Table:
        """The table (rows sorted by point)."""
        rows = sorted(self.rows.values(), key=lambda r: r["point"])
        data: dict[str, list] = {name: [] for name, _ in self.columns}
        kinds = dict(self.columns)
        axis_keys = {a.key for a in self.axes}
        for r in rows:
            p = self.params.get(r["point_id"], {})
            for name, kind in self.columns:
                v = p.get(name) if name in axis_keys else r.get(name)
                data[name].append(None if v is None else _param_cell(v, kind))
        schema = pa.schema([(name, _TYPES[kinds[name]]) for name, _ in self.columns])
        return pa.Table.from_pydict(data, schema=schema)

    def write(self) -> None:
        """sweep.parquet and sweep.csv, each atomically."""
        table = self.arrow()
        _atomic(self.out / PARQUET, lambda p: pq.write_table(table, p))
        _atomic(self.out / CSV, lambda p: pacsv.write_csv(table, p))
        self._last_write = time.monotonic()


def read_table(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a sweep.parquet as dicts."""
    return pq.read_table(path).to_pylist()

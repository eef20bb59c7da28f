"""Where rows go as runs finish: a Parquet dataset (a part file per run) or a CSV file.

Results are never lost and never duplicated:

* Parquet (default): ``DIR/results.parquet`` is a directory read as one dataset
  (``pandas.read_parquet("DIR/results.parquet")`` works); each finished run is one part file
  named after its key ``(case, controller)``, written to a hidden temporary name and renamed
  into place (atomic), so a killed campaign leaves only whole rows, and a run written twice
  would replace itself, not duplicate.
* CSV: ``DIR/results.csv``, one line per run, flushed and synced to disk after each line; a
  line cut short by a crash is dropped when the campaign resumes.

The single writer is the campaign's driver process (workers return rows, they never write).
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ._deps import require
from .columns import Column

__all__ = ["FORMATS", "ResultStore"]

#: Result formats: name -> file or directory name inside the campaign directory.
FORMATS: dict[str, str] = {"parquet": "results.parquet", "csv": "results.csv"}


def _slug(name: str) -> str:
    text = re.sub(r"[^A-Za-z0-9_-]+", "_", name)[:40]
    return f"{text}-{hashlib.sha1(name.encode()).hexdigest()[:8]}"


def _arrow_type(pa: Any, kind: str) -> Any:
    return {"int": pa.int64(), "float": pa.float64(), "str": pa.string()}[kind]


class ResultStore:
    """The result table of one campaign directory.

    Parameters
    ----------
    directory : Path
        The campaign directory.
    columns : list of Column
        Every column, in order (see :func:`~cdpr_damping.campaign.columns.result_columns`).
    fmt : {"parquet", "csv"}
        Storage format.
    """

    def __init__(self, directory: Path, columns: list[Column], fmt: str = "parquet"):
        if fmt not in FORMATS:
            raise ValueError(f"unknown result format {fmt!r}; known: {', '.join(FORMATS)}")
        self.directory = Path(directory)
        self.columns = list(columns)
        self.names = [c.name for c in self.columns]
        self.fmt = fmt
        self.path = self.directory / FORMATS[fmt]
        self._csv_keys: set[tuple[int, str]] | None = None
        if fmt == "parquet":
            pa = require("pyarrow")
            self._schema = pa.schema([(c.name, _arrow_type(pa, c.kind)) for c in self.columns])

    # -- keys -------------------------------------------------------------------------------
    def part_name(self, case: int, controller: str) -> str:
        """File name of the Parquet part of one run.

        Parameters
        ----------
        case : int
        controller : str

        Returns
        -------
        str
        """
        return f"case-{case:07d}-{_slug(controller)}.parquet"

    def done_keys(self, keys: Iterable[tuple[int, str]]) -> set[tuple[int, str]]:
        """Which of ``keys`` already have a row (without reading the rows).

        Parameters
        ----------
        keys : iterable of (case, controller)

        Returns
        -------
        set of (case, controller)
        """
        keys = list(keys)
        if self.fmt == "parquet":
            if not self.path.is_dir():
                return set()
            present = {p.name for p in self.path.iterdir()}
            return {k for k in keys if self.part_name(*k) in present}
        return set(keys) & self._read_csv_keys()

    def _read_csv_keys(self) -> set[tuple[int, str]]:
        if self._csv_keys is None:
            self._csv_keys = set()
            if self.path.exists():
                self._repair_csv()
                with self.path.open(newline="") as fh:
                    for rec in csv.DictReader(fh):
                        self._csv_keys.add((int(rec["case"]), rec["controller"]))
        return self._csv_keys

    def _repair_csv(self) -> None:
        """Drop a last line cut short by a crash; refuse a file of other columns."""
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            with self.path.open("r+b") as fh:
                fh.truncate(cut)
        with self.path.open(newline="") as fh:
            header = next(csv.reader(fh), None)
        if header is not None and header != self.names:
            raise ValueError(f"{self.path} has other columns than this campaign's")

    # -- writing ----------------------------------------------------------------------------
    def _normalised(self, row: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for c in self.columns:
            v = row.get(c.name)
            if v is None or (isinstance(v, float) and math.isnan(v) and c.kind == "int"):
                out[c.name] = None
            elif c.kind == "int":
                out[c.name] = int(v)
            elif c.kind == "float":
                out[c.name] = float(v)
            else:
                out[c.name] = str(v)
        extra = set(row) - set(self.names)
        if extra:
            raise ValueError(f"row has columns the table does not define: {sorted(extra)}")
        return out

    def append(self, row: dict[str, Any]) -> None:
        """Write one finished run, durably, before returning.

        Parameters
        ----------
        row : dict
            Column name -> value (missing columns are null).
        """
        row = self._normalised(row)
        if self.fmt == "parquet":
            pa = require("pyarrow")
            import pyarrow.parquet as pq

            self.path.mkdir(parents=True, exist_ok=True)
            final = self.path / self.part_name(row["case"], row["controller"])
            tmp = self.path / f".tmp-{os.getpid()}-{final.name}"
            table = pa.Table.from_pylist([row], schema=self._schema)
            pq.write_table(table, tmp)
            with tmp.open("rb") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, final)
            return
        keys = self._read_csv_keys()
        new = not self.path.exists() or self.path.stat().st_size == 0
        self.directory.mkdir(parents=True, exist_ok=True)
        with self.path.open("a", newline="") as fh:
            writer = csv.writer(fh)
            if new:
                writer.writerow(self.names)
            writer.writerow([_csv_text(row[n]) for n in self.names])
            fh.flush()
            os.fsync(fh.fileno())
        keys.add((row["case"], row["controller"]))

    # -- reading ----------------------------------------------------------------------------
    def read(self) -> Any:
        """Every row written so far, as a pandas DataFrame sorted by (case, controller).

        Returns
        -------
        pandas.DataFrame
        """
        pd = require("pandas")
        if self.fmt == "parquet":
            if not self.path.is_dir() or not any(self.path.glob("case-*.parquet")):
                df = pd.DataFrame({n: pd.Series(dtype=_pandas_dtype(c.kind))
                                   for n, c in zip(self.names, self.columns, strict=True)})
            else:
                import pyarrow.dataset as ds

                table = ds.dataset(self.path, format="parquet", schema=self._schema).to_table()
                df = table.to_pandas()
        else:
            if not self.path.exists():
                df = pd.DataFrame(columns=self.names)
            else:
                self._repair_csv()
                df = pd.read_csv(self.path, keep_default_na=False,
                                 na_values={c.name: [""] for c in self.columns
                                            if c.kind != "str"},
                                 dtype={c.name: str for c in self.columns if c.kind == "str"})
        for c in self.columns:
            if c.kind == "int":
                df[c.name] = pd.to_numeric(df[c.name]).astype("Int64")
            elif c.kind == "float":
                df[c.name] = pd.to_numeric(df[c.name]).astype(float)
            else:
                df[c.name] = df[c.name].fillna("").astype(str)
        df = df.drop_duplicates(subset=["case", "controller"], keep="last")
        return df.sort_values(["case", "controller"], kind="stable").reset_index(drop=True)


def _csv_text(value: Any) -> Any:
    """A cell: empty for a missing value (null, NaN), ``repr`` for floats (exact, ``inf``)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return repr(value) if isinstance(value, float) else value


def _pandas_dtype(kind: str) -> str:
    return {"int": "Int64", "float": "float64", "str": "object"}[kind]

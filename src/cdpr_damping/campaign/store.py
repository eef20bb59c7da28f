"""Where rows go as runs finish: a Parquet dataset (a part file per run) or a CSV file.

Results are never lost and never duplicated:

* Parquet (default): ``DIR/results.parquet`` is a directory read as one dataset
  (``pandas.read_parquet("DIR/results.parquet")`` works); each finished run is one part file
  named after its key ``(case, controller)``, written to a hidden temporary name and renamed
  into place (atomic), so a killed campaign leaves only whole rows, and a run written twice
  would replace itself, not duplicate.
* CSV: ``DIR/results.csv``, one line per run, flushed and synced to disk after each line; a
  line cut short by a crash is dropped when the campaign resumes.

Damaged results are found, not trusted: on resume every Parquet part is checked (its magic
bytes, its footer, one row of this table's columns, the key its name says) and every CSV line
parsed against the columns' types; a damaged part is moved aside to a hidden
``.damaged-NAME`` (which the dataset reader skips) and a garbled line dropped, so that run is
done again. The store reads only its own part files (``case-*.parquet``); anything else in
the directory (a file copied in by hand) is moved aside to a hidden ``.foreign-NAME``, with a
note, so that the directory stays readable as one dataset. A CSV file whose header is not this
campaign's columns is refused (:class:`ResultFileError`), never rewritten.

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

from ..errors import CdprError
from ._deps import require
from .columns import Column

__all__ = ["FORMATS", "ResultFileError", "ResultStore"]

#: Result formats: name -> file or directory name inside the campaign directory.
FORMATS: dict[str, str] = {"parquet": "results.parquet", "csv": "results.csv"}


#: The name of a Parquet part file of the store (see :meth:`ResultStore.part_name`).
PART_PATTERN = re.compile(r"case-(\d{7,})(-.+)\.parquet")


class ResultFileError(CdprError):
    """A result file that is not this campaign's (a CSV header of other columns): the
    message names the file."""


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
        #: Damaged parts moved aside and garbled lines dropped (one line each).
        self.damaged: list[str] = []
        #: Files of the Parquet directory that are not part files, moved aside (one each).
        self.foreign: list[str] = []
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
        """Which of ``keys`` already have a sound row (without reading the rows).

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
            return {k for k in keys if self.part_name(*k) in present
                    and self._sound_part(self.path / self.part_name(*k), k)}
        return set(keys) & self._read_csv_keys()

    def present_keys(self, controllers: Iterable[str]) -> set[tuple[int, str]]:
        """Every key with a sound row, for the given controller names (one directory listing,
        whatever the number of cases).

        Parameters
        ----------
        controllers : iterable of str

        Returns
        -------
        set of (case, controller)
        """
        names = list(controllers)
        if self.fmt == "csv":
            return {k for k in self._read_csv_keys() if k[1] in names}
        suffix = {f"-{_slug(n)}": n for n in names}
        out = set()
        for p in self._parts():
            m = PART_PATTERN.fullmatch(p.name)
            if m is None or m.group(2) not in suffix:
                continue
            key = (int(m.group(1)), suffix[m.group(2)])
            if self._sound_part(p, key):
                out.add(key)
        return out

    def _parts(self) -> list[Path]:
        """The part files of the Parquet directory (one listing); any other visible entry is
        moved aside to a hidden ``.foreign-NAME`` (the dataset reader skips hidden names),
        with a note in :attr:`foreign`."""
        if not self.path.is_dir():
            return []
        parts = []
        for p in sorted(self.path.iterdir()):
            if p.name.startswith((".", "_")):  # ours (temporaries, set aside) or skipped
                continue
            if PART_PATTERN.fullmatch(p.name) and p.is_file():
                parts.append(p)
                continue
            aside = p.with_name(f".foreign-{p.name}")
            try:
                os.replace(p, aside)
                self.foreign.append(f"{p.name}: not a result part of this campaign, moved "
                                    f"aside to {aside.name}")
            except OSError as exc:
                self.foreign.append(f"{p.name}: not a result part of this campaign, ignored "
                                    f"(cannot move it aside: {exc.strerror or exc})")
        return parts

    def _sound_part(self, path: Path, key: tuple[int, str]) -> bool:
        """Whether a part file is one whole row of this table with key ``key``; a damaged
        one is moved aside (hidden, so the dataset reader skips it) and reported unsound."""
        try:
            import pyarrow.parquet as pq

            size = path.stat().st_size
            with path.open("rb") as fh:
                head = fh.read(4)
                fh.seek(max(0, size - 4))
                tail = fh.read(4)
            if size < 12 or head != b"PAR1" or tail != b"PAR1":
                raise ValueError("not a whole Parquet file")
            meta = pq.read_metadata(path)
            if meta.num_rows != 1 or meta.schema.names != self.names:
                raise ValueError("not one row of this campaign's columns")
            row = pq.read_table(path, columns=["case", "controller"]).to_pylist()[0]
            if (row["case"], row["controller"]) != tuple(key):
                raise ValueError(f"holds the row of {row}")
        except Exception as exc:  # noqa: BLE001 - any damage means: run it again
            self.damaged.append(f"{path.name}: {type(exc).__name__}: {exc}")
            try:
                os.replace(path, path.with_name(f".damaged-{path.name}"))
            except OSError:
                pass
            return False
        return True

    def _sound_any(self, path: Path) -> bool:
        """:meth:`_sound_part` for a part whose key is read from the file itself."""
        try:
            import pyarrow.parquet as pq

            row = pq.read_table(path, columns=["case", "controller"]).to_pylist()[0]
            key = (int(row["case"]), str(row["controller"]))
        except Exception:  # noqa: BLE001
            key = (-1, "")
        return self._sound_part(path, key)

    def _read_csv_keys(self) -> set[tuple[int, str]]:
        if self._csv_keys is None:
            self._csv_keys = set()
            if self.path.exists():
                self._repair_csv()
                with self.path.open(newline="") as fh:
                    for rec in csv.DictReader(fh):
                        self._csv_keys.add((int(rec["case"]), rec["controller"]))
        return self._csv_keys

    def _sound_line(self, cells: list[str]) -> bool:
        if len(cells) != len(self.names) or any("\ufffd" in x for x in cells):
            return False
        for c, text in zip(self.columns, cells, strict=True):
            if c.name in ("case", "controller", "status") and not text:
                return False
            try:
                if c.kind == "int" and text:
                    int(text)
                elif c.kind == "float" and text:
                    float(text)
            except ValueError:
                return False
        return True

    def _repair_csv(self) -> None:
        """Drop a last line cut short by a crash and any garbled line (wrong number of
        cells, a cell that does not parse as its column's type); refuse a file of other
        columns."""
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            with self.path.open("r+b") as fh:
                fh.truncate(cut)
            self.damaged.append(f"{self.path.name}: a last line cut short, dropped")
        try:
            text = self.path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            text = self.path.read_bytes().decode("utf-8", errors="replace")
        if not text:
            return
        rows = list(csv.reader(text.splitlines(keepends=True)))
        header = rows[0] if rows else None
        if header is not None and header != self.names:
            missing = [n for n in self.names if n not in header]
            unknown = [n for n in header if n not in self.names]
            what = "; ".join(x for x in (
                f"missing {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}"
                if missing else "",
                f"not of this campaign {', '.join(unknown[:5])}"
                f"{' ...' if len(unknown) > 5 else ''}" if unknown else "") if x)
            raise ResultFileError(f"{self.path}: its header is not this campaign's columns ("
                                  f"{what or 'in another order'}); the file is damaged or "
                                  "another campaign's: move it away to run again")
        good = [r for r in rows[1:] if self._sound_line(r)]
        if len(good) != len(rows) - 1:
            self.damaged.append(f"{self.path.name}: {len(rows) - 1 - len(good)} garbled "
                                "lines dropped")
            tmp = self.path.with_name(f".{self.path.name}.tmp")
            with tmp.open("w", newline="") as fh:
                writer = csv.writer(fh)
                writer.writerow(self.names)
                writer.writerows(good)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)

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
            import pyarrow.dataset as ds

            def table_of(parts: list[Path]) -> Any:
                return ds.dataset([str(p) for p in parts], format="parquet",
                                  schema=self._schema).to_table()

            parts = self._parts()  # its own part files only
            try:
                table = table_of(parts)
            except (OSError, ValueError):  # a damaged part: set it aside, read the rest
                table = table_of([p for p in parts if self._sound_any(p)])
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

"""Input files of an import: a path, or a member of a zip archive; CSV tables read by pyarrow.

pyarrow's CSV reader is multithreaded and vectorised: a one-hour 200 Hz log
reads in well under a second.  Rows with the wrong number of fields are
skipped and counted (``Table.bad_rows``); empty fields become NaN.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ebike_viz.importers.core import ImportFileError

#: Bytes of a file read to recognise its format.
HEAD_BYTES = 4096


@dataclass(frozen=True, slots=True)
class InputFile:
    """One table to import: a file, or ``member`` of the zip archive at ``path``."""

    path: Path
    member: str | None = None

    @property
    def name(self) -> str:
        """The file's own name (a zip member's base name)."""
        return Path(self.member).name if self.member else self.path.name

    @property
    def label(self) -> str:
        return f"{self.path.name}:{self.member}" if self.member else self.path.name

    def read_bytes(self, limit: int | None = None) -> bytes:
        try:
            if self.member is None:
                with open(self.path, "rb") as f:
                    return f.read() if limit is None else f.read(limit)
            with zipfile.ZipFile(self.path) as z, z.open(self.member) as f:
                return f.read() if limit is None else f.read(limit)
        except (OSError, zipfile.BadZipFile, KeyError) as exc:
            raise ImportFileError(f"cannot read {self.label}: {exc}") from None

    def header_line(self) -> str:
        """The first line (BOM stripped), or '' for a binary file."""
        head = self.read_bytes(HEAD_BYTES)
        if b"\0" in head[:512]:
            return ""
        text = head.decode("utf-8", "replace").lstrip("\ufeff")
        return text.splitlines()[0].strip() if text else ""


def expand(paths: list[Path]) -> list[InputFile]:
    """Every path as input files: a zip archive gives its ``.csv`` members."""
    out: list[InputFile] = []
    for p in paths:
        if not p.exists():
            raise ImportFileError(f"no such file: {p}")
        if p.is_dir():
            raise ImportFileError(f"{p} is a folder: give the files in it")
        if zipfile.is_zipfile(p):
            try:
                with zipfile.ZipFile(p) as z:
                    members = [m for m in z.namelist()
                               if m.lower().endswith(".csv") and not m.endswith("/")]
            except (OSError, zipfile.BadZipFile) as exc:
                raise ImportFileError(f"cannot read the zip archive {p}: {exc}") from None
            if not members:
                raise ImportFileError(f"the zip archive {p} holds no .csv file")
            out += [InputFile(p, m) for m in sorted(members)]
        else:
            out.append(InputFile(p))
    return out


def split_header(line: str) -> tuple[list[str], str]:
    """Column names of a header line and its delimiter (``,`` ``;`` or tab)."""
    delim = max((",", ";", "\t"), key=line.count)
    return [c.strip().strip('"') for c in line.split(delim)], delim


@dataclass(slots=True)
class Table:
    """A CSV file's columns by name, numeric as float64 (int64 for whole-number columns)."""

    source: InputFile
    columns: dict[str, np.ndarray]
    rows: int
    bad_rows: int = 0
    notes: list[str] = field(default_factory=list)

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def get(self, *names: str) -> np.ndarray:
        """The first of ``names`` present (case-insensitive)."""
        lower = {k.lower(): k for k in self.columns}
        for n in names:
            if n.lower() in lower:
                return self.columns[lower[n.lower()]]
        raise ImportFileError(f"{self.source.label} has no column {' or '.join(names)} "
                           f"(it has {', '.join(self.columns)})")

    def float(self, *names: str) -> np.ndarray:
        return np.asarray(self.get(*names), float)


def read_table(source: InputFile, *, skip_rows: int = 0, delimiter: str | None = None,
               column_names: list[str] | None = None) -> Table:
    """Read a CSV table with pyarrow; bad rows are counted, not raised."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    data = source.read_bytes()
    if not data.isascii():  # pyarrow's bad-row handler fails on invalid UTF-8: replace it
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            data = data.decode("utf-8", "replace").encode("utf-8")
    if delimiter is None:
        first = data[:HEAD_BYTES].decode("utf-8", "replace").lstrip("\ufeff")
        delimiter = split_header(first.splitlines()[0] if first else "")[1]
    bad = [0]

    def skip(row: object) -> str:
        bad[0] += 1
        return "skip"

    try:
        table = pacsv.read_csv(
            pa.BufferReader(data),
            read_options=pacsv.ReadOptions(skip_rows=skip_rows, column_names=column_names,
                                           block_size=8 << 20),
            parse_options=pacsv.ParseOptions(delimiter=delimiter, invalid_row_handler=skip),
            convert_options=pacsv.ConvertOptions(strings_can_be_null=True),
            memory_pool=pa.system_memory_pool(),  # hands memory back: one import, big tables
        )
    except (pa.ArrowException, OSError, ValueError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ImportFileError(f"{source.label} is not a readable CSV table: {text}") from None
    cols: dict[str, np.ndarray] = {}
    for name, col in zip(table.column_names, table.columns, strict=True):
        name = name.strip().lstrip("\ufeff")
        typ = col.type
        if pa.types.is_integer(typ) and col.null_count == 0:
            cols[name] = col.to_numpy().astype(np.int64)
        elif pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_null(typ) or pa.types.is_boolean(typ):
            cols[name] = col.to_numpy(zero_copy_only=False).astype(float)
        else:
            # text in a numeric column (a stray word): what parses as a number is kept
            values = col.to_pylist()
            cols[name] = np.array([_num(v) for v in values], float)
    rows = table.num_rows
    del table, data
    return Table(source, cols, rows, bad[0])


def _num(v: object) -> float:
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return float("nan")

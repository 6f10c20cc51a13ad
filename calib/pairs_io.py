"""The tables of ``linescan measure``: pixel pairs in, measured points out (CSV or Parquet).

SYNOPSIS::

    from calib.pairs_io import read_pairs, write_points
    pairs = read_pairs("pairs.csv")            # or .parquet; InputError on a bad table
    pairs.u1, pairs.u2                         # float64 (N,), px; NaN where empty or "nan"
    write_points("points.csv", pairs, {"X_w": X, "Y_w": Y})   # or .parquet, atomically

The format is named by the file's extension: ``.parquet`` (or ``.pq``) is Parquet,
anything else CSV with a header line. Both are read and written with pyarrow, with no
per-row Python, so that 10⁶ pairs take about a second (``benchmarks/bench_measure_cli.py``).

CSV. Every other column is read as text and written back as it was read (the CSV
quoting is redone: a field is quoted only where it holds ``,``, ``"`` or a line
break, as Python's csv module and pandas do), so it is copied unchanged. The pairs
``u1, u2`` are parsed as float64 (surrounding blanks ignored; empty and the NA
spellings of pandas are NaN; otherwise a non-number is an error naming its 1-based
line). They and the new columns are written as the shortest text that reads back to
the same float64, exactly as ``pandas.DataFrame.to_csv`` writes floats (``repr``;
NaN empty).

Parquet. Columns keep their types; ``u1, u2`` must be numeric (nulls are NaN); new
columns are float64 (NaN where invalid). The output is written a row group of
:data:`PARQUET_GROUP_ROWS` at a time, its float columns without a dictionary. Units and
column names: ``docs/conventions.md``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from .errors import InputError
from .fileio import write_atomic_chunks

#: Extensions read and written as Parquet (case-insensitive); anything else is CSV.
PARQUET_SUFFIXES = (".parquet", ".pq")
#: Text that pandas reads as NaN by default: an empty ``u1`` or ``u2``, or one of these, is NaN.
NA_TEXT = ("", "#N/A", "#N/A N/A", "#NA", "-1.#IND", "-1.#QNAN", "-NaN", "-nan", "1.#IND",
           "1.#QNAN", "<NA>", "N/A", "NA", "NULL", "NaN", "None", "n/a", "nan", "null")
#: Rows formatted and written per step of a CSV (bounds the memory of the text).
CSV_CHUNK_ROWS = 1 << 15
#: Rows per row group of a Parquet output, each encoded and written as it comes (bounds the
#: memory of the file; polars' default row-group size, our choice: ``linescan measure`` of
#: 10^6 pairs peaks at 370 MB with it, against 487 MB holding the whole file,
#: benchmarks/bench_measure_cli.py).
PARQUET_GROUP_ROWS = 1 << 18
#: |v| where pyarrow writes a non-integral float exactly as ``repr`` (:func:`float_text`).
POSITIONAL = (1e-4, 1e10)
#: Text that a CSV field must be quoted for (QUOTE_MINIMAL).
NEEDS_QUOTES = '[",\r\n]'


class Pairs(NamedTuple):
    """A pairs table as read by :func:`read_pairs`.

    Attributes
    ----------
    table : pyarrow.Table
        Every column as read (CSV: text; Parquet: its own types), in file order.
    u1, u2 : ndarray (N,)
        The pixel pairs, float64, px.
    source : str
        The file's name, for messages.
    parquet : bool
        Read from Parquet (rows are named ``row i``, 1-based) or CSV (``line i``).
    """

    table: pa.Table
    u1: np.ndarray
    u2: np.ndarray
    source: str
    parquet: bool

    def where(self, i: int) -> str:
        """Where pair ``i`` (0-based) is in the file: ``"line 7"`` (CSV) or ``"row 6"``."""
        return f"row {i + 1}" if self.parquet else f"line {i + 2}"


def is_parquet(path) -> bool:
    """True when ``path``'s extension names Parquet (:data:`PARQUET_SUFFIXES`)."""
    return Path(path).suffix.lower() in PARQUET_SUFFIXES


def read_pairs(path, columns=("u1", "u2")) -> Pairs:
    """Read a pairs table (CSV or Parquet by extension) and check it.

    Raises
    ------
    InputError
        Empty file, header only, a repeated or missing column, not CSV/Parquet, or a
        ``u1``/``u2`` value that is not a number; each message names the file (and the
        line).
    OSError
        The file cannot be opened.
    """
    table = _read_parquet(path) if is_parquet(path) else _read_csv(path, columns)
    names = table.column_names
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        raise InputError(f"{path}: column(s) {', '.join(map(repr, dup))} appear more than once "
                         "in the header line")
    if table.num_rows == 0:
        raise InputError(f"{path}: no pairs (only a header line)")
    missing = [c for c in columns if c not in names]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; "
                         f"found: {', '.join(map(str, names))}")
    pairs = Pairs(table, None, None, str(path), is_parquet(path))
    u = [_numbers(pairs, c) for c in columns]
    for name, v in zip(columns, u):     # the table shares the arrays (one copy in memory)
        table = table.set_column(names.index(name), name, _arrow(v))
    return pairs._replace(table=table, u1=u[0], u2=u[1])


def _read_csv(path, numeric=()) -> pa.Table:
    """The CSV as a table: the ``numeric`` columns float64 (NA text null), the others text.

    A value of a ``numeric`` column that is not a number raises :class:`InputError`
    naming its line (found by re-reading that column as text).
    """
    import pyarrow.csv as pacsv

    names = _header(path)
    types = {n: pa.float64() if n in numeric else pa.string() for n in names}
    opts = pacsv.ConvertOptions(column_types=types, null_values=list(NA_TEXT),
                                strings_can_be_null=False, quoted_strings_can_be_null=False)
    try:
        # one thread and the system allocator: the least memory, and as fast on 2 cores
        return pacsv.read_csv(path, read_options=pacsv.ReadOptions(
            column_names=names, skip_rows=1, use_threads=False), convert_options=opts,
            memory_pool=pa.system_memory_pool())
    except pa.ArrowInvalid as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else "parse error"
        if "UTF8" in msg or "UTF-8" in msg:
            raise InputError(f"{path}: not a text CSV file (cannot decode as UTF-8)") from None
        if numeric and "conversion error" in msg:
            text = _read_csv(path)                      # every column as text
            for name in numeric:
                if name in names:
                    _numbers(Pairs(text, None, None, str(path), False), name)
        raise InputError(f"{path}: malformed CSV: {msg}") from None


def _header(path) -> list[str]:
    """The header line's column names, stripped (as pandas' ``skipinitialspace``)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            row = next(csv.reader(fh, skipinitialspace=True), None)
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text CSV file (cannot decode as UTF-8)") from None
    except csv.Error as exc:
        raise InputError(f"{path}: malformed CSV: {exc}") from None
    if not row:
        raise InputError(f"{path}: file is empty (no header line)")
    return [c.strip() for c in row]


def _read_parquet(path) -> pa.Table:
    import pyarrow.parquet as pq

    Path(path).stat()                                   # a missing file is an OSError
    try:
        # one thread, no read-ahead of the whole file: 54 MB less at 10^6 rows than
        # read_table, and no slower (benchmarks/bench_measure_cli.py)
        return pq.ParquetFile(path, pre_buffer=False).read(use_threads=False)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, OSError) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise InputError(f"{path}: not a Parquet file ({exc})") from None


def _numbers(pairs: Pairs, name: str) -> np.ndarray:
    """Column ``name`` as float64; NaN where null (or NA text in a CSV)."""
    col = pairs.table.column(name)
    if pa.types.is_floating(col.type) and not pairs.parquet:        # parsed by the reader
        return _float64(col)
    if pairs.parquet:
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
            raise InputError(f"{pairs.source}: column {name!r} is not numeric "
                             f"(Parquet type {col.type})")
        return _float64(col.cast(pa.float64()))
    text = pc.utf8_trim_whitespace(col)
    text = pc.if_else(pc.is_in(text, value_set=_strings(NA_TEXT)), None, text)
    try:
        v = text.cast(pa.float64())
    except pa.ArrowInvalid:
        i = _first_bad(text)
        raise InputError(f"{pairs.source} {pairs.where(i)}: column {name!r} is not numeric: "
                         f"{col[i].as_py()!r}") from None
    return _float64(v)


def _float64(col) -> np.ndarray:
    """A float64 column as one numpy array, NaN where null (from the buffers: pyarrow's
    to_numpy would import pandas, 0.5 s and 80 MB that ``measure`` does not need)."""
    chunks = col.chunks if isinstance(col, pa.ChunkedArray) else [col]
    parts = []
    for c in chunks:
        v = np.frombuffer(c.buffers()[1], np.float64)[c.offset:c.offset + len(c)]
        if c.null_count:
            bits = np.unpackbits(np.frombuffer(c.buffers()[0], np.uint8), bitorder="little")
            v = np.where(bits[c.offset:c.offset + len(c)] == 1, v, np.nan)
        parts.append(v)
    return np.concatenate(parts) if parts else np.empty(0)


def _arrow(v) -> pa.Array:
    """A 1-D numpy array of numbers or bools as a pyarrow array (numbers without a copy;
    ``pa.array`` would import pandas)."""
    v = np.ascontiguousarray(v)
    if v.dtype == bool:
        return pc.cast(_arrow(v.view(np.uint8)), pa.bool_())
    return pa.Array.from_buffers(pa.from_numpy_dtype(v.dtype), len(v), [None, pa.py_buffer(v)])


def _strings(items) -> pa.Array:
    """A list of str as a pyarrow string array (built from buffers, as :func:`_arrow`)."""
    raw = [x.encode("utf-8") for x in items]
    offsets = np.zeros(len(raw) + 1, np.int32)
    np.cumsum([len(x) for x in raw], out=offsets[1:])
    return pa.Array.from_buffers(pa.string(), len(raw),
                                 [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(raw))])


def _repeat(text: str, n: int) -> pa.Array:
    """``text`` n times as a string array (compute functions given a str would make a
    pyarrow scalar, which imports pandas)."""
    return _strings([text]) if n == 1 else pc.take(_strings([text]), _arrow(np.zeros(n, np.int32)))


def _first_bad(text) -> int:
    """Index of the first value of a text column that does not cast to float64 (bisection)."""
    lo, hi = 0, len(text)               # the first bad one is in [lo, hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        try:
            text.slice(lo, mid - lo).cast(pa.float64())
            lo = mid
        except pa.ArrowInvalid:
            hi = mid
    return lo


def float_text(values) -> pa.Array:
    """float64 values as CSV text exactly as pandas writes them: ``repr``, NaN empty.

    pyarrow formats the shortest round-trip digits as ``repr`` does, in the same
    positional notation for ``1e-4 <= |v| < 1e10`` (:data:`POSITIONAL`), but writes
    integers without ``.0``, other magnitudes in another notation and NaN as ``nan``;
    those (rare in measured points) are formatted by ``repr`` one by one.
    ``tests/test_pairs_io.py`` holds this to pandas' own output over 10⁴ magnitudes.
    """
    v = np.asarray(values, dtype=np.float64)
    s = pc.cast(_arrow(v), pa.string())
    with np.errstate(invalid="ignore"):
        a = np.abs(v)
        odd = ~((a >= POSITIONAL[0]) & (a < POSITIONAL[1])) | (v == np.trunc(v))
    idx = np.flatnonzero(odd)
    if idx.size == 0:
        return s
    fix = ["" if math.isnan(x) else repr(x) for x in v[idx].tolist()]
    return pc.replace_with_mask(s, _arrow(odd), _strings(fix))


def quote_text(text) -> pa.Array:
    """CSV fields of a text column, quoted where needed (csv.QUOTE_MINIMAL)."""
    need = pc.match_substring_regex(text, NEEDS_QUOTES)
    if not pc.any(need).as_py():
        return text
    n = len(text)
    quoted = pc.binary_join_element_wise(_repeat('"', n), pc.replace_substring(text, '"', '""'),
                                         _repeat('"', n), _repeat("", n))
    return pc.if_else(need, quoted, text)


def _csv_field(col) -> pa.Array:
    """One column of a CSV chunk as its field text."""
    if pa.types.is_floating(col.type):
        return float_text(_float64(col if col.type == pa.float64() else col.cast(pa.float64())))
    if not pa.types.is_string(col.type):
        col = col.cast(pa.string())
    return quote_text(col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col)


def _csv_chunks(table: pa.Table):
    """The CSV text of ``table`` as byte buffers: the header line, then rows in chunks."""
    header = quote_text(_strings(table.column_names)).to_pylist()
    yield (",".join(header) + "\n").encode("utf-8")
    for start in range(0, table.num_rows, CSV_CHUNK_ROWS):
        part = table.slice(start, CSV_CHUNK_ROWS)
        fields = [_csv_field(part.column(i)) for i in range(part.num_columns)]
        n = part.num_rows
        fields[-1] = pc.binary_join_element_wise(fields[-1], _repeat("\n", n), _repeat("", n))
        yield _string_data(pc.binary_join_element_wise(*fields, _repeat(",", n)))


def _string_data(arr) -> memoryview:
    """The concatenated bytes of a string array (its data buffer), without a copy."""
    arr = arr.combine_chunks() if isinstance(arr, pa.ChunkedArray) else arr
    offsets = np.frombuffer(arr.buffers()[1], dtype=np.int32)[arr.offset:arr.offset + len(arr) + 1]
    return memoryview(arr.buffers()[2])[int(offsets[0]):int(offsets[-1])]


def write_points(path, pairs: Pairs, new_columns: dict) -> Path:
    """Write ``pairs.table`` with ``new_columns`` (name: array (N,), float or int) added.

    Atomically; CSV or Parquet by ``path``'s extension (module docstring); the input format does
    not matter. Returns the path.
    """
    table = pairs.table
    for name, values in new_columns.items():
        v = np.asarray(values)
        table = table.append_column(name, _arrow(v if v.dtype.kind in "iub" else
                                                 v.astype(np.float64, copy=False)))
    return write_atomic_chunks(path, _parquet_chunks(table) if is_parquet(path)
                               else _csv_chunks(table))


class _Pieces:
    # a write-only file for pyarrow.PythonFile: what is written, kept until taken
    closed = False

    def __init__(self):
        self.parts = []

    def write(self, data) -> int:
        self.parts.append(bytes(data))
        return len(data)

    def flush(self):
        pass

    def close(self):
        self.closed = True

    def take(self) -> list:
        parts, self.parts = self.parts, []
        return parts


def _parquet_chunks(table: pa.Table):
    """The Parquet file of ``table`` as byte buffers, a row group of
    :data:`PARQUET_GROUP_ROWS` rows at a time (the whole file is never held in memory)."""
    import pyarrow.parquet as pq

    sink = _Pieces()
    # floats without a dictionary: measured values are all distinct, and each row group's
    # dictionary (up to 1 MB before the writer gives up on it) only makes the file larger
    coded = [f.name for f in table.schema if not pa.types.is_floating(f.type)]
    with pq.ParquetWriter(pa.PythonFile(sink, mode="w"), table.schema,
                          use_dictionary=coded) as writer:
        for start in range(0, table.num_rows, PARQUET_GROUP_ROWS):
            writer.write_table(table.slice(start, PARQUET_GROUP_ROWS))
            yield from sink.take()
    yield from sink.take()                     # the footer


__all__ = ["CSV_CHUNK_ROWS", "NA_TEXT", "PARQUET_GROUP_ROWS", "PARQUET_SUFFIXES", "Pairs",
           "float_text", "is_parquet", "quote_text", "read_pairs", "write_points"]

"""The CSV layer both FRF file types share: safe reading with a size limit, the preamble of
``# key: value`` metadata lines, the header, the rows and their numbers, and the messages.

:mod:`.frf` (one joint) and :mod:`.frf_matrix` (n x n) differ only in their columns (a
:class:`Layout`) and in how rows group into configurations; everything here is the same for both,
so that a problem in either file type is reported the same way: one ValueError naming the file,
the line, the problem and the fix (``FRF file 'j3.csv', line 42: ...``).
"""

from __future__ import annotations

import csv
import json
import errno
import io
import os
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

MAX_FRF_BYTES = 20 * 1024 * 1024  # 20 MiB, for files and uploads alike (see size_text)


# --- reading a file or an upload, within the size limit -------------------------------------

def size_text(n_bytes: int) -> str:
    """A byte count as messages and docs/formats.md state limits: ``size_text(MAX_FRF_BYTES)`` is '20 MiB'."""
    if n_bytes >= 2**20:
        return f"{n_bytes / 2**20:.3g} MiB"
    return f"{n_bytes / 2**10:.3g} KiB" if n_bytes >= 2**10 else f"{n_bytes} bytes"


_FRF_FIX = "thin out the frequency grid or split the file"


def too_large_message(source: str, size: int, max_bytes: int = MAX_FRF_BYTES, what: str = "FRF file",
                      fix: str = _FRF_FIX) -> str:
    """The one message for a file over its size limit (FRF files and dashboard uploads alike)."""
    exact = f" ({max_bytes} bytes)" if max_bytes >= 2**10 else ""
    return f"{what} '{source}' is {size} bytes, over the {size_text(max_bytes)} limit{exact}; {fix} (not read)"


def limited_contents(text_or_bytes, source: str, max_bytes: int, what: str = "FRF file") -> tuple[str | bytes, str]:
    """Contents given as text (an upload), refused when over ``max_bytes``, and the configuration
    name a file without a ``config`` column gets (the source's stem, or ``c0``)."""
    if isinstance(text_or_bytes, str):
        size = len(text_or_bytes.encode("utf-8", "surrogatepass"))
    elif isinstance(text_or_bytes, (bytes, bytearray, memoryview)):
        text_or_bytes = bytes(text_or_bytes)
        size = len(text_or_bytes)
    else:
        raise ValueError(f"{what} '{source}': expected str or bytes, got {type(text_or_bytes).__name__}")
    if size > max_bytes:
        raise ValueError(too_large_message(source, size, max_bytes, what))
    stem = Path(source).stem if not source.startswith("<") else ""
    return text_or_bytes, stem or "c0"


def symlink_loop_message(what: str, source: str) -> str:
    """The one message for a path whose symbolic links lead back to themselves (ELOOP), which
    ``Path.exists()`` reports as missing."""
    return (f"{what} '{source}' is a symlink loop (its links lead back to themselves and never reach a file); "
            "point the link at the file itself")


_NOT_REGULAR = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                (stat.S_ISSOCK, "a socket"))


def read_limited(path: Path, max_bytes: int, what: str = "FRF file", *, source: str | None = None,
                 fix: str = _FRF_FIX) -> bytes:
    """The bytes of the regular file ``path``.

    Only a regular file is read: a device such as /dev/zero has no size to check and never ends,
    and a FIFO blocks until a writer comes. The file is opened without blocking (a FIFO's open
    waits for a writer otherwise) and checked on the open descriptor, so it cannot be swapped
    between the check and the read.

    Parameters
    ----------
    path : Path
    max_bytes : int
        Refused when larger (checked before reading, and again on what was read).
    what : str
        The kind of file, for messages ("FRF file").
    source : str, optional
        The name messages give the file (default its base name).
    fix : str
        What to do about a file over ``max_bytes``.

    Raises
    ------
    ValueError
        Naming the file: not a regular file (a folder, device, FIFO or socket), a symlink loop,
        over ``max_bytes``, or unreadable (with the system's reason).
    """
    source = path.name if source is None else source
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise ValueError(symlink_loop_message(what, source)) from None
        raise ValueError(f"{what} '{source}': cannot read it ({err.strerror or err})") from None
    try:
        info = os.fstat(fd)
        if stat.S_ISDIR(info.st_mode):
            raise ValueError(f"{what} '{source}' is a folder, not a file: cannot read it; give the path of a {what}")
        if not stat.S_ISREG(info.st_mode):
            kind = next((name for test, name in _NOT_REGULAR if test(info.st_mode)), "not a regular file")
            raise ValueError(f"{what} '{source}' is {kind}, not a regular file, so it is not read; give the path "
                             f"of a saved {what}")
        if info.st_size > max_bytes:
            raise ValueError(too_large_message(source, info.st_size, max_bytes, what, fix))
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(max_bytes + 1)
    except OSError as err:
        raise ValueError(f"{what} '{source}': cannot read it ({err.strerror or err})") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:  # the file grew after fstat
        raise ValueError(too_large_message(source, len(data), max_bytes, what, fix))
    return data


# --- writing ----------------------------------------------------------------------------------

META_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*")  # what a metadata key may be
_META_LINE = re.compile(r"#\s*([A-Za-z_][A-Za-z0-9_.\-]*)\s*:(.*)", re.DOTALL)


def check_writable(text: str, what: str, allow_empty: bool = False) -> None:
    """Refuse strings that would not read back unchanged (the reader strips and splits lines)."""
    problem = None
    if text != text.strip():
        problem = "has leading or trailing whitespace"
    elif "\x00" in text:
        problem = "contains a NUL character"
    elif not text and not allow_empty:
        problem = "is empty"
    else:
        try:
            text.encode("utf-8")
        except UnicodeEncodeError:
            problem = "cannot be encoded as UTF-8"
        if allow_empty and ("\n" in text or "\r" in text):
            problem = "contains a line break"
    if problem:
        raise ValueError(f"{what} {text!r} cannot be written to an FRF file: it {problem}")


def csv_field(text: str) -> str:
    """Quote a field as the csv module reads it back (also quoting a lone carriage return)."""
    if any(ch in text for ch in ',"\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


def check_key(key: str, what: str, where: str = "") -> None:
    """Refuse a metadata key that would not read back as one (``what`` names it in the message,
    ``where`` says where it was to be written)."""
    if not META_KEY.fullmatch(key):
        raise ValueError(f"{what} cannot be written{where}: use letters, digits, '_', '.', '-' and start with a letter or '_'")


def write_metadata(out: io.StringIO, metadata: Mapping[str, str], where: str = "") -> None:
    """Write the ``# key: value`` lines, keys sorted, refusing a key or value that would not read back."""
    for key in sorted(metadata):
        check_key(key, f"metadata key {key!r}", where)
        value = metadata[key]
        check_writable(value, f"metadata value for {key!r}", allow_empty=True)
        out.write(f"# {key}: {value}\n" if value else f"# {key}:\n")


# --- reading ----------------------------------------------------------------------------------

Fail = Callable[[int, str], ValueError]  # (line, problem) -> the error naming the file and the line

RESPONSE_SETS: tuple[tuple[str, str], ...] = (("re", "im"), ("mag_db", "phase_deg"), ("mag", "phase_deg"))
_RESPONSE_COLUMNS = {"re", "im", "mag_db", "mag", "phase_deg"}


@dataclass(frozen=True)
class Layout:
    """The columns of one FRF file type, as its reader checks the header and its messages name them.

    Attributes
    ----------
    header : str
        The example header row messages give, ending in the response columns ``re,im``.
    keys : tuple of str
        Columns every file needs besides one response set, in message order.
    known : tuple of str
        Every accepted column, in message order.
    note : str
        What the accepted column sets' text adds in parentheses (optional and extra columns).
    optional_numbers : tuple of str
        Numeric columns that may be left empty in a row (NaN in :attr:`Table.values`).
    unknown_hints : mapping of str to str
        A hint added when this column is there but unknown (it belongs elsewhere).
    other_type_columns, other_type_hint : tuple of str, str
        The hint added to a missing-columns message when none of these columns is there (the
        file looks like the other file type).
    numbers_anywhere : bool
        Whether a number in any header cell (else: in the first) means the header row is missing.
    """

    header: str
    keys: tuple[str, ...]
    known: tuple[str, ...]
    note: str
    optional_numbers: tuple[str, ...] = ()
    unknown_hints: Mapping[str, str] = field(default_factory=dict)
    other_type_columns: tuple[str, ...] = ()
    other_type_hint: str = ""
    numbers_anywhere: bool = False

    @property
    def accepted(self) -> str:
        """The accepted column sets, as messages list them."""
        stem = self.header.rsplit(",", 2)[0]
        return " or ".join(f"'{stem},{a},{b}'" for a, b in RESPONSE_SETS) + f" ({self.note})"


@dataclass(frozen=True)
class Table:
    """A file's data rows by column, with the metadata before them.

    Attributes
    ----------
    metadata : dict of str to str
        The ``# key: value`` lines.
    meta_lines : dict of str to int
        The line of each metadata key.
    cells : dict of str to tuple of str
        Per column (lower-case name), the row's text.
    values : dict of str to ndarray
        ``freq_hz``, the response set's columns and the layout's optional numeric columns, as
        finite floats (NaN where an optional cell is empty).
    response_set : tuple of str
        The response columns the file uses, e.g. ``("re", "im")``.
    lines : list of int
        The line each row starts on.
    fail : Fail
        Makes the error for a problem on a line.
    """

    metadata: dict[str, str]
    meta_lines: dict[str, int]
    cells: dict[str, tuple[str, ...]]
    values: dict[str, np.ndarray]
    response_set: tuple[str, str]
    lines: list[int]
    fail: Fail

    @property
    def n_rows(self) -> int:
        """The number of data rows."""
        return len(self.lines)

    def names(self, column: str, what: str, fix: str) -> list[str]:
        """The stripped text of a column that names things; an empty cell is an error ``fix`` says how to mend."""
        names = [s.strip() for s in self.cells[column]]
        if "" in names:
            raise self.fail(self.lines[names.index("")], f"empty {what} in column '{column}'; {fix}")
        return names

    def frequencies(self) -> np.ndarray:
        """The ``freq_hz`` column, checked positive."""
        freq = self.values["freq_hz"]
        if np.any(freq <= 0):
            k = int(np.argmax(freq <= 0))
            raise self.fail(self.lines[k], f"frequency {float(freq[k])!r} Hz must be positive")
        return freq

    def response(self) -> np.ndarray:
        """The complex response of each row, from the re/im or magnitude/phase columns."""
        return _response(self.values, self.response_set, self.lines, self.fail)

    def increasing(self, group: np.ndarray, series: Callable[[int], str], within: str) -> np.ndarray:
        """Check that each group's frequencies strictly increase in file order; return the rows
        ordered by group (file order within one).

        Parameters
        ----------
        group : ndarray of int
            The group (one frequency series, e.g. a configuration) of each row.
        series : callable
            ``series(k)`` names row k's series in messages, e.g. "configuration 'p1'".
        within : str
            The word before that name in the repeated-frequency message ("in", "for").
        """
        freq, lines = self.values["freq_hz"], self.lines
        perm = np.argsort(group, kind="stable")
        same = group[perm][1:] == group[perm][:-1]
        step = np.diff(freq[perm])
        bad = np.flatnonzero(same & (step <= 0))
        if bad.size:
            j = bad[np.argmin(perm[bad + 1])]
            k, prev = perm[j + 1], perm[j]
            if step[j] == 0:
                raise self.fail(
                    lines[k], f"frequency {float(freq[k])!r} Hz appears twice {within} {series(k)} (also line {lines[prev]})"
                )
            raise self.fail(
                lines[k],
                f"frequencies of {series(k)} must be strictly increasing, {float(freq[k])!r} Hz follows "
                f"{float(freq[prev])!r} Hz (line {lines[prev]}); sort the rows by frequency",
            )
        return perm


def read_table(data: str | bytes, fail: Fail, layout: Layout) -> Table:
    """Decode a file's contents and split them into metadata and numbers by column.

    Parameters
    ----------
    data : str or bytes
        The contents (bytes: UTF-8, a BOM is accepted).
    fail : Fail
        Makes the error for a problem on a line (naming the file).
    layout : Layout
        The file type's columns.

    Returns
    -------
    Table

    Raises
    ------
    ValueError
        From ``fail``: not text, no header, a bad header, a row of the wrong length, or a number
        that is not one (the first such row).
    """
    stream = io.StringIO(_decode(data, fail, layout.header), newline="")
    metadata, meta_lines, header_line, header_no = _read_preamble(stream, fail, layout.header)
    columns, response_set = _read_header(header_line, header_no, fail, layout)
    rows, lines = _read_rows(stream.read(), header_no, columns, fail)
    cells = dict(zip(columns, zip(*rows)))

    values: dict[str, np.ndarray] = {}
    bad_at: list[tuple[int, str]] = []
    for col in ("freq_hz", *response_set):
        arr, bad, message = _to_floats(cells[col], col)
        values[col] = arr
        if bad is not None:
            bad_at.append((bad, message))
    for col in (c for c in layout.optional_numbers if c in cells):
        given = np.asarray([s.strip() for s in cells[col]], dtype=object)
        present = given != ""
        values[col] = np.full(len(rows), np.nan)
        if present.any():
            arr, bad, message = _to_floats(given[present], col)
            values[col][present] = arr
            if bad is not None:
                bad_at.append((int(np.flatnonzero(present)[bad]), message))
    if bad_at:
        row, message = min(bad_at)  # the first bad row; on one row, the columns' messages in text order
        raise fail(lines[row], message)
    return Table(metadata, meta_lines, cells, values, response_set, lines, fail)


def first_appearance(names: list[str]) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Integer code of each entry by order of first appearance, the distinct values, their first rows."""
    _, first_u, inverse = np.unique(np.asarray(names), return_index=True, return_inverse=True)
    by_first = np.argsort(first_u)
    rank = np.empty_like(by_first)
    rank[by_first] = np.arange(by_first.size)
    first = first_u[by_first]
    return rank[inverse.reshape(-1)], [names[k] for k in first], first


def _decode(data: str | bytes, fail: Fail, header: str) -> str:
    """Text from UTF-8 bytes (a BOM is accepted); binary content is refused. ``header`` is the
    example header row an empty file's message names."""
    if isinstance(data, bytes):
        if _looks_utf16(data):
            raise fail(1, "the file is UTF-16 text, not UTF-8; save it as UTF-8 (in Excel: 'CSV UTF-8')")
        nul = data.find(b"\x00")
        if nul >= 0:
            line = _line_count(data[:nul].decode("utf-8", "replace")) + 1
            raise fail(line, "contains NUL bytes, this looks like a binary file, not CSV text")
        try:
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError as err:
            line = _line_count(data[: err.start].decode("utf-8", "replace")) + 1
            raise fail(
                line, f"byte 0x{data[err.start]:02x} is not UTF-8 text; save the file as UTF-8"
            ) from None
    else:
        text = data[1:] if data.startswith("\ufeff") else data
        nul = text.find("\x00")
        if nul >= 0:
            raise fail(_line_count(text[:nul]) + 1, "contains NUL characters, this looks like a binary file, not CSV text")
    if not text.strip():
        raise fail(1, f"the file is empty; expected a header row such as '{header}' and data rows")
    return text


def _looks_utf16(data: bytes) -> bool:
    """A UTF-16 byte-order mark, or (without one) NUL in every other byte of the first line's ASCII."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return True
    head = data[:200]
    if len(head) < 4:
        return False
    even, odd = head[0::2], head[1::2]
    return even.count(0) > 0.9 * len(even) or odd.count(0) > 0.9 * len(odd)


def _read_preamble(stream: io.StringIO, fail: Fail, header: str) -> tuple[dict[str, str], dict[str, int], str, int]:
    """Blank lines and '# key: value' metadata before the header; return metadata, the line of each
    key, the header line and its number. ``header`` as for :func:`_decode`."""
    metadata: dict[str, str] = {}
    meta_lines: dict[str, int] = {}
    line_no = 0
    header_line = ""
    for raw in stream:
        line_no += 1
        stripped = raw.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            match = _META_LINE.fullmatch(stripped)
            if match:
                key, value = match.group(1), match.group(2).strip()
                if key in metadata:
                    raise fail(line_no, f"metadata key '{key}' repeats line {meta_lines[key]}; give each key once")
                metadata[key] = value
                meta_lines[key] = line_no
            continue
        header_line = raw
        break
    if not header_line:
        raise fail(line_no, f"the file has only comments, no header row such as '{header}' and no data")
    return metadata, meta_lines, header_line, line_no


def _read_header(header_line: str, header_no: int, fail: Fail, layout: Layout) -> tuple[list[str], tuple[str, str]]:
    """The column names (lower case) and the response column set they use."""
    try:
        header = next(csv.reader([header_line]))
    except csv.Error as err:
        raise fail(header_no, f"cannot read the header row ({err})") from None
    columns = [h.strip().lower() for h in header]
    if len(columns) == 1 and (";" in columns[0] or "\t" in columns[0]):
        sep = "semicolon" if ";" in columns[0] else "tab"
        raise fail(header_no, f"expected comma-separated columns, the header looks {sep}-separated; use ',' between columns")
    if any(is_number(c) for c in (columns if layout.numbers_anywhere else columns[:1])):
        raise fail(header_no, f"expected a header row before the data, such as '{layout.header}'")
    seen: set[str] = set()
    for col in columns:
        if col in seen:
            raise fail(header_no, f"column '{col}' appears twice in the header")
        seen.add(col)
    unknown = [c for c in columns if c not in layout.known]
    if unknown:
        hint = " (an empty column name: is there a trailing comma?)" if "" in unknown else ""
        hint += "".join(text for col, text in layout.unknown_hints.items() if col in unknown)
        raise fail(
            header_no,
            f"unknown column(s) {', '.join(repr(c) for c in unknown)}{hint}; accepted columns: "
            f"{', '.join(layout.known)}, as {layout.accepted}",
        )
    complete = [s for s in RESPONSE_SETS if set(s) <= seen]
    if not set(layout.keys) <= seen or not complete:
        best = max(RESPONSE_SETS, key=lambda s: len(set(s) & seen))
        missing = [c for c in (*layout.keys, *best) if c not in seen]
        hint = layout.other_type_hint if not set(layout.other_type_columns) & seen else ""
        raise fail(
            header_no,
            f"missing column(s) {', '.join(repr(c) for c in missing)}{hint}; accepted column sets: {layout.accepted}",
        )
    if len(complete) > 1 or (seen & _RESPONSE_COLUMNS) != set(complete[0]):
        given = [c for c in columns if c in _RESPONSE_COLUMNS]
        raise fail(header_no, f"the columns {', '.join(given)} mix response column sets; use exactly one of {layout.accepted}")
    return columns, complete[0]


def _read_rows(body: str, header_no: int, columns: list[str], fail: Fail) -> tuple[list[list[str]], list[int]]:
    """The non-blank data rows, each with the right number of fields, and their first line numbers."""
    n_cols = len(columns)
    reader = csv.reader(io.StringIO(body, newline=""))
    try:
        rows = list(reader)
        if reader.line_num == len(rows):  # one physical line per row
            lines = np.arange(header_no + 1, header_no + 1 + len(rows))
        else:  # quoted fields span lines: track where each row starts
            reader = csv.reader(io.StringIO(body, newline=""))
            starts = [header_no + 1]
            starts.extend(header_no + reader.line_num + 1 for _ in reader)
            lines = np.asarray(starts[:-1])
    except csv.Error as err:
        raise fail(header_no + reader.line_num, f"cannot split the row into fields ({err})") from None
    lengths = np.fromiter(map(len, rows), dtype=np.intp, count=len(rows))
    blank = lengths == 0
    single = np.flatnonzero(lengths == 1)
    blank[single] = [not rows[k][0].strip() for k in single]
    wrong = ~blank & (lengths != n_cols)
    if np.any(wrong):
        k = int(np.argmax(wrong))
        row = rows[k]
        hint = ""
        if len(row) == 1 and (";" in row[0] or "\t" in row[0]):
            hint = "; expected comma-separated columns"
        elif row[0].lstrip().startswith("#"):
            hint = "; comment lines are allowed only before the header row"
        elif any('"' in field for field in row):
            hint = "; check the quotes (a quoted field must end with a quote)"
        raise fail(lines[k], f"{len(row)} field(s) but the header has {n_cols} ({','.join(columns)}){hint}")
    if np.any(blank):
        keep = np.flatnonzero(~blank)
        rows = [rows[k] for k in keep]
        lines = lines[keep]
    if not rows:
        raise fail(header_no, "the header row is not followed by any data rows")
    return rows, lines.tolist()


def is_number(text: str) -> bool:
    """Whether ``float`` reads ``text``."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def _to_floats(cells: Sequence[str], column: str) -> tuple[np.ndarray, int | None, str]:
    """Convert a column to floats; return the values and the first bad row (or None) with a message."""
    try:
        arr = np.fromiter(map(float, cells), dtype=float, count=len(cells))
    except ValueError:
        k = next(k for k, cell in enumerate(cells) if not is_number(cell))
        return np.full(len(cells), np.nan), k, f"column '{column}': {cells[k].strip()!r} is not a number"
    finite = np.isfinite(arr)
    if not finite.all():
        k = int(np.argmax(~finite))
        return arr, k, f"column '{column}': {cells[k].strip()!r} is not finite; NaN and inf are not allowed"
    return arr, None, ""


def _response(values: dict[str, np.ndarray], response_set: tuple[str, str], lines: list[int], fail: Fail) -> np.ndarray:
    """Complex responses from the re/im or magnitude/phase columns."""
    if response_set == ("re", "im"):
        response = np.empty(values["re"].size, dtype=complex)
        response.real, response.imag = values["re"], values["im"]  # keeps the sign of a zero part
        return response
    if response_set == ("mag", "phase_deg"):
        mag = values["mag"]
        if np.any(mag < 0):
            k = int(np.argmax(mag < 0))
            raise fail(lines[k], f"magnitude {float(mag[k])!r} must not be negative; put the sign into phase_deg")
    else:
        with np.errstate(over="ignore", under="ignore"):
            mag = 10.0 ** (values["mag_db"] / 20.0)
        if not np.all(np.isfinite(mag)):
            k = int(np.argmax(~np.isfinite(mag)))
            raise fail(lines[k], f"magnitude {float(values['mag_db'][k])!r} dB is too large")
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        response = mag * np.exp(1j * np.deg2rad(values["phase_deg"]))
    if not np.all(np.isfinite(response)):
        k = int(np.argmax(~np.isfinite(response)))
        raise fail(lines[k], "the response is not a finite number")
    return response


def _line_count(text: str) -> int:
    """Number of line breaks in ``text`` counted like universal newlines (\\n, \\r, \\r\\n)."""
    return text.count("\n") + text.count("\r") - text.count("\r\n")


def parse_json(data: bytes, where: str, kind: str = "") -> Any:
    """The JSON document in ``data``; one ValueError naming ``where`` (and the line) per problem.

    ``kind`` names what the file should be (e.g. "gains file"), for the hints: "save it as UTF-8
    JSON", "nested too deeply to be a gains file".
    """
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"{where}: not UTF-8 text; save it as UTF-8{' JSON' if kind else ''}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}, line {exc.lineno}: invalid JSON ({exc.msg})") from None
    except RecursionError:
        raise ValueError(f"{where}: JSON nested too deeply{' to be a ' + kind if kind else ''}") from None
    except ValueError:  # an integer of more digits than Python converts (its only other error)
        raise ValueError(f"{where}: invalid JSON (a number of thousands of digits)") from None

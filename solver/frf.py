"""Frequency-response data: one FRF per robot configuration, immutable, and its CSV file format.

Units: frequency in Hz (``freq_hz``), angular frequency derived in rad/s (``omega_rad_s``);
responses are complex, motor torque -> link angle (rad/Nm unless the metadata says otherwise).

The CSV format (see the README, "FRF CSV format"): optional leading ``# key: value`` metadata
lines, a header row, then one row per frequency per configuration, with the columns
``config,freq_hz,re,im`` or ``config,freq_hz,mag_db,phase_deg`` or ``config,freq_hz,mag,phase_deg``
and an optional ``theta`` column. ``FRFData.to_text`` writes floats with ``repr`` so that
write -> read gives bit-identical arrays.
"""

from __future__ import annotations

import csv
import errno
import io
import os
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Mapping, Sequence

import numpy as np

MIN_POINTS_PER_CONFIG = 5
MAX_FRF_BYTES = 20 * 1024 * 1024  # 20 MiB, for files and uploads alike (see size_text)


@dataclass(frozen=True)
class FRFConfig:
    """The FRF of one configuration.

    Parameters
    ----------
    name : str
        Configuration name, unique within a data set.
    freq_hz : ndarray, shape (N,)
        Strictly increasing positive frequencies in Hz.
    response : ndarray, shape (N,), complex
        Frequency response at ``freq_hz``.
    theta : float or None
        Optional scheduling value (e.g. the reflected link inertia in this pose).
    """

    name: str
    freq_hz: np.ndarray
    response: np.ndarray
    theta: float | None = None

    def __post_init__(self) -> None:
        freq = np.array(self.freq_hz, dtype=float).reshape(-1)
        resp = np.array(self.response, dtype=complex).reshape(-1)
        where = f"configuration '{self.name}'"
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"configuration name {self.name!r} must be a non-empty string")
        if freq.shape != resp.shape:
            raise ValueError(
                f"{where}: {freq.size} frequencies but {resp.size} responses; give one response per frequency"
            )
        if freq.size < MIN_POINTS_PER_CONFIG:
            raise ValueError(
                f"{where}: {freq.size} frequency points, at least {MIN_POINTS_PER_CONFIG} are needed"
            )
        if not np.all(np.isfinite(freq)) or not np.all(np.isfinite(resp)):
            raise ValueError(f"{where}: frequencies and responses must be finite numbers (no NaN or inf)")
        if np.any(freq <= 0):
            bad = freq[freq <= 0][0]
            raise ValueError(f"{where}: frequency {bad} Hz must be positive")
        if np.any(np.diff(freq) <= 0):
            k = int(np.argmax(np.diff(freq) <= 0))
            raise ValueError(
                f"{where}: frequencies must be strictly increasing, {freq[k + 1]} Hz follows {freq[k]} Hz"
            )
        if np.any(resp == 0):
            raise ValueError(f"{where}: response is exactly zero at {freq[resp == 0][0]} Hz")
        if self.theta is not None and not np.isfinite(self.theta):
            raise ValueError(f"{where}: scheduling value theta={self.theta} must be finite")
        freq.setflags(write=False)
        resp.setflags(write=False)
        object.__setattr__(self, "freq_hz", freq)
        object.__setattr__(self, "response", resp)
        if self.theta is not None:
            object.__setattr__(self, "theta", float(self.theta))

    @property
    def omega_rad_s(self) -> np.ndarray:
        """Angular frequencies in rad/s."""
        return 2.0 * np.pi * self.freq_hz


class ConfigSet:
    """What FRF data and FRF matrix data share: named configurations (``configs``, each with
    ``name`` and ``freq_hz``) and string ``metadata``."""

    _WHAT = "FRF data"  # how messages name the data

    @property
    def names(self) -> list[str]:
        """Configuration names in order."""
        return [c.name for c in self.configs]

    @property
    def ts_s(self) -> float | None:
        """The sample time from the metadata, if known."""
        value = self.metadata.get("ts_s")
        return float(value) if value is not None else None

    @property
    def freq_range_hz(self) -> tuple[float, float]:
        """Lowest and highest frequency over all configurations."""
        return (min(c.freq_hz[0] for c in self.configs), max(c.freq_hz[-1] for c in self.configs))

    def config(self, name: str):
        """The configuration called ``name`` (KeyError listing the names there are)."""
        for c in self.configs:
            if c.name == name:
                return c
        raise KeyError(f"no configuration '{name}' in {self._WHAT}, have: {', '.join(self.names)}")


@dataclass(frozen=True)
class FRFData(ConfigSet):
    """A set of FRFs, one per configuration, of one joint.

    Parameters
    ----------
    configs : tuple of FRFConfig
        The configurations, names unique. Frequency grids may differ.
    metadata : mapping of str to str
        Free-form metadata, e.g. ``joint``, ``units``, ``ts_s`` (sample time).
    source : str or None
        Where the data came from (file name), for messages and export.
    """

    configs: tuple[FRFConfig, ...]
    metadata: Mapping[str, str] = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self) -> None:
        configs = tuple(self.configs)
        if not configs:
            raise ValueError("FRF data needs at least one configuration")
        names = [c.name for c in configs]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"configuration names must be unique, repeated: {sorted(dup)}")
        object.__setattr__(self, "configs", configs)
        object.__setattr__(self, "metadata", MappingProxyType({str(k): str(v) for k, v in dict(self.metadata).items()}))

    @classmethod
    def from_arrays(
        cls,
        freq_hz: np.ndarray | Sequence[np.ndarray],
        responses: np.ndarray | Sequence[np.ndarray],
        names: Sequence[str] | None = None,
        thetas: Sequence[float | None] | None = None,
        metadata: Mapping[str, str] | None = None,
        source: str | None = None,
    ) -> "FRFData":
        """Build FRF data from arrays.

        Parameters
        ----------
        freq_hz : ndarray (N,) or sequence of ndarrays
            One grid shared by all configurations, or one grid per configuration.
        responses : ndarray (N, C) or (N,), or sequence of ndarrays
            Complex responses; frequency on the first axis, configuration on the second.
        names : sequence of str, optional
            Configuration names; default ``c0, c1, ...``.
        thetas : sequence of float, optional
            Scheduling values per configuration.
        metadata : mapping, optional
        source : str, optional

        Returns
        -------
        FRFData
        """
        if isinstance(responses, np.ndarray):
            resp = responses.reshape(responses.shape[0], -1) if responses.ndim > 1 else responses[:, None]
            resp_list = [resp[:, i] for i in range(resp.shape[1])]
        else:
            resp_list = [np.asarray(r) for r in responses]
        if isinstance(freq_hz, np.ndarray) and freq_hz.ndim == 1:
            freq_list = [freq_hz] * len(resp_list)
        else:
            freq_list = [np.asarray(f) for f in freq_hz]
        if len(freq_list) != len(resp_list):
            raise ValueError(f"{len(freq_list)} frequency grids for {len(resp_list)} configurations")
        names = list(names) if names is not None else [f"c{i}" for i in range(len(resp_list))]
        thetas = list(thetas) if thetas is not None else [None] * len(resp_list)
        if len(names) != len(resp_list) or len(thetas) != len(resp_list):
            raise ValueError(
                f"{len(resp_list)} configurations but {len(names)} names and {len(thetas)} theta values"
            )
        configs = tuple(FRFConfig(n, f, r, t) for n, f, r, t in zip(names, freq_list, resp_list, thetas))
        return cls(configs, metadata or {}, source)

    @property
    def thetas(self) -> list[float | None]:
        """Scheduling values in order (None where not given)."""
        return [c.theta for c in self.configs]

    @property
    def joint(self) -> str | None:
        """The joint named in the metadata, if any."""
        return self.metadata.get("joint")

    def with_source(self, source: str) -> "FRFData":
        """A copy naming another source."""
        return FRFData(self.configs, self.metadata, source)

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str], max_bytes: int = MAX_FRF_BYTES) -> "FRFData":
        """Read FRF data from a CSV file (format: see the module docstring and the README).

        Parameters
        ----------
        path : str or path-like
            The file; its base name becomes ``source``.
        max_bytes : int
            Refuse files larger than this (checked before reading).

        Returns
        -------
        FRFData

        Raises
        ------
        ValueError
            If the file cannot be read, is too large, or is not a valid FRF file; the message
            names the file, the line and the problem.
        """
        path = Path(path)
        return _parse(read_limited(path, max_bytes), path.name, default_name=path.stem)

    @classmethod
    def from_text(
        cls, text_or_bytes: str | bytes, source: str = "<text>", max_bytes: int = MAX_FRF_BYTES
    ) -> "FRFData":
        """Parse FRF data from the contents of a CSV file (e.g. a browser upload).

        Parameters
        ----------
        text_or_bytes : str or bytes
            The file contents; bytes must be UTF-8 (a BOM is accepted).
        source : str
            Name for messages and ``source``; its stem names the configuration when the file
            has no ``config`` column.
        max_bytes : int
            Refuse contents larger than this (uploads have no size cap of their own).

        Returns
        -------
        FRFData

        Raises
        ------
        ValueError
            If the contents are not a valid FRF file.
        """
        data, stem = limited_contents(text_or_bytes, source, max_bytes)
        return _parse(data, source, default_name=stem)

    def to_text(self) -> str:
        """The data as CSV text, ``config,freq_hz,re,im[,theta]``, exact on reading back.

        Raises
        ------
        ValueError
            If a name or metadata entry cannot be written so that it reads back unchanged.
        """
        out = io.StringIO()
        for key in sorted(self.metadata):
            value = self.metadata[key]
            if not _META_KEY.fullmatch(key):
                raise ValueError(
                    f"metadata key {key!r} cannot be written: use letters, digits, '_', '.', '-' "
                    "and start with a letter or '_'"
                )
            _check_writable(value, f"metadata value for {key!r}", allow_empty=True)
            out.write(f"# {key}: {value}\n" if value else f"# {key}:\n")
        with_theta = any(c.theta is not None for c in self.configs)
        out.write("config,freq_hz,re,im,theta\n" if with_theta else "config,freq_hz,re,im\n")
        for c in self.configs:
            _check_writable(c.name, "configuration name")
            name = _csv_field(c.name)
            tail = ("," + repr(c.theta) if c.theta is not None else ",") if with_theta else ""
            freq = map(repr, c.freq_hz.tolist())
            real = map(repr, c.response.real.tolist())
            imag = map(repr, c.response.imag.tolist())
            out.writelines(f"{name},{f},{r},{i}{tail}\n" for f, r, i in zip(freq, real, imag))
        return out.getvalue()

    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write the data to a UTF-8 CSV file (see ``to_text``)."""
        Path(path).write_text(self.to_text(), encoding="utf-8", newline="")


# --- CSV format -----------------------------------------------------------------------------

_RESPONSE_SETS: tuple[tuple[str, str], ...] = (("re", "im"), ("mag_db", "phase_deg"), ("mag", "phase_deg"))
_RESPONSE_COLUMNS = {"re", "im", "mag_db", "mag", "phase_deg"}
_KNOWN_COLUMNS = ("config", "freq_hz", "re", "im", "mag_db", "mag", "phase_deg", "theta")
_ACCEPTED = " or ".join(f"'config,freq_hz,{a},{b}'" for a, b in _RESPONSE_SETS) + (
    " (the config column is optional, an extra theta column is allowed, any order)"
)
_META_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*")
_META_LINE = re.compile(r"#\s*([A-Za-z_][A-Za-z0-9_.\-]*)\s*:(.*)", re.DOTALL)


def size_text(n_bytes: int) -> str:
    """A byte count as messages and the README state limits: ``size_text(MAX_FRF_BYTES)`` is '20 MiB'."""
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


def _check_writable(text: str, what: str, allow_empty: bool = False) -> None:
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


def _csv_field(text: str) -> str:
    """Quote a field as the csv module reads it back (also quoting a lone carriage return)."""
    if any(ch in text for ch in ',"\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


def _line_count(text: str) -> int:
    """Number of line breaks in ``text`` counted like universal newlines (\\n, \\r, \\r\\n)."""
    return text.count("\n") + text.count("\r") - text.count("\r\n")


Fail = Callable[[int, str], ValueError]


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


def _parse(data: str | bytes, source: str, default_name: str) -> FRFData:
    """Parse and validate a whole FRF file; any problem raises one ValueError naming file and line."""

    def fail(line: int, message: str) -> ValueError:
        return ValueError(f"FRF file '{source}', line {line}: {message}")

    stream = io.StringIO(_decode(data, fail), newline="")
    metadata, _, header_line, header_no = _read_preamble(stream, fail)
    columns, response_set = _read_header(header_line, header_no, fail)
    rows, lines = _read_rows(stream.read(), header_no, columns, fail)
    table = dict(zip(columns, zip(*rows)))

    numeric = ["freq_hz", *response_set]
    values: dict[str, np.ndarray] = {}
    bad_at: list[tuple[int, str]] = []
    for col in numeric:
        arr, bad, message = _to_floats(table[col], col)
        values[col] = arr
        if bad is not None:
            bad_at.append((bad, message))
    if "theta" in table:
        cells = np.asarray([s.strip() for s in table["theta"]], dtype=object)
        theta_missing = cells == ""
        theta = np.full(len(rows), np.nan)
        if not theta_missing.all():
            arr, bad, message = _to_floats(cells[~theta_missing], "theta")
            theta[~theta_missing] = arr
            if bad is not None:
                bad_at.append((int(np.flatnonzero(~theta_missing)[bad]), message))
    if bad_at:
        row, message = min(bad_at)
        raise fail(lines[row], message)

    if "config" in table:
        names = [s.strip() for s in table["config"]]
        if "" in names:
            raise fail(lines[names.index("")], "empty configuration name in column 'config'; give every row a name")
    else:
        names = [default_name] * len(rows)
    # Configuration order = first appearance; codes[k] = configuration of row k.
    _, first_u, inverse = np.unique(np.asarray(names), return_index=True, return_inverse=True)
    by_first = np.argsort(first_u)
    rank = np.empty_like(by_first)
    rank[by_first] = np.arange(by_first.size)
    codes = rank[inverse.reshape(-1)]
    first = first_u[by_first]
    order = [names[k] for k in first]

    freq = values["freq_hz"]
    if np.any(freq <= 0):
        k = int(np.argmax(freq <= 0))
        raise fail(lines[k], f"frequency {float(freq[k])!r} Hz must be positive")
    response = _response(values, response_set, lines, fail)
    if np.any(response == 0):
        k = int(np.argmax(response == 0))
        raise fail(lines[k], "the response is exactly zero; a measured FRF cannot be zero")

    # Per configuration, in file order: strictly increasing frequencies, constant theta, enough points.
    perm = np.argsort(codes, kind="stable")
    same = codes[perm][1:] == codes[perm][:-1]
    step = np.diff(freq[perm])
    bad = np.flatnonzero(same & (step <= 0))
    if bad.size:
        j = bad[np.argmin(perm[bad + 1])]
        k, prev = perm[j + 1], perm[j]
        name = names[k]
        if step[j] == 0:
            raise fail(
                lines[k],
                f"frequency {float(freq[k])!r} Hz appears twice in configuration '{name}' (also line {lines[prev]})",
            )
        raise fail(
            lines[k],
            f"frequencies of configuration '{name}' must be strictly increasing, {float(freq[k])!r} Hz follows "
            f"{float(freq[prev])!r} Hz (line {lines[prev]}); sort the rows by frequency",
        )
    theta_of: list[float | None] = [None] * len(order)
    if "theta" in table:
        f0 = first[codes]
        differs = (theta_missing != theta_missing[f0]) | (~theta_missing & (theta != theta[f0]))
        if np.any(differs):
            k = int(np.argmax(differs))

            def shown(i: int) -> str:
                return "empty" if theta_missing[i] else repr(float(theta[i]))

            raise fail(
                lines[k],
                f"theta {shown(k)} differs from theta {shown(f0[k])} on line {lines[f0[k]]} of configuration "
                f"'{names[k]}'; theta must be constant within a configuration",
            )
        theta_of = [None if theta_missing[i] else float(theta[i]) for i in first]
    counts = np.bincount(codes, minlength=len(order))
    if np.any(counts < MIN_POINTS_PER_CONFIG):
        c = int(np.argmax(counts < MIN_POINTS_PER_CONFIG))
        raise fail(
            lines[first[c]],
            f"configuration '{order[c]}' has {counts[c]} frequency point(s), at least {MIN_POINTS_PER_CONFIG} are needed",
        )

    configs = []
    for c, (name, rows_c) in enumerate(zip(order, np.split(perm, np.cumsum(counts)[:-1]))):
        try:
            configs.append(FRFConfig(name, freq[rows_c], response[rows_c], theta_of[c]))
        except ValueError as err:
            raise fail(lines[first[c]], str(err)) from None
    return FRFData(tuple(configs), metadata, source)


def _decode(data: str | bytes, fail: Fail, header: str = "config,freq_hz,re,im") -> str:
    """Text from UTF-8 bytes (a BOM is accepted); binary content is refused. ``header`` is the
    example header row an empty file's message names (the FRF matrix reader passes its own)."""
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


def _read_preamble(stream: io.StringIO, fail: Fail, header: str = "config,freq_hz,re,im") -> tuple[dict[str, str], dict[str, int], str, int]:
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


def _read_header(header_line: str, header_no: int, fail: Fail) -> tuple[list[str], tuple[str, str]]:
    """The column names (lower case) and the response column set they use."""
    try:
        header = next(csv.reader([header_line]))
    except csv.Error as err:
        raise fail(header_no, f"cannot read the header row ({err})") from None
    columns = [h.strip().lower() for h in header]
    if len(columns) == 1 and (";" in columns[0] or "\t" in columns[0]):
        sep = "semicolon" if ";" in columns[0] else "tab"
        raise fail(header_no, f"expected comma-separated columns, the header looks {sep}-separated; use ',' between columns")
    if _is_number(columns[0]):
        raise fail(header_no, f"expected a header row before the data, such as {_ACCEPTED.split(' or ')[0]}")
    seen: set[str] = set()
    for col in columns:
        if col in seen:
            raise fail(header_no, f"column '{col}' appears twice in the header")
        seen.add(col)
    unknown = [c for c in columns if c not in _KNOWN_COLUMNS]
    if unknown:
        hint = " (an empty column name: is there a trailing comma?)" if "" in unknown else ""
        raise fail(
            header_no,
            f"unknown column(s) {', '.join(repr(c) for c in unknown)}{hint}; accepted columns: "
            f"{', '.join(_KNOWN_COLUMNS)}, as {_ACCEPTED}",
        )
    complete = [s for s in _RESPONSE_SETS if set(s) <= seen]
    if "freq_hz" not in seen or not complete:
        best = max(_RESPONSE_SETS, key=lambda s: len(set(s) & seen))
        missing = [c for c in ("freq_hz", *best) if c not in seen]
        raise fail(header_no, f"missing column(s) {', '.join(repr(c) for c in missing)}; accepted column sets: {_ACCEPTED}")
    if len(complete) > 1 or (seen & _RESPONSE_COLUMNS) != set(complete[0]):
        given = [c for c in columns if c in _RESPONSE_COLUMNS]
        raise fail(
            header_no,
            f"the columns {', '.join(given)} mix response column sets; use exactly one of {_ACCEPTED}",
        )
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


def _is_number(text: str) -> bool:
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
        k = next(k for k, cell in enumerate(cells) if not _is_number(cell))
        return np.full(len(cells), np.nan), k, f"column '{column}': {cells[k].strip()!r} is not a number"
    finite = np.isfinite(arr)
    if not finite.all():
        k = int(np.argmax(~finite))
        return arr, k, f"column '{column}': {cells[k].strip()!r} is not finite; NaN and inf are not allowed"
    return arr, None, ""

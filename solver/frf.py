"""Frequency-response data: one FRF per robot configuration, immutable, and its CSV file format.

Units: frequency in Hz (``freq_hz``), angular frequency derived in rad/s (``omega_rad_s``);
responses are complex, motor torque -> link angle (rad/Nm unless the metadata says otherwise).

The CSV format (docs/formats.md, "FRF CSV"): optional leading ``# key: value`` metadata
lines, a header row, then one row per frequency per configuration, with the columns
``config,freq_hz,re,im`` or ``config,freq_hz,mag_db,phase_deg`` or ``config,freq_hz,mag,phase_deg``
and an optional ``theta`` column. ``FRFData.to_text`` writes floats with ``repr`` so that
write -> read gives bit-identical arrays. The CSV syntax and its messages are :mod:`.frf_csv`'s,
shared with :mod:`.frf_matrix`.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from types import MappingProxyType
from typing import Mapping, Sequence

import numpy as np

from .frf_csv import (
    MAX_FRF_BYTES,
    Layout,
    Table,
    check_writable,
    csv_field,
    first_appearance,
    limited_contents,
    read_limited,
    read_table,
    write_metadata,
)

MIN_POINTS_PER_CONFIG = 5


def check_grid(where: str, freq_hz: np.ndarray, response: np.ndarray) -> None:
    """The checks every configuration's data pass, one FRF or a matrix: enough points, finite,
    frequencies positive and strictly increasing (ValueError naming ``where``)."""
    freq = freq_hz
    if freq.size < MIN_POINTS_PER_CONFIG:
        raise ValueError(f"{where}: {freq.size} frequency points, at least {MIN_POINTS_PER_CONFIG} are needed")
    if not np.all(np.isfinite(freq)) or not np.all(np.isfinite(response)):
        raise ValueError(f"{where}: frequencies and responses must be finite numbers (no NaN or inf)")
    if np.any(freq <= 0):
        raise ValueError(f"{where}: frequency {freq[freq <= 0][0]} Hz must be positive")
    if np.any(np.diff(freq) <= 0):
        k = int(np.argmax(np.diff(freq) <= 0))
        raise ValueError(f"{where}: frequencies must be strictly increasing, {freq[k + 1]} Hz follows {freq[k]} Hz")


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
    # what other modules derive from this configuration's data alone, made once (the analysis'
    # low-frequency extensions: every design analyses many controllers on the same data)
    derived: dict = field(default_factory=dict, init=False, repr=False, compare=False)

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
        check_grid(where, freq, resp)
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

    @cached_property
    def omega_rad_s(self) -> np.ndarray:
        """Angular frequencies in rad/s (read-only, as ``freq_hz``)."""
        omega = 2.0 * np.pi * self.freq_hz
        omega.setflags(write=False)
        return omega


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

    # --- files: one reading and writing path for both types (each gives its own parser) -------

    _WHAT_FILE = "FRF file"  # how messages name a file of this type

    @classmethod
    def _parse_text(cls, data: str | bytes, source: str, default_name: str):
        raise NotImplementedError

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str], max_bytes: int = MAX_FRF_BYTES):
        """Read the data from a CSV file (the formats: docs/formats.md).

        Parameters
        ----------
        path : str or path-like
            The file; its base name becomes ``source``, its stem the configuration's name when
            the file has no ``config`` column.
        max_bytes : int
            Refuse files larger than this (checked before reading); only regular files are read.

        Returns
        -------
        FRFData or FRFMatrixData
            An instance of the class it is called on.

        Raises
        ------
        ValueError
            If the file cannot be read, is too large, or is not a valid file of this type; the
            message names the file, the line, the problem and the fix.
        """
        path = Path(path)
        return cls._parse_text(read_limited(path, max_bytes, cls._WHAT_FILE), path.name, default_name=path.stem)

    @classmethod
    def from_text(cls, text_or_bytes: str | bytes, source: str = "<text>", max_bytes: int = MAX_FRF_BYTES):
        """Parse the data from the contents of a CSV file (e.g. a browser upload).

        Parameters
        ----------
        text_or_bytes : str or bytes
            The file contents; bytes must be UTF-8 (a BOM is accepted).
        source : str
            Name for messages and ``source``; its stem names the configuration when the file
            has no ``config`` column.
        max_bytes : int
            Refuse contents larger than this (uploads have no size cap of their own).

        Returns and raises as :meth:`from_csv`.
        """
        data, stem = limited_contents(text_or_bytes, source, max_bytes, cls._WHAT_FILE)
        return cls._parse_text(data, source, default_name=stem)

    def to_text(self) -> str:
        raise NotImplementedError

    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write the data to a UTF-8 CSV file (see ``to_text``)."""
        Path(path).write_text(self.to_text(), encoding="utf-8", newline="")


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
    def _parse_text(cls, data: str | bytes, source: str, default_name: str) -> "FRFData":
        return _parse(data, source, default_name)

    def to_text(self) -> str:
        """The data as CSV text, ``config,freq_hz,re,im[,theta]``, exact on reading back.

        Raises
        ------
        ValueError
            If a name or metadata entry cannot be written so that it reads back unchanged.
        """
        out = io.StringIO()
        write_metadata(out, self.metadata)
        with_theta = any(c.theta is not None for c in self.configs)
        out.write("config,freq_hz,re,im,theta\n" if with_theta else "config,freq_hz,re,im\n")
        for c in self.configs:
            check_writable(c.name, "configuration name")
            name = csv_field(c.name)
            tail = ("," + repr(c.theta) if c.theta is not None else ",") if with_theta else ""
            freq = map(repr, c.freq_hz.tolist())
            real = map(repr, c.response.real.tolist())
            imag = map(repr, c.response.imag.tolist())
            out.writelines(f"{name},{f},{r},{i}{tail}\n" for f, r, i in zip(freq, real, imag))
        return out.getvalue()

# --- CSV format -----------------------------------------------------------------------------

_LAYOUT = Layout(
    header="config,freq_hz,re,im",
    keys=("freq_hz",),
    known=("config", "freq_hz", "re", "im", "mag_db", "mag", "phase_deg", "theta"),
    note="the config column is optional, an extra theta column is allowed, any order",
    optional_numbers=("theta",),
)


def _parse(data: str | bytes, source: str, default_name: str) -> FRFData:
    """Parse and validate a whole FRF file; any problem raises one ValueError naming file and line."""

    def fail(line: int, message: str) -> ValueError:
        return ValueError(f"FRF file '{source}', line {line}: {message}")

    table = read_table(data, fail, _LAYOUT)
    lines = table.lines
    if "config" in table.cells:
        names = table.names("config", "configuration name", "give every row a name")
    else:
        names = [default_name] * table.n_rows
    # Configuration order = first appearance; codes[k] = configuration of row k.
    codes, order, first = first_appearance(names)
    freq = table.frequencies()
    response = table.response()
    if np.any(response == 0):
        k = int(np.argmax(response == 0))
        raise fail(lines[k], "the response is exactly zero; a measured FRF cannot be zero")
    # Per configuration, in file order: strictly increasing frequencies, constant theta, enough points.
    perm = table.increasing(codes, lambda k: f"configuration '{names[k]}'", "in")
    theta_of = _thetas(table, names, first, codes)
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
    return FRFData(tuple(configs), table.metadata, source)


def _thetas(table: Table, names: list[str], first: np.ndarray, codes: np.ndarray) -> list[float | None]:
    """Each configuration's theta (None where not given), checked constant within it."""
    if "theta" not in table.cells:
        return [None] * first.size
    theta = table.values["theta"]
    missing = np.isnan(theta)  # read as finite numbers, so NaN only where a cell is empty
    f0 = first[codes]
    differs = (missing != missing[f0]) | (~missing & (theta != theta[f0]))
    if np.any(differs):
        k = int(np.argmax(differs))

        def shown(i: int) -> str:
            return "empty" if missing[i] else repr(float(theta[i]))

        raise table.fail(
            table.lines[k],
            f"theta {shown(k)} differs from theta {shown(f0[k])} on line {table.lines[f0[k]]} of configuration "
            f"'{names[k]}'; theta must be constant within a configuration",
        )
    return [None if missing[i] else float(theta[i]) for i in first]

"""Matrix frequency-response data: the n x n FRF matrix of a robot per configuration, and its CSV format.

The MIMO sibling of :mod:`.frf`: at configuration i, ``response[k, out, in]`` is the response of
output ``labels[out]`` (a link angle) to input ``labels[in]`` (a motor torque) at ``freq_hz[k]``,
frequency on the first axis as in :class:`~.frf.FRFData`. Rows and columns share one list of
labels (the joint names), so the matrix is square.

The CSV format (docs/formats.md, "FRF matrix CSV"): optional leading ``# key: value``
metadata lines, one header row, then one row per configuration, frequency, output and input:

    config,freq_hz,output,input,re,im

(``mag_db,phase_deg`` or ``mag,phase_deg`` instead of ``re,im`` are read too). Every frequency
of a configuration must carry all n x n elements. The metadata lines ``# theta.<config>: v1 ...
vn`` (scheduling values, one per label: M(q)[j, j] in kg m^2, positive) and ``# pose.<config>: q1
... q7`` (the arm's 7 joint angles in that configuration, rad, each within 4π either way) fill
:attr:`FRFMatrixConfig.theta` and :attr:`FRFMatrixConfig.pose`. ``FRFMatrixData.to_text``
writes floats with ``repr`` so that write -> read gives bit-identical arrays. The CSV syntax, checks
and messages are :mod:`.frf_csv`'s, shared with :mod:`.frf`: one ValueError naming the file, the line,
the problem and the fix. :func:`parse_pose` reads a pose wherever one is given.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Callable, Mapping, Sequence

import numpy as np

from .frf import MIN_POINTS_PER_CONFIG, ConfigSet, FRFData, check_grid
from .frf_csv import (
    Fail,
    Layout,
    Table,
    check_key,
    check_writable,
    csv_field,
    first_appearance,
    is_number,
    read_table,
    write_metadata,
)

# metadata keys that hold per-configuration fields, not free metadata
_RESERVED_PREFIXES = ("theta.", "pose.")
HEADER = "config,freq_hz,output,input,re,im"
# A pose is the arm's joint angles q1 ... q7 in rad (the Panda's 7 arm joints, whatever the size
# of the matrix), each within two turns either way: a larger angle is no measured pose in rad
# (degrees, or a unit slip), and the preview would draw the arm at it.
POSE_JOINTS = 7
MAX_POSE_RAD = 4.0 * np.pi


def _theta_problem(theta: np.ndarray) -> str | None:
    """Why finite scheduling values are not M(q)[j, j] (kg m^2, positive), or None."""
    bad = np.flatnonzero(theta <= 0)
    if bad.size == 0:
        return None
    k = int(bad[0])
    return (f"value {k + 1} of {theta.size} is {float(theta[k])!r}; theta values are M(q)[j, j], link inertias in "
            "kg m^2, and must be positive")


def _pose_problem(pose: np.ndarray) -> str | None:
    """Why finite joint angles are not a pose of the arm (POSE_JOINTS angles within MAX_POSE_RAD), or None."""
    if pose.size != POSE_JOINTS:
        return f"{pose.size} value(s), expected {POSE_JOINTS}: the arm's joint angles q1 ... q{POSE_JOINTS} in rad"
    bad = np.flatnonzero(np.abs(pose) > MAX_POSE_RAD)
    if bad.size == 0:
        return None
    k = int(bad[0])
    return (f"q{k + 1} = {float(pose[k])!r} rad is outside -4π .. 4π (±{MAX_POSE_RAD:.5g} rad, two turns); give the "
            "joint angles in rad")


def _float_vector(values: object, what: str, size: int | None = None) -> np.ndarray:
    """A finite 1-D float vector (read-only), of ``size`` entries if given."""
    try:
        vec = np.array(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{what} {values!r} must be a sequence of numbers") from None
    if size is not None and vec.size != size:
        raise ValueError(f"{what} has {vec.size} value(s), expected {size} (one per label)")
    if vec.size == 0:
        raise ValueError(f"{what} is empty")
    if not np.all(np.isfinite(vec)):
        raise ValueError(f"{what} must be finite numbers (no NaN or inf), got {vec.tolist()}")
    vec.setflags(write=False)
    return vec


def _checked(values: object, what: str, problem: Callable[[np.ndarray], str | None], size: int | None = None) -> np.ndarray:
    """``values`` as a finite read-only vector (:func:`_float_vector`) that ``problem`` finds no fault with."""
    vec = _float_vector(values, what, size)
    why = problem(vec)
    if why is not None:
        raise ValueError(f"{what}: {why}")
    return vec


def _numbers(text: str, what: str) -> np.ndarray:
    """The space-separated numbers of a metadata value."""
    cells = text.split()
    bad = next((s for s in cells if not is_number(s)), None)
    if bad is not None:
        raise ValueError(f"{what}: {bad!r} is not a number; give space-separated numbers")
    return np.array([float(s) for s in cells])


def _checked_text(vec: np.ndarray, text: str, what: str, problem: Callable[[np.ndarray], str | None]) -> np.ndarray:
    """Numbers read from ``text``, refused when none, not finite, or faulted by ``problem``."""
    if vec.size == 0 or not np.all(np.isfinite(vec)):
        raise ValueError(f"{what} must hold finite numbers (no NaN or inf), got {text!r}")
    why = problem(vec)
    if why is not None:
        raise ValueError(f"{what}: {why}")
    vec.setflags(write=False)
    return vec


def parse_pose(value: str | Sequence[float] | np.ndarray, what: str = "pose") -> np.ndarray:
    """A pose of the arm, checked: its ``POSE_JOINTS`` joint angles in rad, finite and within
    ``MAX_POSE_RAD`` either way.

    Parameters
    ----------
    value : str or sequence of float or ndarray
        Space-separated numbers, as a ``pose.<config>`` metadata line holds them, or the numbers.
    what : str
        How messages name the pose, e.g. ``"metadata 'pose.p1'"``.

    Returns
    -------
    ndarray, shape (POSE_JOINTS,)
        Read-only.

    Raises
    ------
    ValueError
        Starting with ``what``: not numbers, not finite, not ``POSE_JOINTS`` of them, or an angle
        outside ``MAX_POSE_RAD``.
    """
    if isinstance(value, str):
        return _checked_text(_numbers(value, what), value, what, _pose_problem)
    return _checked(value, what, _pose_problem)


def _parse_theta(text: str, what: str, labels: Sequence[str]) -> np.ndarray:
    """Scheduling values from a ``theta.<config>`` metadata value: one per label, checked."""
    vec = _numbers(text, what)
    if vec.size != len(labels):
        raise ValueError(f"{what} has {vec.size} value(s), expected {len(labels)}, one per label ({', '.join(labels)})")
    return _checked_text(vec, text, what, _theta_problem)


@dataclass(frozen=True)
class FRFMatrixConfig:
    """The FRF matrix of one configuration.

    Parameters
    ----------
    name : str
        Configuration name, unique within a data set.
    freq_hz : ndarray, shape (K,)
        Strictly increasing positive frequencies in Hz.
    response : ndarray, shape (K, n, n), complex
        ``response[k, out, in]``: output ``out`` per unit of input ``in`` at ``freq_hz[k]``.
        Entries may be zero (a decoupled pair); they must be finite.
    theta : ndarray, shape (n,), or None
        Optional scheduling values, one per label: M(q)[j, j] in kg m^2, the link inertia joint
        j sees with the others locked, so positive.
    pose : ndarray, shape (7,), or None
        Optional joint angles q1 ... q7 of the arm in this configuration (rad, within
        ``MAX_POSE_RAD`` = 4π either way).
    """

    name: str
    freq_hz: np.ndarray
    response: np.ndarray
    theta: np.ndarray | None = None
    pose: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"configuration name {self.name!r} must be a non-empty string")
        where = f"configuration '{self.name}'"
        freq = np.array(self.freq_hz, dtype=float)
        resp = np.array(self.response, dtype=complex)
        if freq.ndim != 1:
            raise ValueError(f"{where}: freq_hz must be one-dimensional, got shape {freq.shape}")
        if resp.ndim != 3 or resp.shape[0] != freq.size or resp.shape[1] != resp.shape[2] or resp.shape[1] == 0:
            raise ValueError(
                f"{where}: response has shape {resp.shape}; it must be (K, n, n) = (frequencies, outputs, "
                f"inputs) with K = {freq.size} frequencies and a square n x n matrix"
            )
        check_grid(where, freq, resp)
        freq.setflags(write=False)
        resp.setflags(write=False)
        object.__setattr__(self, "freq_hz", freq)
        object.__setattr__(self, "response", resp)
        if self.theta is not None:
            object.__setattr__(self, "theta", _checked(self.theta, f"{where}: theta", _theta_problem, resp.shape[1]))
        if self.pose is not None:
            object.__setattr__(self, "pose", _checked(self.pose, f"{where}: pose", _pose_problem))

    @property
    def omega_rad_s(self) -> np.ndarray:
        """Angular frequencies in rad/s."""
        return 2.0 * np.pi * self.freq_hz

    @property
    def size(self) -> int:
        """n, the number of outputs (= inputs)."""
        return int(self.response.shape[1])


@dataclass(frozen=True)
class FRFMatrixData(ConfigSet):
    """FRF matrices, one per configuration, of one robot.

    Parameters
    ----------
    configs : tuple of FRFMatrixConfig
        The configurations, names unique, all of the same size n. Frequency grids may differ.
    labels : tuple of str
        The n names of the rows (outputs) and columns (inputs), e.g. the joint numbers
        ``("1", ..., "7")``.
    metadata : mapping of str to str
        Free-form metadata (``units``, ``ts_s``, ``closed_loops``, ...). The keys ``theta.*`` and
        ``pose.*`` are reserved for the file format: give those values to the configurations.
    source : str or None
        Where the data came from (file name), for messages.
    """

    _WHAT = "FRF matrix data"

    configs: tuple[FRFMatrixConfig, ...]
    labels: tuple[str, ...]
    metadata: Mapping[str, str] = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self) -> None:
        configs = tuple(self.configs)
        if not configs:
            raise ValueError("FRF matrix data needs at least one configuration")
        if not all(isinstance(c, FRFMatrixConfig) for c in configs):
            raise ValueError("FRF matrix data configurations must be FRFMatrixConfig objects")
        if isinstance(self.labels, str):
            raise ValueError(f"labels {self.labels!r} must be a sequence of names, not one string")
        labels = tuple(self.labels)
        bad = [lab for lab in labels if not isinstance(lab, str) or not lab.strip()]
        if bad:
            raise ValueError(f"labels must be non-empty strings, got {bad[0]!r}")
        dup = sorted({lab for lab in labels if labels.count(lab) > 1})
        if dup:
            raise ValueError(f"labels must be unique, repeated: {dup}")
        names = [c.name for c in configs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"configuration names must be unique, repeated: {dup}")
        for c in configs:
            if c.size != len(labels):
                raise ValueError(
                    f"configuration '{c.name}' has a {c.size} x {c.size} matrix but there are {len(labels)} labels "
                    f"({', '.join(labels)}); give one label per row and column"
                )
        meta = {str(k): str(v) for k, v in dict(self.metadata).items()}
        reserved = [k for k in meta if k.startswith(_RESERVED_PREFIXES)]
        if reserved:
            raise ValueError(
                f"metadata key '{reserved[0]}' is reserved for the file format; pass theta and pose to "
                "FRFMatrixConfig (theta=..., pose=...) instead"
            )
        object.__setattr__(self, "configs", configs)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "metadata", MappingProxyType(meta))

    def __reduce__(self):
        # the metadata's read-only view cannot be pickled: rebuild from a plain dict (worker processes)
        return (FRFMatrixData, (self.configs, self.labels, dict(self.metadata), self.source))

    # --- construction -----------------------------------------------------------------------

    @classmethod
    def from_arrays(
        cls,
        freq_hz: np.ndarray | Sequence[np.ndarray],
        responses: np.ndarray | Sequence[np.ndarray],
        names: Sequence[str] | None = None,
        labels: Sequence[str] | None = None,
        thetas: Sequence[np.ndarray | None] | None = None,
        poses: Sequence[np.ndarray | None] | None = None,
        metadata: Mapping[str, str] | None = None,
        source: str | None = None,
    ) -> "FRFMatrixData":
        """Build FRF matrix data from arrays.

        Parameters
        ----------
        freq_hz : ndarray (K,) or sequence of ndarrays
            One grid shared by all configurations, or one grid per configuration.
        responses : ndarray (K, n, n), or sequence of ndarrays (K_i, n, n)
            One configuration's matrices, or one per configuration (a 4-D array is read as one
            configuration per entry of its first axis).
        names : sequence of str, optional
            Configuration names; default ``c0, c1, ...``.
        labels : sequence of str, optional
            Row and column names; default ``"1" ... "n"``.
        thetas, poses : sequences, optional
            Per configuration: n scheduling values, joint angles (or None).
        metadata : mapping, optional
        source : str, optional

        Returns
        -------
        FRFMatrixData
        """
        if isinstance(responses, np.ndarray) and responses.ndim == 3:
            resp_list = [responses]
        else:
            resp_list = [np.asarray(r) for r in responses]
        if isinstance(freq_hz, np.ndarray) and freq_hz.ndim == 1:
            freq_list = [freq_hz] * len(resp_list)
        else:
            freq_list = [np.asarray(f) for f in freq_hz]
        count = len(resp_list)
        names = list(names) if names is not None else [f"c{i}" for i in range(count)]
        thetas = list(thetas) if thetas is not None else [None] * count
        poses = list(poses) if poses is not None else [None] * count
        if not len(freq_list) == len(names) == len(thetas) == len(poses) == count:
            raise ValueError(
                f"{count} configuration(s) of responses but {len(freq_list)} frequency grids, {len(names)} names, "
                f"{len(thetas)} theta and {len(poses)} pose entries; give one of each per configuration"
            )
        if labels is None:
            n = resp_list[0].shape[1] if count and resp_list[0].ndim == 3 else 0
            labels = [str(i + 1) for i in range(n)]
        configs = tuple(FRFMatrixConfig(*args) for args in zip(names, freq_list, resp_list, thetas, poses))
        return cls(configs, tuple(labels), metadata or {}, source)

    # --- access -------------------------------------------------------------------------------

    @property
    def size(self) -> int:
        """n, the number of labels (outputs = inputs)."""
        return len(self.labels)

    def index(self, label: str | int) -> int:
        """Position of a row/column: ``label`` is a label (str) or a 0-based position (int)."""
        if isinstance(label, str):
            if label not in self.labels:
                raise KeyError(f"no label '{label}' in FRF matrix data, have: {', '.join(self.labels)}")
            return self.labels.index(label)
        if isinstance(label, (bool, np.bool_)) or not isinstance(label, (int, np.integer)):
            raise TypeError(f"row/column {label!r} must be a label (str) or a 0-based position (int)")
        if not 0 <= int(label) < self.size:
            raise IndexError(
                f"position {label} is outside 0..{self.size - 1}; positions are 0-based, labels are "
                f"{', '.join(self.labels)} (pass a label as a string)"
            )
        return int(label)

    def element(self, output: str | int, input: str | int) -> FRFData:
        """The SISO FRF of one element, ``output`` per unit of ``input``, at every configuration.

        Parameters
        ----------
        output, input : str or int
            Labels, or 0-based positions.

        Returns
        -------
        FRFData
            Configurations named as here; theta = the input's scheduling value; metadata as
            here plus ``output``/``input`` (the labels), ``joint`` on the diagonal, and each
            pose as ``pose.<config>`` (the layout of a single-joint file).
            Raises ValueError if the element is exactly zero somewhere (FRFData refuses that).
        """
        o, i = self.index(output), self.index(input)
        return self._siso(
            [(c.name, c.freq_hz, c.response[:, o, i], c.theta, c.pose) for c in self.configs],
            i, {"output": self.labels[o], "input": self.labels[i]} | ({"joint": self.labels[i]} if o == i else {}),
        )

    def column(self, input: str | int) -> FRFData:
        """Every output's response to one input, as one SISO data set.

        Returns
        -------
        FRFData
            One configuration per (configuration, output), named ``<config>/<output label>``, in
            configuration then label order; theta = the input's scheduling value; metadata
            ``input`` = the label.
        """
        i = self.index(input)
        rows = [(f"{c.name}/{lab}", c.freq_hz, c.response[:, o, i], c.theta, None)
                for c in self.configs for o, lab in enumerate(self.labels)]
        return self._siso(rows, i, {"input": self.labels[i]})

    def _siso(self, rows: list, i: int, extra: dict[str, str]) -> FRFData:
        meta = dict(self.metadata) | extra
        for name, *_, pose in rows:
            if pose is not None:
                meta[f"pose.{name}"] = " ".join(repr(v) for v in pose.tolist())
        names = [r[0] for r in rows]
        thetas = [None if r[3] is None else float(r[3][i]) for r in rows]
        return FRFData.from_arrays([r[1] for r in rows], [r[2] for r in rows], names, thetas, meta, self.source)

    def with_source(self, source: str) -> "FRFMatrixData":
        """A copy naming another source."""
        return FRFMatrixData(self.configs, self.labels, self.metadata, source)

    # --- files --------------------------------------------------------------------------------

    _WHAT_FILE = "FRF matrix file"  # how messages name a file of this type

    @classmethod
    def _parse_text(cls, data: str | bytes, source: str, default_name: str) -> "FRFMatrixData":
        return _parse(data, source, default_name)

    def to_text(self) -> str:
        """The data as CSV text, ``config,freq_hz,output,input,re,im``, exact on reading back.

        Rows run over configurations, then frequencies, then outputs, then inputs, in order.

        Raises
        ------
        ValueError
            If a name, label or metadata entry cannot be written so that it reads back unchanged.
        """
        out = io.StringIO()
        write_metadata(out, self.metadata, _IN_METADATA)
        for c in self.configs:
            for prefix, vec in (("theta", c.theta), ("pose", c.pose)):
                if vec is not None:
                    check_key(f"{prefix}.{c.name}", f"configuration name {c.name!r} (it keys the {prefix} line)", _IN_METADATA)
                    out.write(f"# {prefix}.{c.name}: {' '.join(map(repr, vec.tolist()))}\n")
        out.write(HEADER + "\n")
        for lab in self.labels:
            check_writable(lab, "label")
        n = self.size
        pairs = [f"{csv_field(o)},{csv_field(i)}" for o in self.labels for i in self.labels]
        for c in self.configs:
            check_writable(c.name, "configuration name")
            name = csv_field(c.name)
            freq = np.repeat(np.array(list(map(repr, c.freq_hz.tolist())), dtype=object), n * n)
            flat = c.response.reshape(-1)
            real = map(repr, flat.real.tolist())
            imag = map(repr, flat.imag.tolist())
            out.writelines(
                f"{name},{f},{p},{r},{i}\n" for f, p, r, i in zip(freq, pairs * c.freq_hz.size, real, imag)
            )
        return out.getvalue()

# --- CSV format -----------------------------------------------------------------------------

_LAYOUT = Layout(
    header=HEADER,
    keys=("freq_hz", "output", "input"),
    known=("config", "freq_hz", "output", "input", "re", "im", "mag_db", "mag", "phase_deg"),
    note="the config column is optional, any order",
    unknown_hints={"theta": " (theta goes into '# theta.<config>: v1 ... vn' metadata lines, one value per label)"},
    other_type_columns=("output", "input"),
    other_type_hint=" (a single-joint FRF file? read it with FRFData)",
    numbers_anywhere=True,
)
_IN_METADATA = " to an FRF matrix file's metadata"  # where write errors say the key was to go


def _parse(data: str | bytes, source: str, default_name: str) -> FRFMatrixData:
    """Parse and validate a whole FRF matrix file; any problem raises one ValueError naming file and line."""

    def fail(line: int, message: str) -> ValueError:
        return ValueError(f"FRF matrix file '{source}', line {line}: {message}")

    table = read_table(data, fail, _LAYOUT)
    lines = table.lines
    give = "give every row one"
    names = table.names("config", "configuration name", give) if "config" in table.cells else [default_name] * table.n_rows
    outputs = table.names("output", "output label", give)
    inputs = table.names("input", "input label", give)
    codes, order, first = first_appearance(names)
    out_codes, labels, _ = first_appearance(outputs)
    in_index = {lab: k for k, lab in enumerate(labels)}
    stray = [k for k, lab in enumerate(inputs) if lab not in in_index]
    if stray:
        k = stray[0]
        raise fail(
            lines[k],
            f"input '{inputs[k]}' never appears as an output; the matrix is square, with the same labels as outputs "
            f"and inputs (outputs here: {', '.join(labels)})",
        )
    in_codes = np.fromiter((in_index[lab] for lab in inputs), dtype=np.intp, count=len(inputs))
    n = len(labels)
    freq = table.frequencies()
    response = table.response()
    # Per element of a configuration, in file order: strictly increasing frequencies.
    table.increasing((codes * n + out_codes) * n + in_codes,
                     lambda k: f"output '{outputs[k]}', input '{inputs[k]}' of configuration '{names[k]}'", "for")

    configs = []
    for c, name in enumerate(order):
        rows_c = np.flatnonzero(codes == c)
        grid, matrix = _matrix(name, freq[rows_c], response[rows_c], out_codes[rows_c], in_codes[rows_c], labels,
                               lambda i: lines[rows_c[i]], lines[first[c]], fail)
        configs.append([name, grid, matrix, None, None])
    free = _per_config_metadata(table, configs, order, labels)

    built = []
    for c, args in enumerate(configs):
        try:
            built.append(FRFMatrixConfig(*args))
        except ValueError as err:
            raise fail(lines[first[c]], str(err)) from None
    return FRFMatrixData(tuple(built), tuple(labels), free, source)


def _matrix(name: str, freq: np.ndarray, response: np.ndarray, out_codes: np.ndarray, in_codes: np.ndarray,
            labels: list[str], line_of: Callable[[int], int], first_line: int, fail: Fail) -> tuple[np.ndarray, np.ndarray]:
    """One configuration's rows as its grid and (K, n, n) matrices, every element at every frequency."""
    n = len(labels)
    grid, k_of = np.unique(freq, return_inverse=True)
    if grid.size < MIN_POINTS_PER_CONFIG:
        raise fail(
            first_line,
            f"configuration '{name}' has {grid.size} frequency point(s), at least {MIN_POINTS_PER_CONFIG} are needed",
        )
    cell = (k_of * n + out_codes) * n + in_codes
    if cell.size != grid.size * n * n:  # no duplicates (checked before), so some cell is missing
        filled = np.zeros(grid.size * n * n, dtype=bool)
        filled[cell] = True
        missing = int(np.argmin(filled))
        km, om, im = missing // (n * n), (missing // n) % n, missing % n
        raise fail(
            line_of(int(np.argmax(k_of == km))),
            f"configuration '{name}' has no row for output '{labels[om]}', input '{labels[im]}' at "
            f"{float(grid[km])!r} Hz (this line has that frequency); every frequency needs all {n} x {n} elements",
        )
    matrix = np.empty(grid.size * n * n, dtype=complex)
    matrix[cell] = response
    return grid, matrix.reshape(grid.size, n, n)


def _per_config_metadata(table: Table, configs: list[list], order: list[str], labels: list[str]) -> dict[str, str]:
    """Fill each configuration's theta and pose from its ``theta.<config>`` and ``pose.<config>``
    metadata lines; return the other (free) metadata."""
    by_name = {name: c for c, name in enumerate(order)}
    free: dict[str, str] = {}
    for key, value in table.metadata.items():
        prefix = next((p for p in _RESERVED_PREFIXES if key.startswith(p)), None)
        if prefix is None:
            free[key] = value
            continue
        line, name = table.meta_lines[key], key[len(prefix):]
        if name not in by_name:
            raise table.fail(
                line,
                f"metadata '{key}' names configuration '{name}', which has no rows; configurations: {', '.join(order)}",
            )
        what = f"metadata '{key}'"
        try:
            vec = _parse_theta(value, what, labels) if prefix == "theta." else parse_pose(value, what)
        except ValueError as err:
            raise table.fail(line, str(err)) from None
        configs[by_name[name]][3 if prefix == "theta." else 4] = vec
    return free

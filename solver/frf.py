"""Frequency-response data: one FRF per robot configuration, immutable.

Units: frequency in Hz (``freq_hz``), angular frequency derived in rad/s (``omega_rad_s``);
responses are complex, motor torque -> link angle (rad/Nm unless the metadata says otherwise).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Sequence

import numpy as np

MIN_POINTS_PER_CONFIG = 5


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


@dataclass(frozen=True)
class FRFData:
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
    def names(self) -> list[str]:
        """Configuration names in order."""
        return [c.name for c in self.configs]

    @property
    def thetas(self) -> list[float | None]:
        """Scheduling values in order (None where not given)."""
        return [c.theta for c in self.configs]

    @property
    def joint(self) -> str | None:
        """The joint named in the metadata, if any."""
        return self.metadata.get("joint")

    @property
    def ts_s(self) -> float | None:
        """The sample time from the metadata, if known."""
        value = self.metadata.get("ts_s")
        return float(value) if value is not None else None

    @property
    def freq_range_hz(self) -> tuple[float, float]:
        """Lowest and highest frequency over all configurations."""
        return (min(c.freq_hz[0] for c in self.configs), max(c.freq_hz[-1] for c in self.configs))

    def config(self, name: str) -> FRFConfig:
        """The configuration called ``name``."""
        for c in self.configs:
            if c.name == name:
                return c
        raise KeyError(f"no configuration '{name}' in FRF data, have: {', '.join(self.names)}")

    def with_source(self, source: str) -> "FRFData":
        """A copy naming another source."""
        return FRFData(self.configs, self.metadata, source)

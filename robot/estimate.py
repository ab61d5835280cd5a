"""FRF estimation by periodic averaging, from simulated runs or a user's time-domain log.

With a periodic excitation r (added to the torque of a stabilizing feedback loop) the record is
cut into periods, the first ``discard_periods`` are dropped (transient), and the spectra of the
remaining periods are averaged. At the excited lines

    G = Y / U = (Y / R) / (U / R)

which is the closed-loop indirect estimate: the loop's noise, uncorrelated with r, averages out
of both spectra, so the feedback does not bias G. The spread of the per-period spectra gives the
noise level of G at every line (``std``), and a coherence-like SNR.

A nonlinearity in the loop (Coulomb friction) adds distortions that are periodic too: period
averaging keeps them. :func:`realizations_frf` averages Y/R and U/R over several random-phase
realizations instead, which converges to the best linear approximation, and its spread across
realizations measures noise and nonlinear distortion together.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from fjrtune.solver.frf import FRFData

from ._multisine import Multisine

MAX_LOG_BYTES = 200_000_000


@dataclass(frozen=True)
class PeriodicFRF:
    """FRF at the excited lines of one record.

    Attributes
    ----------
    freq_hz, response : ndarray
        Lines and G there.
    std : ndarray
        Standard deviation of ``response`` estimated from the period-to-period spread (nan with
        a single period).
    n_periods : int
        Periods averaged.
    n_realizations : int
        Random-phase realizations the periods belong to.
    """

    freq_hz: np.ndarray
    response: np.ndarray
    std: np.ndarray
    n_periods: int
    n_realizations: int = 1

    @property
    def rel_std(self) -> np.ndarray:
        return self.std / np.abs(self.response)


def periodic_frf(u: np.ndarray, y: np.ndarray, period_samples: int, ts_s: float,
                 lines: np.ndarray | None = None, discard_periods: int = 1,
                 f_max_hz: float | None = None, where: str = "record") -> PeriodicFRF:
    """Estimate G = Y/U by averaging the spectra of whole periods.

    Parameters
    ----------
    u, y : ndarray (n,)
        Input (motor torque) and output (link angle) samples.
    period_samples : int
        Samples per excitation period.
    ts_s : float
    lines : ndarray of int, optional
        Excited DFT bins of one period. Default: detected as the bins whose averaged input is
        well above its period-to-period noise.
    discard_periods : int
        Leading periods dropped as transient.
    f_max_hz : float, optional
        Drop lines above this frequency.
    where : str
        Name of the record for error messages.
    """
    u, u_scale = _normalized(u, "u", where)
    y, y_scale = _normalized(y, "y", where)
    n_per = int(period_samples)
    if n_per < 8:
        raise ValueError(f"{where}: period of {n_per} samples is too short (need >= 8)")
    if discard_periods < 0:
        raise ValueError(f"{where}: {discard_periods} discarded periods; give 0 or more")
    total = u.size // n_per
    usable = total - int(discard_periods)
    if usable < 1:
        raise ValueError(
            f"{where}: {u.size} samples hold {total} period(s) of {n_per} samples; need more than the "
            f"{discard_periods} discarded transient period(s). Record longer or pass a shorter period")
    seg = slice(int(discard_periods) * n_per, total * n_per)
    up = np.fft.rfft(u[seg].reshape(usable, n_per), axis=1)
    yp = np.fft.rfft(y[seg].reshape(usable, n_per), axis=1)
    if lines is None:
        um = up.mean(axis=0)
        mag = np.abs(um)
        mag[0] = 0.0
        floor = 1e-3 * mag.max()
        if usable > 1:
            var_u = np.sum(np.abs(up - um) ** 2, axis=0) / (usable - 1)
            snr_ok = mag > 10.0 * np.sqrt(var_u / usable)
        else:
            snr_ok = mag > 1e-2 * mag.max()
        lines = np.flatnonzero((mag > floor) & snr_ok)
    lines = np.asarray(lines, dtype=int)
    lines = lines[(lines > 0) & (lines < n_per // 2)]
    freq = lines / (n_per * ts_s)
    if f_max_hz is not None:
        keep = freq <= f_max_hz
        lines, freq = lines[keep], freq[keep]
    if lines.size == 0:
        raise ValueError(f"{where}: no excited frequency lines found in the input u; is u a periodic excitation "
                         f"with period {n_per * ts_s:g} s?")
    g, std = _ratio_of_means(up[:, lines], yp[:, lines], where)
    g, std = _rescaled(g, std, y_scale / u_scale, where)
    return PeriodicFRF(freq, g, std, usable)


def _normalized(x: np.ndarray, name: str, where: str) -> tuple[np.ndarray, float]:
    """``x / max|x|`` and that scale: spectra of values near 1e300 would overflow (inf, then NaN)."""
    x = np.asarray(x, dtype=float)
    scale = float(np.max(np.abs(x))) if x.size else 0.0
    if not np.isfinite(scale):
        raise ValueError(f"{where}: {name} holds a value that is not finite; NaN and inf are not allowed")
    if scale == 0.0:
        raise ValueError(f"{where}: {name} is zero throughout; {'it must hold the periodic excitation' if name == 'u' else 'was the output logged?'}")
    return x / scale, scale


def _rescaled(g: np.ndarray, std: np.ndarray, ratio: float, where: str) -> tuple[np.ndarray, np.ndarray]:
    """G and its spread back in the log's units (y per u); refused when they overflow."""
    with np.errstate(over="ignore", invalid="ignore"):
        g, std = g * ratio, std * ratio
    if not (np.isfinite(ratio) and np.all(np.isfinite(g))):
        raise ValueError(f"{where}: the response y/u overflows a float ({ratio:.3g} y per u); give u and y in "
                         "units that keep their ratio below 1e300 (e.g. Nm and rad)")
    return g, std


def realizations_frf(u: np.ndarray, y: np.ndarray, excitations: Sequence[Multisine], n_periods: int,
                     lead_samples: int, where: str = "record") -> PeriodicFRF:
    """Best linear approximation G from random-phase realizations recorded back to back.

    The record holds, for each excitation in turn, ``lead_samples`` of cyclic prefix (dropped:
    transient) and ``n_periods`` periods. Per realization m the period-averaged spectra are
    normalized by the excitation's own spectrum R_m, and

        G = mean_m(Y_m / R_m) / mean_m(U_m / R_m),

    the closed-loop indirect estimate of the best linear approximation. ``std`` comes from the
    spread across realizations (noise and nonlinear distortion), or across periods with a single
    realization.

    Parameters
    ----------
    u, y : ndarray (n,)
        Input (motor torque) and output (link angle) samples.
    excitations : sequence of Multisine
        The realizations, in recording order; same lines and period.
    n_periods : int
        Whole periods per realization after its lead-in.
    lead_samples : int
    where : str
        Name of the record for error messages.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    first = excitations[0]
    n_per, lines = first.period_samples, first.lines
    if any(e.period_samples != n_per or not np.array_equal(e.lines, lines) for e in excitations):
        raise ValueError(f"{where}: realizations must share the period and the excited lines")
    block = int(lead_samples) + int(n_periods) * n_per
    if u.size != len(excitations) * block or y.size != u.size:
        raise ValueError(f"{where}: {u.size} input and {y.size} output samples; {len(excitations)} realizations of "
                         f"{lead_samples} + {n_periods} x {n_per} samples need {len(excitations) * block}")
    rows_u, rows_y = [], []
    for m, exc in enumerate(excitations):
        seg = slice(m * block + int(lead_samples), (m + 1) * block)
        up = np.fft.rfft(u[seg].reshape(n_periods, n_per), axis=1)[:, lines]
        yp = np.fft.rfft(y[seg].reshape(n_periods, n_per), axis=1)[:, lines]
        r = exc.line_spectrum
        if len(excitations) == 1:
            rows_u.extend(up / r)
            rows_y.extend(yp / r)
        else:
            rows_u.append(up.mean(axis=0) / r)
            rows_y.append(yp.mean(axis=0) / r)
    g, std = _ratio_of_means(np.array(rows_u), np.array(rows_y), where)
    return PeriodicFRF(first.freq_hz, g, std, len(excitations) * int(n_periods), len(excitations))


def _ratio_of_means(up: np.ndarray, yp: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """G = mean(Y) / mean(U) over the rows (blocks) and its standard deviation (delta method)."""
    n = up.shape[0]
    um, ym = up.mean(axis=0), yp.mean(axis=0)
    if np.any(np.abs(um) == 0):
        raise ValueError(f"{where}: input has no energy at some excited line")
    g = ym / um
    if n < 2:
        return g, np.full(g.shape, np.nan)
    var_u = np.sum(np.abs(up - um) ** 2, axis=0) / (n - 1)
    var_y = np.sum(np.abs(yp - ym) ** 2, axis=0) / (n - 1)
    cov = np.sum((yp - ym) * np.conj(up - um), axis=0) / (n - 1)
    var_g = (var_y + np.abs(g) ** 2 * var_u - 2 * np.real(np.conj(g) * cov)) / (n * np.abs(um) ** 2)
    return g, np.sqrt(np.maximum(var_g, 0.0))


# ----------------------------------------------------------------------------- user logs
@dataclass(frozen=True)
class TimeLog:
    """A time-domain log: per configuration, t, u, y."""

    ts_s: float
    records: tuple[tuple[str, np.ndarray, np.ndarray], ...]  # (config, u, y)


def read_log(path: str | Path) -> TimeLog:
    """Read a CSV log with columns ``t,u,y`` and an optional ``config``.

    ``t`` in s, uniformly sampled and strictly increasing within each configuration; ``u`` the
    motor torque (Nm), ``y`` the link angle (rad). Rows of one configuration must be contiguous.

    Raises
    ------
    ValueError
        Naming the file, the line and the problem.
    """
    path = Path(path)
    where = f"log '{path}'"
    try:
        size = path.stat().st_size
        if size > MAX_LOG_BYTES:
            raise ValueError(f"{where}: {size} bytes, over the {MAX_LOG_BYTES} byte limit")
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ValueError(f"{where}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{where}: not UTF-8 text; expected a CSV file with columns t,u,y[,config]") from None
    return parse_log(text, where)


def parse_log(text: str, where: str = "log") -> TimeLog:
    """Parse log CSV text (see :func:`read_log`)."""
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"{where}: empty; expected a header line 't,u,y[,config]' and samples")
    header_no, header = lines[0]
    cols = [c.strip().lower() for c in next(csv.reader([header]))]
    missing = [c for c in ("t", "u", "y") if c not in cols]
    if missing:
        raise ValueError(f"{where}, line {header_no}: header {header!r} lacks column(s) {', '.join(missing)}; "
                         "expected columns t,u,y and optionally config")
    it, iu, iy = cols.index("t"), cols.index("u"), cols.index("y")
    ic = cols.index("config") if "config" in cols else None
    reader = csv.reader(io.StringIO("\n".join(ln for _, ln in lines[1:])))
    t, u, y, cfg = [], [], [], []
    for (line_no, _), row in zip(lines[1:], reader):
        if len(row) != len(cols):
            raise ValueError(f"{where}, line {line_no}: {len(row)} fields, the header has {len(cols)}")
        vals = []
        for name, idx in (("t", it), ("u", iu), ("y", iy)):
            try:
                v = float(row[idx])
            except ValueError:
                raise ValueError(f"{where}, line {line_no}: {name}={row[idx].strip()!r} is not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"{where}, line {line_no}: {name}={row[idx].strip()} must be finite")
            vals.append(v)
        t.append(vals[0]); u.append(vals[1]); y.append(vals[2])
        cfg.append(row[ic].strip() if ic is not None else "c0")
    if len(t) < 16:
        raise ValueError(f"{where}: only {len(t)} samples; a periodic estimate needs at least two whole periods")
    t_a, u_a, y_a = np.array(t), np.array(u), np.array(y)
    line_nos = np.array([n for n, _ in lines[1:]][: len(t)])
    records = []
    seen: set[str] = set()
    ts_all = []
    cfg_a = np.array(cfg, dtype=object)
    bounds = np.flatnonzero(cfg_a[1:] != cfg_a[:-1]) + 1
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(cfg)]):
        name = cfg_a[lo]
        if not name:
            raise ValueError(f"{where}, line {line_nos[lo]}: empty config name")
        if name in seen:
            raise ValueError(f"{where}, line {line_nos[lo]}: configuration '{name}' appears again after other "
                             "configurations; keep each configuration's rows together")
        seen.add(name)
        tt = t_a[lo:hi]
        dt = np.diff(tt)
        if tt.size < 16:
            raise ValueError(f"{where}: configuration '{name}' has only {tt.size} samples")
        if np.any(dt <= 0):
            k = int(np.argmax(dt <= 0))
            raise ValueError(f"{where}, line {line_nos[lo + k + 1]}: time {tt[k + 1]} s does not increase "
                             f"(previous {tt[k]} s); t must be strictly increasing")
        ts = float(np.median(dt))
        jitter = np.abs(dt - ts) > 0.01 * ts
        if np.any(jitter):
            k = int(np.argmax(jitter))
            raise ValueError(f"{where}, line {line_nos[lo + k + 1]}: sample interval {dt[k]:.6g} s differs from "
                             f"the median {ts:.6g} s; the log must be uniformly sampled (resample it first)")
        ts_all.append(ts)
        records.append((str(name), u_a[lo:hi], y_a[lo:hi]))
    if max(ts_all) - min(ts_all) > 1e-6 * max(ts_all):
        raise ValueError(f"{where}: configurations have different sample times {sorted(set(ts_all))} s")
    return TimeLog(float(np.mean(ts_all)), tuple(records))


def detect_period(u: np.ndarray, where: str = "record") -> int:
    """The excitation period in samples, from the autocorrelation of ``u``."""
    x, _ = _normalized(u, "u", where)  # the autocorrelation squares it: 1e200 would overflow
    x = x - np.mean(x)
    n = x.size
    spec = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(np.abs(spec) ** 2)[: n]
    if ac[0] <= 0:
        raise ValueError(f"{where}: input u is constant; it must hold a periodic excitation")
    # normalize by overlap length so long lags are not penalized
    ac = ac / ac[0] * n / np.maximum(n - np.arange(n), 1)
    lo, hi = 8, n // 2
    if hi <= lo:
        raise ValueError(f"{where}: too short to find a period; pass --period")
    seg = ac[lo:hi + 1]
    best = float(seg.max())
    if best < 0.8:
        raise ValueError(f"{where}: u does not look periodic (best autocorrelation {best:.2f} < 0.8 "
                         "within half the record); pass --period SECONDS")
    # the first lag reaching 95 % of the best: the fundamental period, not a multiple
    cand = np.flatnonzero(seg >= 0.95 * best)[0]
    k = cand
    while k + 1 < seg.size and seg[k + 1] > seg[k]:
        k += 1
    return int(lo + k)


def estimate_log(log: TimeLog, period_s: float | None = None, discard_periods: int = 1,
                 joint: str | None = None, source: str | None = None, f_max_hz: float | None = None) -> FRFData:
    """FRFs of every configuration in a log, by periodic averaging (see :func:`periodic_frf`)."""
    names, freqs, resps = [], [], []
    noise = []
    for name, u, y in log.records:
        where = f"configuration '{name}'"
        if period_s is not None:
            if not (period_s > 0 and math.isfinite(period_s)):
                raise ValueError(f"period {period_s} s must be positive")
            record_s = u.size * log.ts_s
            if period_s > record_s:
                raise ValueError(f"{where}: period {period_s:g} s is longer than its record ({record_s:g} s, "
                                 f"{u.size} samples); give the excitation period in s (--period)")
            n_per = int(round(period_s / log.ts_s))
            if n_per < 8:
                raise ValueError(f"{where}: period {period_s:g} s is {n_per} sample(s) of {log.ts_s:g} s; a period "
                                 "needs >= 8 samples (give the excitation period in s)")
        else:
            n_per = detect_period(u, where)
        est = periodic_frf(u, y, n_per, log.ts_s, discard_periods=discard_periods, f_max_hz=f_max_hz, where=where)
        names.append(name)
        freqs.append(est.freq_hz)
        resps.append(est.response)
        noise.append(float(np.nanmedian(est.rel_std)) if est.n_periods > 1 else float("nan"))
    meta = {"units": "rad/Nm", "ts_s": repr(log.ts_s), "source": source or "log",
            "estimate": f"periodic averaging, first {discard_periods} period(s) discarded",
            "noise_rel_std_median": ";".join(f"{n}={v:.3g}" for n, v in zip(names, noise))}
    if joint is not None:
        meta["joint"] = str(joint)
    return FRFData.from_arrays(freqs, resps, names=names, metadata=meta, source=source)

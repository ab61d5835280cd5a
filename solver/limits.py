"""What one design may cost: limits on the size of the FRF data handed to the synthesis.

The upload limit (20 MiB, about 250 000 rows) does not bound the work: the synthesis solves its
convex subproblems on working sets of 12 or more points per configuration per constraint kind, so
each subproblem grows with the number of configurations, and the initial-controller search
and the exact checks evaluate every candidate on every point, so memory grows with the total number
of points. The multi-start runs its descents within a time budget, so the limits are set where a design at
the limits stays near that budget and within a few hundred MB; without them a large file took
minutes and many GB. ``benchmarks/bench_limits.py`` measures a design at the limits.
"""

from __future__ import annotations

from .frf import FRFData

# Configurations designed at once: the subproblem has ~20 rows per configuration per cone kind.
MAX_CONFIGS = 32
# Frequency points of one configuration: measured FRFs need a few hundred log-spaced lines.
MAX_POINTS_PER_CONFIG = 2000
# All points together: peak memory ~30 kB per point (initial search over candidate controllers).
MAX_TOTAL_POINTS = 8000
# Frequencies a design can work with: the s-polynomials are scaled by the band's geometric centre
# and the Nyquist test extends the data three decades down, which underflows near 1e-300 Hz.
MIN_FREQ_HZ, MAX_FREQ_HZ = 1e-6, 1e9
# Controller orders a design takes (numerator and denominator, without the integrator): above 6
# the data rarely vouch for the extra poles and zeros.
MIN_ORDER, MAX_ORDER = 0, 6


def check_design_size(frf: FRFData) -> None:
    """Refuse FRF data too large to design on within seconds and bounded memory.

    Parameters
    ----------
    frf : FRFData

    Raises
    ------
    ValueError
        Naming the data, the count over its limit, the limit and the fix (fewer configurations,
        or resampling to at most so many points per configuration), or frequencies outside
        ``MIN_FREQ_HZ`` .. ``MAX_FREQ_HZ``.
    """
    where = f"FRF file '{frf.source}'" if frf.source else "FRF data"
    f_lo, f_hi = frf.freq_range_hz
    if not (MIN_FREQ_HZ <= f_lo and f_hi <= MAX_FREQ_HZ):
        raise ValueError(
            f"{where}: frequencies span {f_lo:.3g} to {f_hi:.3g} Hz, a design needs them within "
            f"{MIN_FREQ_HZ:g} to {MAX_FREQ_HZ:g} Hz; check that the freq_hz column is in Hz"
        )
    n_configs = len(frf.configs)
    if n_configs > MAX_CONFIGS:
        raise ValueError(
            f"{where}: {n_configs} configurations, at most {MAX_CONFIGS} can be designed at once; "
            f"keep <= {MAX_CONFIGS} configurations that span the range of poses (e.g. one in every "
            f"{-(-n_configs // MAX_CONFIGS)})"
        )
    counts = [c.freq_hz.size for c in frf.configs]
    worst = max(range(n_configs), key=counts.__getitem__)
    if counts[worst] > MAX_POINTS_PER_CONFIG:
        raise ValueError(
            f"{where}: configuration '{frf.configs[worst].name}' has {counts[worst]} frequency points, "
            f"at most {MAX_POINTS_PER_CONFIG} per configuration; resample to <= {MAX_POINTS_PER_CONFIG} "
            "points (a few hundred log-spaced lines are enough)"
        )
    total = sum(counts)
    if total > MAX_TOTAL_POINTS:
        per = MAX_TOTAL_POINTS // n_configs
        raise ValueError(
            f"{where}: {total} frequency points in all ({n_configs} configurations), at most "
            f"{MAX_TOTAL_POINTS}; resample to <= {per} points per configuration or use fewer configurations"
        )

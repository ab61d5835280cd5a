"""Analysis of a controller on FRF data: margins, peaks, bandwidth, Nyquist stability per configuration.

Frequencies in Hz (``*_hz``) or rad/s (``omega_rad_s``); margins linear, phases in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _spec_check as spec_check
from .controller import Controller
from .frf import FRFConfig, FRFData
from .specs import Spec


@dataclass(frozen=True)
class ConfigAnalysis:
    """Closed-loop figures of one configuration.

    Attributes
    ----------
    name, theta : configuration name and scheduling value.
    freq_hz : ndarray (N,)
    L, S, T, U : ndarray (N,), complex
        Loop gain G C, sensitivity 1/(1+L), complementary sensitivity L/(1+L), C S.
    gain_margin : float
        1/|L| at the negative-real-axis crossing closest to gain 1 in log terms (inf if none).
    phase_margin_deg : float
        Phase margin at the gain crossover with the smallest |margin| (inf if none).
    modulus_margin : float
        min |1 + L| (= 1 / max |S|).
    circle_distance : float or None
        min |L + sigma| - r_m (>= 0 when the margin circle is respected); None without a spec.
    peak_s, peak_t, peak_u : float
        max |S|, max |T|, max |U|.
    bandwidth_hz : float or None
        Lowest frequency at which |T| falls below 1/sqrt(2) (-3 dB); None if it never does.
    crossover_hz : float or None
        Lowest frequency at which |L| falls through 1.
    stable : bool
        Closed-loop stability by the Nyquist criterion on the data.
    min_stiffness : float
        The dynamic stiffness reached: min of 1 / |G S| = |1/G + C| (the data's input per output,
        Nm/rad for a torque-to-angle FRF; G S = G / (1 + L), the process sensitivity) over the
        data, the plant's low-frequency asymptote below it (as the Nyquist test extends it) and,
        for an integrating plant, w -> 0 (C(0)).
    stiffness_freq_hz : float
        Where that minimum lies (0 for w -> 0; below ``freq_hz[0]`` on the asymptote).
    zeta_rad_s : float
        The largest zeta with |zeta / (j w) S| <= 1: min w |1 + L| over the data lines and, for a
        loop with an integrator, the :func:`spec_extension` below them (as the synthesis holds it).
    closed_loop_unstable_poles : int
        Z = P - (winding of 1 + L around 0); 0 when stable; ``NYQUIST_NOT_EVALUATED`` (-1) when
        L is not finite somewhere, so that the criterion cannot be evaluated (then not stable).
    C, G : ndarray (N,), complex, or None
        The controller's and the plant's response on ``freq_hz`` (for :meth:`activities`).
    """

    name: str
    theta: float | None
    freq_hz: np.ndarray
    L: np.ndarray
    S: np.ndarray
    T: np.ndarray
    U: np.ndarray
    gain_margin: float
    phase_margin_deg: float
    modulus_margin: float
    circle_distance: float | None
    peak_s: float
    peak_t: float
    peak_u: float
    bandwidth_hz: float | None
    crossover_hz: float | None
    stable: bool
    closed_loop_unstable_poles: int
    min_stiffness: float = float("inf")
    stiffness_freq_hz: float | None = None
    zeta_rad_s: float = float("nan")
    C: np.ndarray | None = None
    G: np.ndarray | None = None

    def activities(self, spec: Spec) -> dict[str, np.ndarray]:
        """Each spec term's activity on the data lines (:func:`fjrtune.solver._spec_check.activities`)."""
        return spec_check.activities(spec, 2 * np.pi * self.freq_hz, 1.0, self.L, self.C, self.G)

    @property
    def nyquist_evaluated(self) -> bool:
        """False when the loop gain is not finite somewhere and stability cannot be judged."""
        return self.closed_loop_unstable_poles != NYQUIST_NOT_EVALUATED

    def stability_text(self) -> str:
        """Closed-loop stability of this configuration in words."""
        if not self.nyquist_evaluated:
            bad = self.freq_hz[~np.isfinite(self.L)]
            where = f"at {bad[0]:.4g} Hz" if bad.size else "below the data (low-frequency extension)"
            return ("closed-loop stability cannot be evaluated: the loop gain L = G C is not a finite number "
                    f"{where} (the controller's response overflows)")
        if self.stable:
            return "closed loop stable"
        return f"closed loop unstable ({self.closed_loop_unstable_poles} unstable poles by the Nyquist criterion)"

    def summary(self) -> dict:
        """Scalar figures as a JSON-ready dict (the gains file's ``achieved.configs`` entry)."""
        return {
            "name": self.name,
            "theta": self.theta,
            "gain_margin": _finite_or_none(self.gain_margin),
            "phase_margin_deg": _finite_or_none(self.phase_margin_deg),
            "modulus_margin": self.modulus_margin,
            "circle_distance": self.circle_distance,
            "peak_s": self.peak_s,
            "peak_t": self.peak_t,
            "peak_u": self.peak_u,
            "bandwidth_hz": self.bandwidth_hz,
            "crossover_hz": self.crossover_hz,
            "min_stiffness": _finite_or_none(self.min_stiffness),
            "stiffness_freq_hz": self.stiffness_freq_hz,
            "zeta_rad_s": _finite_or_none(self.zeta_rad_s),
            "stable": self.stable,
        }


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _wrap(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap to (-pi, pi]."""
    return np.pi - np.remainder(np.pi - np.asarray(angle_rad), 2 * np.pi)


def estimate_integrators(config: FRFConfig) -> int:
    """Integrators the data shows at its low end, read off the phase of the lowest line
    (-90 deg per integrator), in 0..3.

    The phase rather than the slope: a rigid body with friction, 1/(s (J s + B)), has slope -2 above
    B/J but phase -90 deg below it, and the low-frequency extension of the Nyquist test must continue
    the data's phase consistently.
    """
    # modulo 4 quarter turns: -180 deg read as +179 deg is still 2, -270 deg read as +90 deg is 3
    return int(np.round(-np.angle(config.response[0]) / (np.pi / 2))) % 4


# What nyquist_unstable_poles returns for a loop that is not finite everywhere: no count exists.
NYQUIST_NOT_EVALUATED = -1

# The Nyquist test extends each configuration below its lowest frequency by this many decades,
# with the plant's low-frequency asymptote and the controller's exact response.
LOW_EXTENSION_DECADES = 3.0
LOW_EXTENSION_POINTS = 40


# The spec is also held this many decades below each configuration's lowest line, on the plant's
# low-frequency asymptote, at this many points, and zeta is read there too (for a loop with an
# integrator): |W_S S| <= 1 is checked only where it is evaluated, and on data that start near or
# above the heaviest configuration's crossover a loop with |L| << 1 everywhere scored zeta = the
# lowest line (docs/method.md, "The low end of the data"). Two decades: a loop that does nothing
# then scores a hundredth of the lowest line. 20 points per decade: a loop crossing over there is
# followed closely (tests/test_low_end.py: the design's zeta is its zeta on the true plants; with
# fewer points per decade it scored well above it).
SPEC_EXTENSION_DECADES = 2.0
SPEC_EXTENSION_POINTS = 40
# The limit w -> 0 is taken this factor below each configuration's lowest line.
DC_FACTOR = 1e-6


def spec_extension(config: FRFConfig, integrators: int) -> tuple[np.ndarray, np.ndarray]:
    """The points below the data where the spec is held (increasing): w -> 0 (DC_FACTOR below the
    lowest line, where an integrating plant's G S -> 1 / C(0)) and SPEC_EXTENSION_POINTS up to the
    lowest line, with the plant's asymptote (:func:`low_frequency_extension`)."""
    w, g = low_frequency_extension(config, integrators, SPEC_EXTENSION_DECADES, SPEC_EXTENSION_POINTS)
    return np.r_[config.omega_rad_s[0] * DC_FACTOR, w], np.r_[config.response[0] * (1.0 / DC_FACTOR) ** integrators, g]


def low_frequency_extension(config: FRFConfig, integrators: int, decades: float = LOW_EXTENSION_DECADES,
                            points: int = LOW_EXTENSION_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies below the data and the plant's asymptote there.

    G(j w) ~ G(j w_0) (w_0 / w)^m (j^-m phase included) with m = ``integrators``: what the data's low
    end says, extended so that controller dynamics below the data (a PI zero, a crossover at the
    band edge) are followed by the Nyquist test instead of being assumed away.

    Returns
    -------
    omega_rad_s : ndarray (points,)
        Increasing, all below the lowest data frequency, down to ``decades`` below it.
    response : ndarray, complex
    """
    w0 = config.omega_rad_s[0]
    omega = w0 * np.logspace(-decades, 0, points + 1)[:-1]
    return omega, config.response[0] * (w0 / omega) ** integrators


def nyquist_unstable_poles(L: np.ndarray, open_loop_unstable: int, integrators: int) -> int:
    """Closed-loop unstable poles from the Nyquist criterion on a finite positive-frequency grid.

    The argument of 1 + L is followed along the data (and mirrored for negative frequencies); the
    indentation around the ``integrators`` boundary poles adds the arc whose phase change is the
    value congruent to 2 arg(1 + L(w_min)) nearest -integrators*pi; past the last frequency the
    curve is closed assuming |L| has rolled off.

    Parameters
    ----------
    L : ndarray (N,) or (N, M), complex
        Loop gain on increasing frequencies (M loops at once: one column each).
    open_loop_unstable : int
        Open-loop poles in the unstable region (not counting integrators).
    integrators : int or ndarray (M,) of int
        Open-loop poles on the stability boundary at s = 0 (or z = 1), per loop when an array.

    Returns
    -------
    int or ndarray (M,) of int
        Z = P - N, the number of closed-loop poles in the unstable region; ``NYQUIST_NOT_EVALUATED``
        for a loop with a non-finite value (NaN or inf: the winding is undefined; an int cast of
        NaN used to give -9223372036854775808).
    """
    L = np.asarray(L)
    finite_at = np.isfinite(L)
    finite = np.all(finite_at, axis=0)
    f = 1.0 + np.where(finite_at, L, 0.0)  # placeholder values, masked out below
    # the phase change along the data, as np.unwrap's (each step taken modulo 2 pi into [-pi, pi]
    # where it is pi or more), without the unwrapped phase itself: only its ends are needed
    p = np.angle(f)
    dd = np.diff(p, axis=0)
    # only the steps of pi or more are taken modulo 2 pi (a few of the samples: the curve's steps
    # are small but where it passes near the origin or its phase wraps), in place
    big = ~(np.abs(dd) < np.pi)
    if big.any():
        step = dd[big]
        wrapped = np.mod(step + np.pi, 2 * np.pi) - np.pi
        wrapped[(wrapped == -np.pi) & (step > 0)] = np.pi
        dd[big] = wrapped
    along = np.sum(dd, axis=0)
    low_arc = -integrators * np.pi + _wrap(2 * p[0] + integrators * np.pi)
    high_close = _wrap(-2 * (p[0] + along))
    winding = np.round((2 * along + low_arc + high_close) / (2 * np.pi)).astype(int)
    z = np.where(finite, open_loop_unstable - winding, NYQUIST_NOT_EVALUATED)
    return int(z) if np.ndim(z) == 0 else z


def _crossings(y: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices k and fractions f in [0, 1) where y crosses ``level`` between samples k and k+1."""
    d = y - level
    idx = np.flatnonzero(np.sign(d[:-1]) * np.sign(d[1:]) < 0)
    return idx, d[idx] / (d[idx] - d[idx + 1])


def _margins(L: np.ndarray, freq_hz: np.ndarray) -> tuple[float, float, float | None]:
    """Gain margin, phase margin (deg) and the first gain-crossover frequency, python-control's conventions."""
    logmag = np.log(np.abs(L))
    phase = np.unwrap(np.angle(L))
    logf = np.log(freq_hz)
    # phase crossings of odd multiples of pi: -180 deg modulo 360
    turns = np.floor((phase + np.pi) / (2 * np.pi))
    idx = np.flatnonzero(np.diff(turns) != 0)
    gm = np.inf
    if idx.size:
        level = 2 * np.pi * np.maximum(turns[idx], turns[idx + 1]) - np.pi
        frac = (level - phase[idx]) / (phase[idx + 1] - phase[idx])
        logmag_c = logmag[idx] + frac * (logmag[idx + 1] - logmag[idx])
        gms = np.exp(-logmag_c)
        gm = float(gms[np.argmin(np.abs(np.log(gms)))])
    idx, frac = _crossings(logmag, 0.0)
    pm = np.inf
    crossover = None
    if idx.size:
        phase_c = phase[idx] + frac * (phase[idx + 1] - phase[idx])
        pms = np.remainder(np.degrees(phase_c), 360.0) - 180.0
        pm = float(pms[np.argmin(np.abs(pms))])
        down = np.flatnonzero(logmag[idx] > logmag[idx + 1])
        if down.size:
            k = down[0]
            crossover = float(np.exp(logf[idx[k]] + frac[k] * (logf[idx[k] + 1] - logf[idx[k]])))
    return gm, pm, crossover


def _bandwidth_hz(T: np.ndarray, freq_hz: np.ndarray) -> float | None:
    """Lowest frequency where |T| falls below -3 dB (log-interpolated)."""
    level = np.log(1.0 / np.sqrt(2.0))
    logt = np.log(np.abs(T))
    below = np.flatnonzero(logt < level)
    if below.size == 0 or below[0] == 0:
        return None
    k = below[0] - 1
    frac = (level - logt[k]) / (logt[k + 1] - logt[k])
    logf = np.log(freq_hz)
    return float(np.exp(logf[k] + frac * (logf[k + 1] - logf[k])))


def _cached(config: FRFConfig, key: tuple, make, *args):
    """``make(config, *args)``, made once per configuration (it depends on the data alone)."""
    if key not in config.derived:
        config.derived[key] = make(config, *args)
    return config.derived[key]


def analyze_config(
    controller: Controller,
    config: FRFConfig,
    spec: Spec | None = None,
    plant_unstable_poles: int = 0,
    plant_integrators: int | None = None,
) -> ConfigAnalysis:
    """Analyze ``controller`` on one configuration; see :func:`analyze`."""
    freq = config.freq_hz
    if controller.ts_s is not None and freq[-1] > 0.5 / controller.ts_s * (1 + 1e-9):
        raise ValueError(
            f"configuration '{config.name}': data reaches {freq[-1]:g} Hz, above the Nyquist frequency "
            f"{0.5 / controller.ts_s:g} Hz of the discrete controller (ts={controller.ts_s} s)"
        )
    # A controller whose response overflows on the data gives inf/NaN here: no warnings, the
    # Nyquist count says NYQUIST_NOT_EVALUATED and the configuration is not stable.
    with np.errstate(all="ignore"):
        C = controller.evaluate(config.omega_rad_s)
        L = config.response * C
        S = 1.0 / (1.0 + L)
        T = L * S
        U = C * S
        gm, pm, crossover = _margins(L, freq)
        m_plant = _cached(config, ("integrators",), estimate_integrators) if plant_integrators is None else plant_integrators
        omega_ext, g_ext = _cached(config, ("extension", m_plant), low_frequency_extension, m_plant)
        C_ext = controller.evaluate(omega_ext)
        L_ext = g_ext * C_ext
        boundary = controller.boundary_poles()
        z = nyquist_unstable_poles(np.concatenate([L_ext, L]), plant_unstable_poles + controller.unstable_poles(), m_plant + boundary)
        circle = None if spec is None else float(np.min(np.abs(L + spec.sigma)) - spec.r_m)
        bandwidth = _bandwidth_hz(T, freq)
        # 1 / |G S| = |1 / G + C| on the data and below it, on the asymptote the Nyquist test
        # uses (an integrating plant's dip 1/G + C ~ 0 near sqrt(C(0) / J) can lie below the data),
        # and its limit C(0) at w -> 0 (an integrating plant: G S -> 1 / C(0))
        stiffness = np.abs(np.concatenate([1.0 / g_ext + C_ext, 1.0 / config.response + C]))
        at_hz = np.concatenate([omega_ext / (2 * np.pi), freq])
        if m_plant > 0 and boundary == 0:
            stiffness = np.concatenate([np.abs(controller.evaluate(np.zeros(1))), stiffness])
            at_hz = np.concatenate([np.zeros(1), at_hz])
        k_stiff = int(np.nanargmin(stiffness)) if np.any(np.isfinite(stiffness)) else 0
        zeta = spec_check.zeta_rad_s(config.omega_rad_s, 1.0, L)
        if m_plant + boundary > 0:
            w_s, g_s = _cached(config, ("spec extension", m_plant), spec_extension, m_plant)
            zeta = min(zeta, spec_check.zeta_rad_s(w_s, 1.0, g_s * controller.evaluate(w_s)))
    return ConfigAnalysis(
        name=config.name,
        theta=config.theta,
        freq_hz=freq,
        L=L,
        S=S,
        T=T,
        U=U,
        gain_margin=gm,
        phase_margin_deg=pm,
        modulus_margin=float(np.min(np.abs(1.0 + L))),
        circle_distance=circle,
        peak_s=float(np.max(np.abs(S))),
        peak_t=float(np.max(np.abs(T))),
        peak_u=float(np.max(np.abs(U))),
        bandwidth_hz=bandwidth,
        crossover_hz=crossover,
        stable=z == 0,
        closed_loop_unstable_poles=z,
        min_stiffness=float(stiffness[k_stiff]),
        stiffness_freq_hz=float(at_hz[k_stiff]),
        zeta_rad_s=float(zeta),
        C=C,
        G=config.response,
    )


def analyze(
    controller: Controller,
    frf: FRFData,
    spec: Spec | None = None,
    plant_unstable_poles: int = 0,
    plant_integrators: int | None = None,
) -> list[ConfigAnalysis]:
    """Analyze a controller on every configuration of FRF data.

    Parameters
    ----------
    controller : Controller
        Continuous (evaluated at j w) or discrete (at exp(j w ts)).
    frf : FRFData
    spec : Spec, optional
        For the margin-circle distance.
    plant_unstable_poles : int
        Open-loop unstable poles of the plant (default 0).
    plant_integrators : int, optional
        Plant integrators; default: read off the low-frequency slope of each configuration's data.

    Returns
    -------
    list of ConfigAnalysis
    """
    return [analyze_config(controller, c, spec, plant_unstable_poles, plant_integrators) for c in frf.configs]

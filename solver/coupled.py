"""Several joint loops closed together: checking a decentralized controller on matrix FRF data.

Plain arrays in, plain arrays out, so the same functions serve a measured FRF matrix and a model's:
``G[k, out, in]`` (K, n, n) complex, the plant from the n joints' commanded torques to their
measured angles at frequency k; ``c[k, j]`` (K, n) complex, joint j's controller response at the
same frequencies (``Controller.evaluate``). The loop is u = -C y with C = diag(c), so
``det(I + G C)`` is the return difference of the whole arm (docs/method.md, "Several joints together").

- :func:`return_difference` det(I + G C) per frequency, by batched LU.
- :func:`generalized_nyquist` the closed-loop unstable pole count from its winding.
- :func:`effective_plants` what loop j sees with the other loops closed.
- :func:`least_damped_mode` the slowest-decaying closed-loop pole near the axis, from the data.
- :func:`check_decentralized` all of it for every configuration: what ``fjrtune check`` prints.

Frequencies in Hz (``*_hz``), rates in 1/s, angles in rad.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from .analysis import (LOW_EXTENSION_DECADES, LOW_EXTENSION_POINTS, ConfigAnalysis, analyze_config,
                       nyquist_unstable_poles)
from .cancel import CancelToken, raise_if_cancelled
from .controller import Controller
from .frf import FRFConfig
from .specs import Spec


def _check(freq_hz: np.ndarray, G: np.ndarray, c: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    freq_hz = np.asarray(freq_hz, dtype=float)
    G = np.asarray(G, dtype=complex)
    if freq_hz.ndim != 1 or freq_hz.size < 2 or np.any(np.diff(freq_hz) <= 0) or freq_hz[0] <= 0:
        raise ValueError("freq_hz must be a strictly increasing 1-D array of positive frequencies (Hz)")
    if G.ndim != 3 or G.shape[0] != freq_hz.size or G.shape[1] != G.shape[2]:
        raise ValueError(f"G must have shape (K, n, n) with K={freq_hz.size} frequencies, got {G.shape}")
    if c is not None:
        c = np.asarray(c, dtype=complex)
        if c.shape != G.shape[:2]:
            raise ValueError(f"controller responses must have shape (K, n) = {G.shape[:2]}, got {c.shape}")
    return freq_hz, G, c


def return_difference(G: np.ndarray, c: np.ndarray) -> np.ndarray:
    """det(I + G diag(c)) at every frequency.

    Parameters
    ----------
    G : ndarray (K, n, n), complex
    c : ndarray (K, n), complex

    Returns
    -------
    ndarray (K,), complex
    """
    G = np.asarray(G, dtype=complex)
    n = G.shape[-1]
    return np.linalg.det(np.eye(n) + G * np.asarray(c)[:, None, :])


# Lowest lines the rigid-body fit of the low-frequency extension uses.
RIGID_FIT_LINES = 3


def rigid_body_fit(freq_hz: np.ndarray, G: np.ndarray, n_lines: int = RIGID_FIT_LINES) -> tuple[np.ndarray, np.ndarray]:
    """Inertia and friction matrices of the rigid arm from the lowest lines: G^-1(s) ~ s^2 A + s B.

    Below the first resonance (and with gravity compensated) the arm is a rigid body with friction,
    so G^-1(j w) = -w^2 A + j w B with real A (kg m^2) and B (N m s/rad): A is the mean of
    -Re(G^-1) / w^2 and B of Im(G^-1) / w over the ``n_lines`` lowest lines (least squares with
    each line weighted by its own size).

    Returns
    -------
    A, B : ndarray (n, n)
    """
    w = 2 * np.pi * np.asarray(freq_hz[:n_lines], dtype=float)
    ginv = np.linalg.inv(np.asarray(G[:n_lines], dtype=complex))
    a = np.mean(-ginv.real / w[:, None, None] ** 2, axis=0)
    b = np.mean(ginv.imag / w[:, None, None], axis=0)
    return a, b


def low_frequency_extension(freq_hz: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies below the data and the rigid-body asymptote (s^2 A + s B)^-1 there.

    ``LOW_EXTENSION_DECADES`` below the lowest line, as the single-loop Nyquist test, so that
    controller dynamics below the data (a PI zero) and the friction poles of the arm are followed
    down to where G C behaves as its n integrators (one per joint, :func:`rigid_body_fit`).

    Returns
    -------
    freq_hz : ndarray (LOW_EXTENSION_POINTS,)
    G : ndarray (LOW_EXTENSION_POINTS, n, n), complex
    """
    freq_hz = np.asarray(freq_hz, dtype=float)
    a, b = rigid_body_fit(freq_hz, G)
    f = freq_hz[0] * np.logspace(-LOW_EXTENSION_DECADES, 0, LOW_EXTENSION_POINTS + 1)[:-1]
    s = 2j * np.pi * f[:, None, None]
    return f, np.linalg.inv(s**2 * a + s * b)


# The winding of det(I + G C) is vouched for when its phase turns by at most this much between two
# lines (a well-damped loop turns it by much less; a closed-loop pole within ~1 1/s of the axis
# turns it by more on measured lines of the arm's spacing and can escape the count).
MAX_PHASE_STEP_DEG = 45.0


@dataclass(frozen=True)
class CoupledStability:
    """The generalized Nyquist test of a decentralized controller on one configuration.

    Attributes
    ----------
    unstable_poles : int
        Closed-loop poles in the unstable region: P - winding of det(I + G C) (0: stable).
    open_loop_unstable : int
        P: open-loop unstable poles of G and of the controllers (boundary poles not counted).
    boundary_poles : int
        Open-loop poles on the stability boundary (integrators of G and of the controllers),
        indented around.
    min_return_difference : float
        min |det(I + G C)| over the data (0 would be a closed-loop pole on the boundary).
    max_phase_step_deg : float
        The largest turn of det(I + G C) between two neighbouring lines, and ``max_phase_step_hz``
        where it happens. A closed-loop pole close to the axis turns the phase by ~180 deg within
        its half-power band; when that band is narrower than the line spacing the winding can skip
        it, so the count is only vouched for when every step stays below ``MAX_PHASE_STEP_DEG``.
    """

    unstable_poles: int
    open_loop_unstable: int
    boundary_poles: int
    min_return_difference: float
    max_phase_step_deg: float = 0.0
    max_phase_step_hz: float | None = None

    @property
    def resolved(self) -> bool:
        """The lines are dense enough for the winding count (every phase step <= MAX_PHASE_STEP_DEG)."""
        return self.max_phase_step_deg <= MAX_PHASE_STEP_DEG

    @property
    def stable(self) -> bool:
        """No closed-loop pole in the unstable region, on lines dense enough to say so."""
        return self.unstable_poles == 0 and self.resolved


def generalized_nyquist(freq_hz: np.ndarray, G: np.ndarray, c: np.ndarray, controller_unstable: int = 0,
                        controller_boundary: int = 0, plant_unstable: int = 0,
                        c_low: np.ndarray | None = None) -> CoupledStability:
    """Closed-loop stability of ``u = -diag(c) y`` on the plant ``G`` by the generalized Nyquist criterion.

    The closed loop is stable iff det(I + G C) winds around 0 (anticlockwise, along the positive
    frequencies mirrored to the negative ones, indented around the boundary poles) as many times
    as G C has unstable poles. Below the data G is extended with its asymptote
    (:func:`low_frequency_extension`) and the controllers with ``c_low``; past the last line
    the loop is assumed rolled off (det -> 1), as for a single loop
    (:func:`fjrtune.solver.analysis.nyquist_unstable_poles`).

    Parameters
    ----------
    freq_hz : ndarray (K,)
    G : ndarray (K, n, n), complex
    c : ndarray (K, n), complex
        Controller responses at ``freq_hz``.
    controller_unstable, controller_boundary : int
        Poles of all controllers together outside the stability region, and on its boundary
        (integrators): ``sum(C_j.unstable_poles())``, ``sum(C_j.boundary_poles())``.
    plant_unstable : int
        Unstable poles of G (0 for the arm with gravity compensation). G has one integrator per
        joint (the rigid body, :func:`rigid_body_fit`); they are indented around.
    c_low : ndarray (LOW_EXTENSION_POINTS, n), complex, optional
        Controller responses at the extension's frequencies (``low_frequency_extension(...)[0]``).
        Without it the winding is taken on the data alone, which needs the data to reach down to
        where G C behaves as its integrators.

    Returns
    -------
    CoupledStability
    """
    freq_hz, G, c = _check(freq_hz, G, c)
    n = G.shape[1]
    d = return_difference(G, c)
    if c_low is not None:
        _, g_low = low_frequency_extension(freq_hz, G)
        d = np.concatenate([return_difference(g_low, np.asarray(c_low, dtype=complex)), d])
    p = int(plant_unstable) + int(controller_unstable)
    boundary = n + int(controller_boundary)
    z = nyquist_unstable_poles(d - 1.0, p, boundary)
    on_data = d[-freq_hz.size:]
    steps = np.abs(np.angle(on_data[1:] / on_data[:-1]))
    k = int(np.argmax(steps))
    return CoupledStability(int(z), p, boundary, float(np.min(np.abs(on_data))), float(np.degrees(steps[k])),
                            float(np.sqrt(freq_hz[k] * freq_hz[k + 1])))


def effective_plants(G: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Each loop's plant with every other loop closed.

    g_j = G_jj - G_jo C_o (I + G_oo C_o)^-1 G_oj, computed as the (j, j) element of
    (I + G C_(j))^-1 G where C_(j) is C with c_j set to 0.

    Parameters
    ----------
    G : ndarray (K, n, n), complex
    c : ndarray (K, n), complex

    Returns
    -------
    ndarray (K, n), complex
        ``g[k, j]``, what controller j sees at frequency k.
    """
    G = np.asarray(G, dtype=complex)
    c = np.asarray(c, dtype=complex)
    K, n, _ = G.shape
    others = np.broadcast_to(c[:, None, :], (K, n, n)).copy()      # [k, j, i]: c_i with c_j removed
    others[:, np.arange(n), np.arange(n)] = 0.0
    a = np.eye(n) + G[:, None, :, :] * others[:, :, None, :]        # (K, j, n, n)
    closed = np.linalg.solve(a, np.broadcast_to(G[:, None], a.shape))
    return closed[:, np.arange(n), np.arange(n), np.arange(n)]


def closed_loop_stability(freq_hz: np.ndarray, G: np.ndarray, controllers: Sequence[Controller | None]) -> CoupledStability:
    """:func:`generalized_nyquist` of the loops that have a controller (None: that loop is open).

    The open loops' rows and columns are dropped, so that the indentation counts the integrators
    of the closed loops only. The controllers' unstable and boundary poles are counted, and G is
    extended below the data (:func:`low_frequency_extension`).
    """
    keep = [i for i, k in enumerate(controllers) if k is not None]
    freq_hz, G, _ = _check(freq_hz, G)
    if not keep:
        return CoupledStability(0, 0, 0, 1.0)
    sub = G[:, keep][:, :, keep]
    closed = [controllers[i] for i in keep]
    f_low, _ = low_frequency_extension(freq_hz, sub)
    c = np.stack([k.evaluate(2 * np.pi * freq_hz) for k in closed], axis=1)
    c_low = np.stack([k.evaluate(2 * np.pi * f_low) for k in closed], axis=1)
    return generalized_nyquist(freq_hz, sub, c, sum(k.unstable_poles() for k in closed),
                               sum(k.boundary_poles() for k in closed), c_low=c_low)


def others_unstable_poles(freq_hz: np.ndarray, G: np.ndarray, controllers: Sequence[Controller | None], joint: int) -> int:
    """Unstable poles of loop ``joint``'s (0-based) effective plant: those of the other loops closed together."""
    others = list(controllers)
    others[joint] = None
    return closed_loop_stability(freq_hz, G, others).unstable_poles


@dataclass(frozen=True)
class Mode:
    """A closed-loop pole estimated from the data.

    Attributes
    ----------
    freq_hz : float
        Damped natural frequency.
    decay_1_s : float
        -Re(s): the envelope decays as exp(-decay t) (negative: growing).
    damping_ratio : float
    """

    freq_hz: float
    decay_1_s: float
    damping_ratio: float

    def pole_radius(self, ts_s: float) -> float:
        """|z| of the pole sampled at ``ts_s``: exp(-decay ts)."""
        return float(np.exp(-self.decay_1_s * ts_s))


# A peak of |1/det| counts as a mode when it stands this much above both ends of its window
# (a decay rate of 2 1/s gives ~4 at 10-20 Hz on the bundled lines, 5 1/s ~1.8; 2 % noise on a
# plateau stays below ~1.1) and the local one-pole fit leaves a relative residual below
# MODE_FIT_RESIDUAL.
MODE_PROMINENCE = 1.2
MODE_FIT_RESIDUAL = 0.05


def least_damped_mode(freq_hz: np.ndarray, d: np.ndarray, half_window: int = 3) -> Mode | None:
    """The closed-loop pole nearest the axis that the return difference shows.

    At every local maximum of |1/d| (d = det(I + G C)) inside the data that stands at least
    ``MODE_PROMINENCE`` times above both ends of the ``2 half_window + 1`` lines around it, 1/d
    is fitted there by one pole and a straight line, 1/d(s) = r / (s - p) + a + b s (Levy's
    linearization s f = p f + r' + a' s + b' s^2, least squares); fits with a relative residual
    above ``MODE_FIT_RESIDUAL`` (noise, not a pole) are dropped, and the pole with the slowest
    decay is returned. A lightly damped closed-loop pole makes a sharp peak whose width is its
    decay rate; the estimate needs the peak resolved by the lines (decay rates much below the
    line spacing 2 pi df are less precise), and it sees complex poles only (a slow real pole
    makes no peak).

    Parameters
    ----------
    freq_hz : ndarray (K,)
    d : ndarray (K,), complex
        det(I + G C), or any scalar closed-loop characteristic on the data.
    half_window : int

    Returns
    -------
    Mode or None
        None when 1/d has no such peak.
    """
    freq_hz = np.asarray(freq_hz, dtype=float)
    f = 1.0 / np.asarray(d, dtype=complex)
    mag = np.abs(f)
    h = int(half_window)
    k = np.flatnonzero((mag[1:-1] > mag[:-2]) & (mag[1:-1] >= mag[2:])) + 1
    k = k[(k >= h) & (k < freq_hz.size - h)]
    k = k[mag[k] >= MODE_PROMINENCE * np.maximum(mag[k - h], mag[k + h])]
    if k.size == 0:
        return None
    idx = k[:, None] + np.arange(-h, h + 1)[None, :]                 # (P, W) windows
    s = 2j * np.pi * freq_hz[idx]
    fw = f[idx]
    scale = np.abs(s[:, h:h + 1])                                    # conditioning: s / |s_peak|
    x = s / scale
    # unknowns (p, r', a', b') with x f = p f + r' + a' x + b' x^2
    a = np.stack([fw, np.ones_like(fw), x, x**2], axis=-1)
    sol = _lstsq(a, x * fw)
    residual = np.linalg.norm(np.einsum("pwi,pi->pw", a, sol) - x * fw, axis=1) / np.linalg.norm(x * fw, axis=1)
    p = sol[:, 0] * scale[:, 0]
    keep = (np.abs(p.imag - s[:, h].imag) < 0.5 * np.abs(s[:, h].imag)) & (residual < MODE_FIT_RESIDUAL)
    if not np.any(keep):
        return None
    p = p[keep]
    i = int(np.argmax(p.real))
    w = abs(p[i])
    return Mode(float(abs(p[i].imag) / (2 * np.pi)), float(-p[i].real), float(-p[i].real / w) if w > 0 else 0.0)


def _lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched complex least squares min |a x - b| by QR (a: (P, W, m), b: (P, W))."""
    q, r = np.linalg.qr(a)
    rhs = np.einsum("pwi,pw->pi", q.conj(), b)
    return np.linalg.solve(r, rhs[..., None])[..., 0]


@dataclass(frozen=True)
class ConfigCheck:
    """The decentralized controller on one configuration of matrix data.

    Attributes
    ----------
    name : str
    stability : CoupledStability
        The generalized Nyquist test of all loops closed together.
    mode : Mode or None
        The least-damped closed-loop mode the return difference shows (:func:`least_damped_mode`).
    loops : list of ConfigAnalysis
        Per joint: margins, peaks and Nyquist stability on its effective plant (the other loops
        closed), with the effective plant's own unstable poles counted.
    """

    name: str
    stability: CoupledStability
    mode: Mode | None
    loops: list[ConfigAnalysis]

    def summary(self, labels: Sequence[str], ts_s: float | None = None) -> dict:
        """JSON-ready figures (margins null = infinite)."""
        mode = None
        if self.mode is not None:
            mode = {"freq_hz": self.mode.freq_hz, "decay_1_s": self.mode.decay_1_s,
                    "damping_ratio": self.mode.damping_ratio}
            if ts_s is not None:
                mode["pole_radius"] = self.mode.pole_radius(ts_s)
        return {
            "name": self.name,
            "stable": self.stability.stable,
            "unstable_poles": self.stability.unstable_poles,
            "max_phase_step_deg": self.stability.max_phase_step_deg,
            "max_phase_step_hz": self.stability.max_phase_step_hz,
            "min_return_difference": self.stability.min_return_difference,
            "least_damped_mode": mode,
            "loops": {str(label): a.summary() for label, a in zip(labels, self.loops)},
        }


@dataclass(frozen=True)
class CoupledCheck:
    """The decentralized controller on every configuration of matrix data.

    Attributes
    ----------
    labels : list of str
        The joints, in the order of the matrix rows and columns.
    configs : list of ConfigCheck
    ts_s : float or None
        Sample time of the controllers (discrete) or None.
    source : str or None
        Where the matrix data came from.
    """

    labels: list[str]
    configs: list[ConfigCheck]
    ts_s: float | None = None
    source: str | None = None

    @property
    def stable(self) -> bool:
        """All loops together stable on every configuration, and every loop on its effective plant."""
        return all(c.stability.stable and all(a.stable for a in c.loops) for c in self.configs)

    @property
    def least_damped(self) -> tuple[str, Mode] | None:
        """(configuration, mode) with the slowest decay over all configurations."""
        found = [(c.name, c.mode) for c in self.configs if c.mode is not None]
        return min(found, key=lambda x: x[1].decay_1_s) if found else None

    def to_dict(self) -> dict:
        """The gains set's ``coupled`` block."""
        worst = self.least_damped
        return {
            "criterion": "generalized Nyquist on det(I + G C) of the matrix data; margins of each loop on its effective plant with the other loops closed",
            "source": self.source,
            "joints": list(self.labels),
            "stable": self.stable,
            "least_damped_mode": None if worst is None else {"config": worst[0], "freq_hz": worst[1].freq_hz,
                                                             "decay_1_s": worst[1].decay_1_s},
            "configs": [c.summary(self.labels, self.ts_s) for c in self.configs],
        }


def check_decentralized(configs: Iterable, controllers: Sequence[Controller], spec: Spec | Sequence[Spec | None] | None = None,
                        labels: Sequence[str] | None = None, source: str | None = None,
                        cancel: CancelToken | None = None) -> CoupledCheck:
    """Check a decentralized controller on matrix FRF data: all loops together, and each loop alone.

    Parameters
    ----------
    configs : iterable
        Configurations with ``name``, ``freq_hz`` (K,) and ``response`` (K, n, n) (torques -> angles),
        e.g. ``FRFMatrixData.configs``.
    controllers : sequence of Controller
        One per matrix row/column, in that order (discrete ones at the drive's sample time).
    spec : Spec or sequence of Spec, optional
        For each loop's margin-circle distance (one for all, or one per loop).
    labels : sequence of str, optional
        Joint names; default "1".."n".
    source : str, optional
        Where the matrix data came from (recorded in the result).
    cancel : CancelToken, optional
        Checked before each configuration; when set, :class:`~fjrtune.solver.cancel.Cancelled`
        is raised (the dashboard withdraws a stale check when the next design starts).

    Returns
    -------
    CoupledCheck
    """
    controllers = list(controllers)
    n = len(controllers)
    specs = list(spec) if isinstance(spec, (list, tuple)) else [spec] * n
    labels = [str(i + 1) for i in range(n)] if labels is None else [str(x) for x in labels]
    ts = {c.ts_s for c in controllers}
    if len(ts) != 1:
        raise ValueError(f"the controllers must share one sample time, got {sorted(map(str, ts))}")
    out = []
    for cfg in configs:
        raise_if_cancelled(cancel)
        freq, G, _ = _check(cfg.freq_hz, cfg.response)
        if G.shape[1] != n:
            raise ValueError(f"configuration '{cfg.name}': {G.shape[1]} x {G.shape[1]} matrix for {n} controllers")
        c = np.stack([k.evaluate(2 * np.pi * freq) for k in controllers], axis=1)
        g_eff = effective_plants(G, c)
        loops = [analyze_config(k, FRFConfig(cfg.name, freq, g_eff[:, j]), specs[j],
                                plant_unstable_poles=others_unstable_poles(freq, G, controllers, j))
                 for j, k in enumerate(controllers)]
        out.append(ConfigCheck(cfg.name, closed_loop_stability(freq, G, controllers),
                               least_damped_mode(freq, return_difference(G, c)), loops))
    return CoupledCheck(labels, out, ts.pop(), source)

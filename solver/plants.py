"""Parametric plants with the true model known: flexible joints (docs/method.md, eq. 1), sampled type-0
flexible transmissions, and seeded random families of them with FRF data, for tests, benchmarks
and the bundled sample data.

Flexible joint: G(s) = e^{-s Td} / (J s^2 + B s) * prod_k (w_nk^2 / w_ak^2) (s^2 + 2 eta_ak w_ak s +
w_ak^2) / (s^2 + 2 eta_nk w_nk s + w_nk^2): unit DC gain of each flexible factor, so J is the total
inertia. Flexible transmission (type 0, like Landau's benchmark): a discrete-time model G(z) z^-d at
the sample time ts, unit DC gain.
Units: inertia in kg m^2, damping B in N m s/rad, stiffness in N m/rad, angular frequencies in rad/s,
frequencies in Hz, delays and sample times in s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
import scipy.linalg
import scipy.signal

from .frf import FRFData
from .specs import Spec

FamilyKind = Literal["two_mass", "three_mass", "type0"]
FAMILY_KINDS: tuple[str, ...] = ("two_mass", "three_mass", "type0")


@dataclass(frozen=True)
class FlexibleJoint:
    """Rigid body plus flexible modes, with a transport delay.

    Parameters
    ----------
    inertia_kgm2, damping_nms_per_rad : float
        J and B of the rigid-body part.
    modes : tuple of (w_a, eta_a, w_n, eta_n)
        Anti-resonance and resonance pairs, w in rad/s (a collocated response: they interlace).
    delay_s : float
    link_modes : tuple of (w_n, eta_n)
        Resonances without an anti-resonance, each w_n^2 / (s^2 + 2 eta_n w_n s + w_n^2): the
        response at the link of a chain driven at the motor (non-collocated).
    zeros_rad_s : tuple of float
        Real zeros at -z (the link response's spring-dashpot zeros), each (1 + s / z).
    """

    inertia_kgm2: float
    damping_nms_per_rad: float = 0.0
    modes: tuple[tuple[float, float, float, float], ...] = ()
    delay_s: float = 0.0
    link_modes: tuple[tuple[float, float], ...] = ()
    zeros_rad_s: tuple[float, ...] = ()

    def evaluate(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """G(j w)."""
        s = 1j * np.asarray(omega_rad_s, dtype=float)
        g = np.exp(-s * self.delay_s) / (self.inertia_kgm2 * s**2 + self.damping_nms_per_rad * s)
        for wa, ea, wn, en in self.modes:
            g = g * (wn**2 / wa**2) * (s**2 + 2 * ea * wa * s + wa**2) / (s**2 + 2 * en * wn * s + wn**2)
        for wn, en in self.link_modes:
            g = g * wn**2 / (s**2 + 2 * en * wn * s + wn**2)
        for z in self.zeros_rad_s:
            g = g * (1.0 + s / z)
        return g

    @property
    def resonances(self) -> list[float]:
        """Every resonance w_n (rad/s), of ``modes`` and ``link_modes``."""
        return [m[2] for m in self.modes] + [m[0] for m in self.link_modes]

    def tf(self):
        """The delay-free part as a python-control TransferFunction."""
        import control

        num, den = np.array([1.0]), np.array([self.inertia_kgm2, self.damping_nms_per_rad, 0.0])
        for wa, ea, wn, en in self.modes:
            num = np.polymul(num, (wn**2 / wa**2) * np.array([1.0, 2 * ea * wa, wa**2]))
            den = np.polymul(den, [1.0, 2 * en * wn, wn**2])
        for wn, en in self.link_modes:
            num = num * wn**2
            den = np.polymul(den, [1.0, 2 * en * wn, wn**2])
        for z in self.zeros_rad_s:
            num = np.polymul(num, [1.0 / z, 1.0])
        return control.tf(num, den)

    @property
    def integrators(self) -> int:
        """Poles at s = 0: one (the rigid body with friction), two without friction."""
        return 1 if self.damping_nms_per_rad > 0 else 2


@dataclass(frozen=True)
class DiscretePlant:
    """A discrete-time plant G(z) = num(z) / den(z) * z^-delay_samples at the sample time ``ts_s``.

    Parameters
    ----------
    num, den : ndarray
        Polynomials in z, highest power first, den monic; all poles strictly inside the unit circle.
    ts_s : float
        Sample time.
    delay_samples : int
        Whole samples of delay (exact: poles at z = 0).
    """

    num: np.ndarray
    den: np.ndarray
    ts_s: float
    delay_samples: int = 0

    def evaluate(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """G(exp(j w ts))."""
        z = np.exp(1j * np.asarray(omega_rad_s, dtype=float) * self.ts_s)
        return np.polyval(self.num, z) / np.polyval(self.den, z) * z ** (-self.delay_samples)

    def tf(self):
        """The plant, delay included, as a discrete python-control TransferFunction."""
        import control

        den = np.concatenate([self.den, np.zeros(self.delay_samples)])
        return control.tf(self.num, den, self.ts_s)

    @property
    def integrators(self) -> int:
        """Poles at z = 1: none (type 0)."""
        return 0


Plant = FlexibleJoint | DiscretePlant


def chain_modes(inertias_kgm2: Sequence[float], stiffnesses_nm_per_rad: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Anti-resonances and resonances (rad/s) of the torque -> angle response at the first mass of
    a chain of masses and springs (collocated, so they interlace: w_a1 < w_n1 < w_a2 < ...).

    The resonances are the free chain's non-zero natural frequencies; the anti-resonances those of
    the chain with the first mass held.
    """
    j = np.asarray(inertias_kgm2, dtype=float)
    k = np.asarray(stiffnesses_nm_per_rad, dtype=float)
    n = j.size
    stiff = np.zeros((n, n))
    for i, ki in enumerate(k):
        stiff[np.ix_([i, i + 1], [i, i + 1])] += ki * np.array([[1.0, -1.0], [-1.0, 1.0]])
    free = np.sort(scipy.linalg.eigh(stiff, np.diag(j), eigvals_only=True))[1:]
    held = np.sort(scipy.linalg.eigh(stiff[1:, 1:], np.diag(j[1:]), eigvals_only=True))
    return np.sqrt(held), np.sqrt(np.maximum(free, 0.0))


def flexible_transmission(
    load_kgm2: float,
    pulley_kgm2: float,
    stiffness_nm_per_rad: tuple[float, float],
    etas: tuple[float, float],
    drive_bandwidth_rad_s: float,
    ts_s: float,
    delay_samples: int = 0,
) -> DiscretePlant:
    """A type-0 flexible transmission sampled with a zero-order hold, like Landau's benchmark.

    A position-controlled drive (first-order lag of bandwidth ``drive_bandwidth_rad_s``, unit DC
    gain) turns a pulley that drives an intermediate pulley through a spring k1 and the load through
    a spring k2; the output is the load angle. Two modes with modal damping ``etas`` (the damping
    matrix couples the masses, which adds one left-half-plane zero); the DC gain is 1 (rad/rad).
    The ZOH equivalent is exact at the sampling instants; it has the usual sampling zeros, one of
    them outside the unit circle (relative degree >= 3; Astrom, Hagander and Sternby 1984).

    Returns
    -------
    DiscretePlant
    """
    k1, k2 = stiffness_nm_per_rad
    mass = np.diag([pulley_kgm2, load_kgm2])
    stiff = np.array([[k1 + k2, -k2], [-k2, k2]])
    w2, phi = scipy.linalg.eigh(stiff, mass)  # mass-normalized modes: phi.T M phi = I
    wn = np.sqrt(w2)
    # Modal damping matrix: phi.T C phi = diag(2 eta w).
    m_phi = mass @ phi
    damp = m_phi @ np.diag(2 * np.asarray(etas) * wn) @ m_phi.T
    minv = np.linalg.inv(mass)
    # States [theta_0, theta_1, theta_l, dtheta_1, dtheta_l]; input the drive's reference angle.
    a = np.zeros((5, 5))
    a[0, 0] = -drive_bandwidth_rad_s
    a[1:3, 3:5] = np.eye(2)
    a[3:5, 1:3] = -minv @ stiff
    a[3:5, 3:5] = -minv @ damp
    a[3:5, 0] = minv @ np.array([k1, 0.0])
    b = np.array([[drive_bandwidth_rad_s], [0.0], [0.0], [0.0], [0.0]])
    c = np.array([[0.0, 0.0, 1.0, 0.0, 0.0]])
    ad, bd, cd, dd, _ = scipy.signal.cont2discrete((a, b, c, np.zeros((1, 1))), ts_s, method="zoh")
    num, den = scipy.signal.ss2tf(ad, bd, cd, dd)
    num = np.trim_zeros(np.where(np.abs(num[0]) < 1e-14 * np.max(np.abs(num[0])), 0.0, num[0]), "f")
    return DiscretePlant(num, den, ts_s, delay_samples)


def noisy(responses: Sequence[np.ndarray], rng: np.random.Generator, noise: float) -> list[np.ndarray]:
    """Each response times (1 + e), e complex Gaussian with E|e|^2 = noise^2 (the real part of each
    configuration drawn first, then the imaginary part)."""
    out = []
    for r in responses:
        e = noise * (rng.standard_normal(r.size) + 1j * rng.standard_normal(r.size)) / np.sqrt(2)
        out.append(r * (1 + e))
    return out


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def random_family(
    rng: np.random.Generator,
    kind: FamilyKind = "two_mass",
    *,
    n_freq: int = 150,
    noise: float = 0.01,
    ts_s: float = 0.001,
) -> tuple[list[Plant], FRFData]:
    """A random family of configurations of one plant, the true models and their noisy FRF.

    Parameters
    ----------
    rng : numpy Generator
        Everything is drawn from it (the same seed gives the same family).
    kind : {"two_mass", "three_mass", "type0"}
        ``two_mass`` / ``three_mass``: a flexible joint (motor, [gear,] link; docs/method.md, eq. 1 with
        one or two anti-resonance/resonance pairs, the chain's collocated response) in 3-8
        configurations whose link inertia spans 5x-400x, so the modes move with inertia; the lightest
        configuration's top resonance at 25-70 Hz; modal damping 0.03-0.1; friction corner
        0.001-0.02 Hz; a loop delay of 0-3 samples at ``ts_s``; FRF on 0.1-100 Hz (the paper's band).
        ``type0``: :func:`flexible_transmission` (no rigid-body integrator) in 3-8 load
        configurations spanning 5x-400x (less where the heaviest load's first mode would fall below
        1 Hz), modes at up to 10-25 % of the Nyquist frequency, sampled at ``ts_s`` with 0-3 samples of delay, its FRF the
        discrete model on the unit circle on 0.1 Hz to the Nyquist frequency, so that a discrete
        design with an integrator is exact.
    n_freq : int
        Log-spaced frequencies per configuration.
    noise : float
        Relative complex measurement noise (0.01: 1 %).
    ts_s : float
        Sample time of the drive.

    Returns
    -------
    plants : list of FlexibleJoint or DiscretePlant
        The true model of each configuration, in the order of ``frf.configs``.
    frf : FRFData
        Metadata ``kind``, ``spread`` (inertia ratio), ``delay_samples``, ``ts_s``; ``theta`` is the
        varying inertia in kg m^2.
    """
    if kind not in FAMILY_KINDS:
        raise ValueError(f"family kind {kind!r} is unknown; choose one of {', '.join(FAMILY_KINDS)}")
    n_configs = int(rng.integers(3, 9))
    spread = _log_uniform(rng, 5.0, 400.0)
    delay = int(rng.integers(0, 4))
    f_lo_hz = 0.1
    if kind == "type0":
        plants, thetas = _type0_family(rng, n_configs, spread, delay, ts_s, f_lo_hz)
        f_hi_hz = 0.5 / ts_s
    else:
        plants, thetas = _joint_family(rng, n_configs, spread, delay * ts_s, 2 if kind == "two_mass" else 3)
        f_hi_hz = 100.0
    freq = np.geomspace(f_lo_hz, f_hi_hz, n_freq)
    responses = noisy([p.evaluate(2 * np.pi * freq) for p in plants], rng, noise)
    names = [f"c{i}_J{t:.3g}" for i, t in enumerate(thetas)]
    meta = {"kind": kind, "spread": f"{thetas[-1] / thetas[0]:.6g}", "delay_samples": str(delay), "ts_s": repr(ts_s), "units": "rad/Nm" if kind != "type0" else "rad/rad"}
    return plants, FRFData.from_arrays(freq, np.column_stack(responses), names=names, thetas=thetas, metadata=meta, source=f"random_family({kind})")


@dataclass(frozen=True)
class JointFamily:
    """A flexible joint whose link inertia theta varies: the true plant at any theta.

    The chain motor - (gear -) link of :func:`random_family`'s ``two_mass`` and ``three_mass``
    kinds: inertias ``j_motor_kgm2 * [1, *inner_ratios]`` and the link's theta, springs
    ``stiffnesses_nm_per_rad``, modal damping ``etas`` (one (anti-resonance, resonance) pair per
    mode), friction corner ``f_friction_hz`` (the rigid-body damping follows the total inertia),
    a loop delay.
    """

    j_motor_kgm2: float
    inner_ratios: tuple[float, ...]
    stiffnesses_nm_per_rad: tuple[float, ...]
    etas: tuple[tuple[float, float], ...]
    f_friction_hz: float
    delay_s: float

    def plant(self, theta_kgm2: float) -> FlexibleJoint:
        """The joint with link inertia ``theta_kgm2``."""
        inertias = self.j_motor_kgm2 * np.array([1.0, *self.inner_ratios, theta_kgm2 / self.j_motor_kgm2])
        wa, wn = chain_modes(inertias, self.stiffnesses_nm_per_rad)
        j_total = float(inertias.sum())
        modes = tuple((float(a), float(e[0]), float(n), float(e[1])) for a, n, e in zip(wa, wn, self.etas))
        return FlexibleJoint(j_total, j_total * 2 * np.pi * self.f_friction_hz, modes, self.delay_s)


@dataclass(frozen=True)
class ChainFamily:
    """A physical chain motor - (gear -) link with dashpots, whose link inertia theta varies.

    Unlike :class:`JointFamily` (modal damping fixed per mode while the modes move), every
    parameter but theta is fixed: springs ``stiffnesses_nm_per_rad``, dashpots in parallel with
    them ``dampings_nms_per_rad``, viscous friction ``friction_nms_per_rad`` on the motor, and a
    loop delay. Its collocated response (motor torque -> motor angle) at each theta is then the
    exact response of one linear system in which theta is one body's inertia, as a physical
    joint's is (fjrtune.solver._theta_interp: a Moebius function of theta at each frequency).
    """

    inertias_kgm2: tuple[float, ...]  # motor (and gear): the link's is theta
    stiffnesses_nm_per_rad: tuple[float, ...]
    dampings_nms_per_rad: tuple[float, ...]
    friction_nms_per_rad: float
    delay_s: float

    output: Literal["motor", "link"] = "motor"

    def plant(self, theta_kgm2: float) -> FlexibleJoint:
        """The joint with link inertia ``theta_kgm2`` (motor torque to the motor angle, or to the
        link angle with ``output="link"``), in the rigid-body-and-modes form."""
        j = np.array([*self.inertias_kgm2, theta_kgm2], dtype=float)
        n = j.size
        stiff, damp = np.zeros((n, n)), np.zeros((n, n))
        for i, (k, c) in enumerate(zip(self.stiffnesses_nm_per_rad, self.dampings_nms_per_rad)):
            block = np.array([[1.0, -1.0], [-1.0, 1.0]])
            stiff[np.ix_([i, i + 1], [i, i + 1])] += k * block
            damp[np.ix_([i, i + 1], [i, i + 1])] += c * block
        damp[0, 0] += self.friction_nms_per_rad
        # G = [(M s^2 + C s + K)^-1]_00 = det(A without row and column 0) / det(A), polynomials in s
        den = _poly_det([[np.array([j[r] * (r == q), damp[r, q], stiff[r, q]]) for q in range(n)] for r in range(n)])
        if self.output == "link":
            # the corner cofactor of the tridiagonal A: the product of the springs-and-dashpots c s + k
            num = np.array([1.0])
            for k, c in zip(self.stiffnesses_nm_per_rad, self.dampings_nms_per_rad):
                num = np.polymul(num, [c, k])
            return _link_form(num, den, self.delay_s)
        num = _poly_det([[np.array([j[r] * (r == q), damp[r, q], stiff[r, q]]) for q in range(1, n)] for r in range(1, n)])
        poles, zeros = np.roots(den), np.roots(num)
        pairs_n = sorted((p for p in poles if p.imag > 0), key=abs)
        pairs_a = sorted((z for z in zeros if z.imag > 0), key=abs)
        # the rigid body's poles: s = 0 and the friction pole -B / J (the real one nearest 0 besides it)
        real = np.sort(np.abs(poles[np.abs(poles.imag) <= 1e-9 * np.maximum(np.abs(poles), 1.0)].real))
        rigid = -float(real[1]) if real.size > 1 else 0.0
        modes = tuple((float(abs(a)), float(-a.real / abs(a)), float(abs(p)), float(-p.real / abs(p))) for a, p in zip(pairs_a, pairs_n))
        # J such that the form's gain is the chain's: (1 / J) prod (w_n / w_a)^2 = num_0 / den_0
        j_form = float(np.prod([(m[2] / m[0]) ** 2 for m in modes])) * den[0] / num[0]
        return FlexibleJoint(j_form, -rigid * j_form, modes, self.delay_s)


def _rigid_and_pairs(den: np.ndarray) -> tuple[float, list[complex]]:
    """The friction pole's -B / J (the real root nearest 0 besides s = 0) and the complex pole
    pairs (upper half, by frequency) of a chain's determinant."""
    poles = np.roots(den)
    real = np.sort(np.abs(poles[np.abs(poles.imag) <= 1e-9 * np.maximum(np.abs(poles), 1.0)].real))
    return (-float(real[1]) if real.size > 1 else 0.0), sorted((p for p in poles if p.imag > 0), key=abs)


def _link_form(num: np.ndarray, den: np.ndarray, delay_s: float) -> FlexibleJoint:
    """G = num / den of a chain's link response in the rigid-body, link-modes and real-zeros form."""
    rigid, pairs = _rigid_and_pairs(den)
    zeros = np.roots(num).real  # real, left: -k / c
    link_modes = tuple((float(abs(p)), float(-p.real / abs(p))) for p in pairs)
    # J with the form's low-frequency gain the chain's: num(0) / (den's s^1 coefficient) = 1 / B ...
    # matched through the leading coefficients: G ~ num_0 s^m / (den_0 s^(2n)) at high frequency
    gain = num[0] / den[0]
    form_gain = float(np.prod([m[0] ** 2 for m in link_modes]) * np.prod([1.0 / -z for z in zeros]))
    j_form = form_gain / gain
    return FlexibleJoint(j_form, -rigid * j_form, (), delay_s, link_modes, tuple(float(-z) for z in zeros))


def _poly_det(m: list[list[np.ndarray]]) -> np.ndarray:
    """Determinant of a small matrix of polynomials (highest power first), by cofactors."""
    if len(m) == 1:
        return m[0][0]
    out = np.zeros(1)
    for q in range(len(m)):
        minor = [row[:q] + row[q + 1:] for row in m[1:]]
        term = np.polymul(m[0][q], _poly_det(minor))
        out = np.polyadd(out, term if q % 2 == 0 else -term)
    return out


def random_chain_family(rng: np.random.Generator, n_configs: int, spread: float, delay_s: float, masses: int,
                        output: Literal["motor", "link"] = "motor") -> tuple[ChainFamily, list[float]]:
    """A random :class:`ChainFamily` drawn as :func:`random_joint_family` draws its joints (the
    lightest configuration's top resonance at 25-70 Hz, damping ratios about 0.03-0.1 there), and
    ``n_configs`` link inertias spanning ``spread`` (geometric)."""
    j_motor = _log_uniform(rng, 0.2, 2.0)
    inner = [] if masses == 2 else [j_motor * _log_uniform(rng, 0.1, 1.0)]
    link = j_motor * _log_uniform(rng, 0.05, 0.3) * np.geomspace(1.0, spread, n_configs)
    k_ratios = np.array([1.0] if masses == 2 else [1.0, _log_uniform(rng, 0.3, 3.0)])
    etas = rng.uniform(0.03, 0.1, size=masses - 1)
    f_top_hz = _log_uniform(rng, 25.0, 70.0)
    f_friction_hz = _log_uniform(rng, 0.001, 0.02)
    light = np.array([j_motor, *inner, link[0]])
    _, wn_light = chain_modes(light, k_ratios)
    k = (2 * np.pi * f_top_hz / wn_light[-1]) ** 2 * k_ratios
    # a dashpot per spring: damping ratio eta for the two bodies it joins alone (lightest pose)
    c = [2 * e * np.sqrt(kk * light[i] * light[i + 1] / (light[i] + light[i + 1])) for i, (kk, e) in enumerate(zip(k, etas))]
    friction = 2 * np.pi * f_friction_hz * float(light.sum())
    family = ChainFamily((j_motor, *inner), tuple(float(v) for v in k), tuple(float(v) for v in c), friction, delay_s, output)
    return family, [float(v) for v in link]


def random_joint_family(rng: np.random.Generator, n_configs: int, spread: float, delay_s: float, masses: int) -> tuple[JointFamily, list[float]]:
    """A random :class:`JointFamily` and ``n_configs`` link inertias spanning ``spread``
    (geometric), as :func:`random_family` draws them."""
    j_motor = _log_uniform(rng, 0.2, 2.0)
    # inertias of the chain relative to the motor: [motor, (gear,) link]; the link one varies
    inner = [] if masses == 2 else [_log_uniform(rng, 0.1, 1.0)]
    link_ratios = _log_uniform(rng, 0.05, 0.3) * np.geomspace(1.0, spread, n_configs)
    k_ratios = [1.0] if masses == 2 else [1.0, _log_uniform(rng, 0.3, 3.0)]
    etas = rng.uniform(0.03, 0.1, size=(masses - 1, 2))
    f_top_hz = _log_uniform(rng, 25.0, 70.0)
    f_friction_hz = _log_uniform(rng, 0.001, 0.02)
    # Stiffness: the lightest configuration's highest resonance at f_top (modes scale as sqrt(k)).
    _, wn_light = chain_modes(j_motor * np.array([1.0, *inner, link_ratios[0]]), k_ratios)
    k_scale = (2 * np.pi * f_top_hz / wn_light[-1]) ** 2
    family = JointFamily(j_motor, tuple(inner), tuple(float(k) for k in k_scale * np.asarray(k_ratios)),
                         tuple((float(a), float(b)) for a, b in etas), f_friction_hz, delay_s)
    return family, [float(j_motor * r) for r in link_ratios]


def _joint_family(rng: np.random.Generator, n_configs: int, spread: float, delay_s: float, masses: int) -> tuple[list[FlexibleJoint], list[float]]:
    family, thetas = random_joint_family(rng, n_configs, spread, delay_s, masses)
    return [family.plant(t) for t in thetas], thetas


def _transmission_modes_rad_s(pulley_kgm2: float, load_kgm2: float, k1: float, k2: float) -> np.ndarray:
    """Natural frequencies of the transmission, drive pulley held (its modes)."""
    stiff = np.array([[k1 + k2, -k2], [-k2, k2]])
    return np.sqrt(scipy.linalg.eigh(stiff, np.diag([pulley_kgm2, load_kgm2]), eigvals_only=True))


def _type0_family(rng: np.random.Generator, n_configs: int, spread: float, delay: int, ts_s: float, f_lo_hz: float) -> tuple[list[DiscretePlant], list[float]]:
    f_nyq = 0.5 / ts_s
    pulley = _log_uniform(rng, 0.5, 2.0) * 1e-3
    k_ratio = _log_uniform(rng, 0.3, 3.0)
    etas = tuple(float(e) for e in rng.uniform(0.03, 0.1, size=2))
    drive_rad_s = 2 * np.pi * _log_uniform(rng, 0.1, 0.3) * f_nyq
    f_top_hz = _log_uniform(rng, 0.1, 0.25) * f_nyq
    load_lo = pulley * _log_uniform(rng, 0.3, 3.0)
    # Stiffness: the lightest load's second mode at f_top (modes scale as sqrt(k)).
    k1 = (2 * np.pi * f_top_hz / _transmission_modes_rad_s(pulley, load_lo, 1.0, k_ratio)[-1]) ** 2
    k2 = k1 * k_ratio
    # The heaviest load's first mode stays a decade above the lowest measured frequency.
    spreads = np.geomspace(1.0, spread, 64)
    first_hz = np.array([_transmission_modes_rad_s(pulley, load_lo * s, k1, k2)[0] for s in spreads]) / (2 * np.pi)
    spread = float(spreads[first_hz >= 10 * f_lo_hz][-1])
    loads = load_lo * np.geomspace(1.0, spread, n_configs)
    plants = [flexible_transmission(float(j), pulley, (k1, k2), etas, drive_rad_s, ts_s, delay) for j in loads]
    return plants, [float(j) for j in loads]


def random_spec(rng: np.random.Generator, frf: FRFData, sigma: float | None = None) -> Spec:
    """A random spec whose margin circle has its centre at -sigma.

    Parameters
    ----------
    rng : numpy Generator
    frf : FRFData
        The family the spec is for (it sets the scale of the bound on U).
    sigma : float, optional
        Circle centre, default uniform in [1, 1.3]. g_m is log-uniform in [2, 4] and phi_m follows
        from eq. 9: cos phi_m = (g_m^2 - 1) / (2 g_m^2 sigma) + 1 / g_m.

    Returns
    -------
    Spec
        M_t in [1.2, 1.6], n = 2; tau = 0 or a roll-off corner at 20-60 % of the top frequency (half
        the cases each); alpha = 0 or 1 / (f_u max_i 1/|G_i|) at the band's geometric centre with
        f_u log-uniform in [3, 30] (half the cases each).
    """
    sigma = float(rng.uniform(1.0, 1.3)) if sigma is None else float(sigma)
    gm = _log_uniform(rng, 2.0, 4.0)
    cos_pm = (gm**2 - 1) / (2 * gm**2 * sigma) + 1 / gm
    pm_deg = float(np.degrees(np.arccos(cos_pm)))
    mt = float(rng.uniform(1.2, 1.6))
    f_lo, f_hi = frf.freq_range_hz
    tau_s = 0.0 if rng.random() < 0.5 else float(1.0 / (2 * np.pi * rng.uniform(0.2, 0.6) * f_hi))
    alpha = 0.0
    if rng.random() < 0.5:
        f_mid = np.sqrt(f_lo * f_hi)
        inv_g = max(1.0 / np.abs(np.interp(np.log(f_mid), np.log(c.freq_hz), np.abs(c.response))) for c in frf.configs)
        alpha = float(1.0 / (_log_uniform(rng, 3.0, 30.0) * inv_g))
    return Spec(gm=gm, pm_deg=pm_deg, mt=mt, alpha=alpha, n=2, tau_s=tau_s)


def benchmark_family(n_freq: int = 300, f_lo_hz: float = 0.1, f_hi_hz: float = 100.0, delay_s: float = 0.002) -> tuple[list[FlexibleJoint], FRFData]:
    """Four configurations of one joint: link inertia spanning 50x, first resonance 45 -> 10 Hz,
    a second mode above it, a two-sample loop delay at 1 kHz; log grid over 0.1-100 Hz.

    Returns
    -------
    plants : list of FlexibleJoint
    frf : FRFData
    """
    # Two-mass picture: the anti-resonance sits at w_n sqrt(J_motor / (J_motor + J_link)).
    j_motor = 0.5
    plants = []
    for j_link, f_n in zip(np.geomspace(0.1, 5.0, 4), np.geomspace(45.0, 10.0, 4)):
        wn = 2 * np.pi * f_n
        wa = wn * np.sqrt(j_motor / (j_motor + j_link))
        second = (2 * np.pi * 70.0, 0.03, 2 * np.pi * 85.0, 0.04)
        plants.append(FlexibleJoint(j_motor + j_link, 0.05, ((wa, 0.03, wn, 0.05), second), delay_s))
    freq = np.geomspace(f_lo_hz, f_hi_hz, n_freq)
    omega = 2 * np.pi * freq
    resp = np.column_stack([p.evaluate(omega) for p in plants])
    names = [f"J{p.inertia_kgm2:.2f}" for p in plants]
    frf = FRFData.from_arrays(freq, resp, names=names, thetas=[p.inertia_kgm2 for p in plants], metadata={"units": "rad/Nm", "source": "benchmark_family"})
    return plants, frf


def sample_frf(seed: int = 0, noise: float = 0.01) -> FRFData:
    """The bundled sample (``static_data/sample_frf.csv``): :func:`benchmark_family` on 200 lines,
    with 1 % complex measurement noise, as a small stand-in for a measured joint.

    Regenerate with ``python -m fjrtune.solver.plants``.
    """
    _, frf = benchmark_family(n_freq=200)
    resp = noisy([c.response for c in frf.configs], np.random.default_rng(seed), noise)
    meta = {"joint": "sample", "units": "rad/Nm", "source": "fjrtune.solver.plants.sample_frf (parametric, 1% noise)"}
    return FRFData.from_arrays([c.freq_hz for c in frf.configs], resp, names=frf.names, thetas=frf.thetas, metadata=meta)


if __name__ == "__main__":
    import importlib.resources

    target = importlib.resources.files("fjrtune.static_data").joinpath("sample_frf.csv")
    sample_frf().to_csv(str(target))
    print(f"wrote {target}")

"""Parametric flexible-joint plants (METHOD.md eq. 1), for tests, benchmarks and the sample data.

G(s) = e^{-s Td} / (J s^2 + B s) * prod_k (w_nk^2 / w_ak^2) (s^2 + 2 eta_ak w_ak s + w_ak^2) /
(s^2 + 2 eta_nk w_nk s + w_nk^2): unit DC gain of each flexible factor, so J is the total inertia.
Units: J in kg m^2, B in N m s/rad, frequencies in rad/s, delay in s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .frf import FRFData


@dataclass(frozen=True)
class FlexibleJoint:
    """Rigid body plus flexible modes, with a transport delay.

    Parameters
    ----------
    inertia_kgm2, damping_nms_per_rad : float
        J and B of the rigid-body part.
    modes : tuple of (w_a, eta_a, w_n, eta_n)
        Anti-resonance and resonance pairs, w in rad/s.
    delay_s : float
    """

    inertia_kgm2: float
    damping_nms_per_rad: float = 0.0
    modes: tuple[tuple[float, float, float, float], ...] = ()
    delay_s: float = 0.0

    def evaluate(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """G(j w)."""
        s = 1j * np.asarray(omega_rad_s, dtype=float)
        g = np.exp(-s * self.delay_s) / (self.inertia_kgm2 * s**2 + self.damping_nms_per_rad * s)
        for wa, ea, wn, en in self.modes:
            g = g * (wn**2 / wa**2) * (s**2 + 2 * ea * wa * s + wa**2) / (s**2 + 2 * en * wn * s + wn**2)
        return g

    def tf(self):
        """The delay-free part as a python-control TransferFunction."""
        import control

        num, den = np.array([1.0]), np.array([self.inertia_kgm2, self.damping_nms_per_rad, 0.0])
        for wa, ea, wn, en in self.modes:
            num = np.polymul(num, (wn**2 / wa**2) * np.array([1.0, 2 * ea * wa, wa**2]))
            den = np.polymul(den, [1.0, 2 * en * wn, wn**2])
        return control.tf(num, den)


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
    rng = np.random.default_rng(seed)
    noisy = []
    for c in frf.configs:
        e = noise * (rng.standard_normal(c.freq_hz.size) + 1j * rng.standard_normal(c.freq_hz.size)) / np.sqrt(2)
        noisy.append(c.response * (1 + e))
    meta = {"joint": "sample", "units": "rad/Nm", "source": "fjrtune.solver.plants.sample_frf (parametric, 1% noise)"}
    return FRFData.from_arrays([c.freq_hz for c in frf.configs], noisy, names=frf.names, thetas=frf.thetas, metadata=meta)


if __name__ == "__main__":
    import importlib.resources

    target = importlib.resources.files("fjrtune.static_data").joinpath("sample_frf.csv")
    sample_frf().to_csv(str(target))
    print(f"wrote {target}")

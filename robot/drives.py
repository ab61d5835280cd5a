"""Joint drives: the 7 discrete joint controllers as one block-diagonal state-space.

Each joint runs a discrete C(z) = num/den (a gains file's ``discrete`` block) on the error of one
measured angle: the link angle (the controllers fjrtune designs) or the motor angle (the stiff
holding loops used while measuring an FRF). Stacking the seven in direct-form II transposed gives

    [u; x_next] = G @ [x; e],   e = r - m   (m = [link angles; motor angles], 14 values)

so one sample of all controllers is one matrix-vector product.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

from fjrtune.solver.controller import Controller

from .params import N_JOINTS

Feedback = Literal["link", "motor"]


@dataclass(frozen=True)
class JointDrive:
    """One joint's discrete controller and the angle it feeds back."""

    controller: Controller
    feedback: Feedback = "link"

    def __post_init__(self) -> None:
        if self.controller.ts_s is None:
            raise ValueError("a drive controller must be discrete (in z, with a sample time)")
        if self.feedback not in ("link", "motor"):
            raise ValueError(f"feedback {self.feedback!r} must be 'link' or 'motor'")


def state_space(controller: Controller) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Direct-form II transposed (A, B, C, D) of a discrete SISO controller (den[0] == 1)."""
    den = np.asarray(controller.den, dtype=float)
    num = np.asarray(controller.num, dtype=float)
    n = den.size - 1
    num = np.concatenate([np.zeros(n + 1 - num.size), num])
    b0 = num[0]
    a = np.zeros((n, n))
    if n:
        a[:, 0] = -den[1:]
        a[: n - 1, 1:] = np.eye(n - 1)
    b = num[1:] - den[1:] * b0
    c = np.zeros(n)
    if n:
        c[0] = 1.0
    return a, b, c, float(b0)


@dataclass(frozen=True)
class DriveBank:
    """The seven joint drives, stacked.

    Attributes
    ----------
    G : ndarray (7 + n, n + 14)
        ``[u; x_next] = G @ [x; e]``.
    n_states : int
    ts_s : float
    """

    drives: tuple[JointDrive, ...]
    G: np.ndarray
    n_states: int
    ts_s: float

    @classmethod
    def from_drives(cls, drives: Sequence[JointDrive]) -> "DriveBank":
        drives = tuple(drives)
        if len(drives) != N_JOINTS:
            raise ValueError(f"need one drive per joint ({N_JOINTS}), got {len(drives)}")
        ts = {d.controller.ts_s for d in drives}
        if len(ts) != 1:
            raise ValueError(f"all joint controllers must share one sample time, got {sorted(ts)} s")
        blocks = [state_space(d.controller) for d in drives]
        n = sum(b[0].shape[0] for b in blocks)
        g = np.zeros((N_JOINTS + n, n + 2 * N_JOINTS))
        off = 0
        for j, ((a, b, c, d), drive) in enumerate(zip(blocks, drives)):
            k = a.shape[0]
            col = n + j + (N_JOINTS if drive.feedback == "motor" else 0)
            g[j, off:off + k] = c
            g[j, col] = d
            g[N_JOINTS + off:N_JOINTS + off + k, off:off + k] = a
            g[N_JOINTS + off:N_JOINTS + off + k, col] = b
            off += k
        return cls(drives, g, n, ts.pop())

    def initial_state(self, u0: np.ndarray | None = None) -> np.ndarray:
        """Controller state giving output ``u0`` at zero error in steady state (default zeros).

        Only meaningful for controllers with an integrator; others start at zero.
        """
        x = np.zeros(self.n_states)
        if u0 is None:
            return x
        off = 0
        for j, d in enumerate(self.drives):
            a, b, c, dd = state_space(d.controller)
            k = a.shape[0]
            if k and abs(np.polyval(d.controller.den, 1.0)) < 1e-9:
                # steady state x = A x with C x = u0: solve (I - A) x = 0, C x = u0 in least squares
                m = np.vstack([np.eye(k) - a, c[None, :]])
                rhs = np.concatenate([np.zeros(k), [u0[j]]])
                x[off:off + k] = np.linalg.lstsq(m, rhs, rcond=None)[0]
            off += k
        return x


def pd_controller(kp: float, kd: float, ts_s: float, filter_hz: float = 100.0) -> Controller:
    """Discrete PD with a filtered derivative: Tustin of kp + kd s / (s / w_f + 1)."""
    wf = 2 * np.pi * filter_hz
    # (kp (s/wf + 1) + kd s) / (s/wf + 1)
    cont = Controller(np.array([kp / wf + kd, kp]), np.array([1.0 / wf, 1.0]))
    return cont.discretize(ts_s)


def pd_gains(inertia_kgm2: float, bandwidth_hz: float, damping_ratio: float = 0.7) -> tuple[float, float]:
    """(kp, kd) placing a double pole at ``bandwidth_hz`` for a rigid inertia."""
    w = 2 * np.pi * bandwidth_hz
    return inertia_kgm2 * w**2, 2 * damping_ratio * inertia_kgm2 * w

"""Joint drives: the 7 discrete joint controllers as one block-diagonal state-space.

Each joint runs a discrete C(z) = num/den (a gains file's ``discrete`` block) on the error of one
measured angle: the link angle (the controllers fjrtune designs) or the motor angle (the stiff
holding loops used while measuring an FRF). Stacking the fixed ones in direct-form II transposed
gives

    [u; x_next] = G @ [x; e],   e = r - m   (m = [link angles; motor angles], 14 values)

so one sample of all fixed controllers is one matrix-vector product.

A scheduled joint (a gains file's ``scheduled.discrete`` block, :class:`ScheduledDrives`) runs
its controller frozen at theta = M(q)[j, j] of the measured link angles, the coefficients
evaluated every sample, in direct form I: its state is the past errors and commands, which are
signals and do not jump when the coefficients move (the state of direct form II, or of any
realization with internal states, is scaled by the coefficients, so a change of theta would
change what the stored state means). Its rows of G are zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

from fjrtune.solver.controller import Controller
from fjrtune.solver.scheduled import ScheduledController

from .params import N_JOINTS

Feedback = Literal["link", "motor"]


@dataclass(frozen=True)
class JointDrive:
    """One joint's discrete controller and the angle it feeds back.

    ``controller`` is a fixed :class:`~fjrtune.solver.controller.Controller` or a
    :class:`~fjrtune.solver.scheduled.ScheduledController` scheduled on the joint's reflected link
    inertia theta = M(q)[j, j] (kg m^2) of the measured link angles.
    """

    controller: Controller | ScheduledController
    feedback: Feedback = "link"

    def __post_init__(self) -> None:
        if self.controller.ts_s is None:
            raise ValueError("a drive controller must be discrete (in z, with a sample time)")
        if self.feedback not in ("link", "motor"):
            raise ValueError(f"feedback {self.feedback!r} must be 'link' or 'motor'")

    @property
    def scheduled(self) -> bool:
        """Whether the controller is scheduled on theta."""
        return isinstance(self.controller, ScheduledController)

    def frozen(self, theta: float) -> "JointDrive":
        """This drive with its controller frozen at ``theta`` (clamped to the verified range as the
        drive does); a fixed drive is returned as it is."""
        if not self.scheduled:
            return self
        lo, hi = self.controller.theta_range
        return JointDrive(self.controller.at(min(max(float(theta), lo), hi)), self.feedback)


class ScheduledDrives:
    """The scheduled joints of a bank, vectorized over them, in direct form I.

    For joint s with theta clamped to its verified range and x = (theta - center) / scale,
    b(x) = sum_k x^k num_k and a(x) = sum_k x^k den_k (in z^-1: the polynomials in z, the numerator
    padded to the denominator's length; joints of lower order padded with zeros at the end), and

        u_k = (sum_i b_i(x_k) e_{k-i} - sum_{i>=1} a_i(x_k) u_{k-i}) / a_0(x_k)

    The state is the past e and u only: it means the same thing whatever the coefficients, so a
    moving theta changes the next command through the coefficients alone (no jump of a stored
    state). It starts at rest (zero past errors and commands).

    Parameters
    ----------
    joints : tuple of int
        The 0-based joints (rows of the bank) that are scheduled.
    columns : ndarray of int
        Per scheduled joint, the column of the 14 measured angles its error is taken from.
    controllers : tuple of ScheduledController
    """

    def __init__(self, joints: tuple[int, ...], columns: np.ndarray, controllers: tuple[ScheduledController, ...]) -> None:
        self.joints = np.asarray(joints, dtype=int)
        self.columns = np.asarray(columns, dtype=int)
        self.controllers = tuple(controllers)
        n_terms = max(c.degree for c in controllers) + 1
        length = max(c.den[0].size for c in controllers)
        s = len(controllers)
        width = 2 * length - 1
        # One sample is a few fixed-size products (the simulator calls this every 1 kHz sample, so
        # the count of numpy calls is its cost): terms = weights @ h, with row k*S + s holding
        # [num_k; -den_k[1:]] of joint s in its block of the flattened history h (S, 2L - 1);
        # numerator(x) = summing @ (x^k * terms) and a_0(x) = leads @ x^k, x^k stacked as (K*S,).
        self.weights = np.zeros((n_terms * s, s * width))
        self.leads = np.zeros((s, n_terms * s))
        for i, c in enumerate(controllers):
            na = c.den[0].size
            for k, (num, den) in enumerate(zip(c.num, c.den)):
                row = self.weights[k * s + i, i * width:(i + 1) * width]
                row[na - num.size:na] = num  # the numerator padded to the denominator's length
                row[length:length + na - 1] = -den[1:]
                self.leads[i, k * s + i] = den[0]
        self.summing = np.tile(np.eye(s), n_terms)
        self.x_lo = np.array([(c.theta_range[0] - c.center) / c.scale for c in controllers])
        self.x_hi = np.array([(c.theta_range[1] - c.center) / c.scale for c in controllers])
        self.center = np.array([c.center for c in controllers])
        self.inv_scale = 1.0 / np.array([c.scale for c in controllers])
        self.length = length
        self.n_terms = n_terms
        # history h = [e_k, e_{k-1}, ..., e_{k-L+1}, u_{k-1}, ..., u_{k-L+1}] per joint
        self.history = np.zeros((s, width))
        self._h = self.history.reshape(-1)  # a view: the same memory, flat for the product
        self._powers = np.ones(n_terms * s)  # x^0 (ones), x^1, ... of every joint
        self._x = self._powers[s:2 * s] if n_terms > 1 else np.empty(s)
        self._terms = np.empty(n_terms * s)
        self._u = np.empty(s)
        self._den = np.empty(s)

    def reset(self) -> None:
        """Back to rest: zero past errors and commands."""
        self.history[:] = 0.0

    def step(self, theta: np.ndarray, error: np.ndarray) -> np.ndarray:
        """The commands of one sample from each scheduled joint's ``theta`` and ``error``; the
        history moves one sample on.

        Parameters
        ----------
        theta : ndarray (S,)
            Each scheduled joint's scheduling value M(q)[j, j] (kg m^2) this sample.
        error : ndarray (S,)
            Each scheduled joint's error r - m (rad) this sample.

        Returns
        -------
        ndarray (S,)
            The commands (Nm); a buffer the next step overwrites.
        """
        h, length, s = self.history, self.length, self.x_lo.size
        h[:, 1:length] = h[:, :length - 1]
        h[:, 0] = error
        x = self._x
        np.subtract(theta, self.center, out=x)
        np.multiply(x, self.inv_scale, out=x)
        np.maximum(x, self.x_lo, out=x)
        np.minimum(x, self.x_hi, out=x)
        powers = self._powers
        for k in range(2, self.n_terms):
            np.multiply(powers[(k - 1) * s:k * s], x, out=powers[k * s:(k + 1) * s])
        terms = self._terms
        self.weights.dot(self._h, out=terms)
        np.multiply(terms, powers, out=terms)
        u = self._u
        self.summing.dot(terms, out=u)
        self.leads.dot(powers, out=self._den)
        np.divide(u, self._den, out=u)
        if length > 1:
            h[:, length + 1:] = h[:, length:-1]
            h[:, length] = u
        return u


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
        # a scheduled drive has no states in G and a zero row: ScheduledDrives computes its command
        blocks = [state_space(d.controller) if not d.scheduled else (np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0)
                  for d in drives]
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

    @property
    def scheduled_joints(self) -> tuple[int, ...]:
        """The 0-based joints whose controller is scheduled on theta."""
        return tuple(j for j, d in enumerate(self.drives) if d.scheduled)

    def scheduled_drives(self) -> ScheduledDrives | None:
        """A fresh (at rest) direct-form-I runner of the scheduled joints, None without any."""
        joints = self.scheduled_joints
        if not joints:
            return None
        cols = np.array([j + (N_JOINTS if self.drives[j].feedback == "motor" else 0) for j in joints])
        return ScheduledDrives(joints, cols, tuple(self.drives[j].controller for j in joints))

    def frozen(self, theta: np.ndarray) -> "DriveBank":
        """The bank with every scheduled controller frozen at its joint's ``theta[j]`` (clamped to
        its verified range): the fixed bank the linearization at a pose closes."""
        if not self.scheduled_joints:
            return self
        return DriveBank.from_drives([d.frozen(float(theta[j])) for j, d in enumerate(self.drives)])

    def initial_state(self, u0: np.ndarray | None = None) -> np.ndarray:
        """Controller state giving output ``u0`` at zero error in steady state (default zeros).

        Only meaningful for controllers with an integrator; others start at zero.
        """
        x = np.zeros(self.n_states)
        if u0 is None:
            return x
        off = 0
        for j, d in enumerate(self.drives):
            if d.scheduled:
                continue  # no states in G: its direct-form-I history starts at rest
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

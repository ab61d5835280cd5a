"""A small dense primal-dual interior-point solver for the synthesis subproblem (compiled by numba).

The subproblem (fjrtune.solver._conic) has a handful of variables (the controller coefficients and
s: n <= ~13) and a few hundred to a few thousand rows: linear rows, one second-order cone of
dimension n (the ball) and many cones of dimension 3. Clarabel solves it through a sparse LDL
factorization of the whole KKT system, rebuilt for every subproblem; most of its time goes to that
system's set-up and to per-row work. Here the Newton system is reduced to its n x n normal
equations G' W^-2 G (W the Nesterov-Todd scaling), formed and factored densely: one pass over the
rows and an n x n Cholesky factorization per iteration.

The method is the infeasible-start primal-dual path-following method with Mehrotra's
predictor-corrector and Nesterov-Todd scaling, as in CVXOPT's ``coneqp`` (L. Vandenberghe, "The
CVXOPT linear and quadratic cone program solvers", 2010, sections 4-5 and 7): no homogeneous
embedding, since the subproblem is always feasible and bounded (|x| <= 1, s <= s_cap) up to the
synthesis' own degenerate cases. Whenever it does not reach the tolerances (an infeasible or
numerically hard subproblem), :func:`fjrtune.solver._conic.solve` hands the same problem to
Clarabel, whose homogeneous embedding then says why.

Problem: minimize c'x subject to G x + s = h, s in K, K = R+^l x Q^{d_1} x ... x Q^{d_k}.
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; without it Clarabel solves alone
    numba = None

if numba is not None:
    _jit = numba.njit(cache=True, nogil=True)
    # the dot products over the rows may be summed in any order (SIMD): rounding-level changes only
    _jit_sum = numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
    # a small piece of the kernels, inlined where it is called (a call per cone was measured 65 %
    # slower on a search's subproblems)
    _jit_inline = numba.njit(cache=True, nogil=True, inline="always")
else:  # pragma: no cover
    def _jit(f):
        return f

    _jit_sum = _jit_inline = _jit

# Status codes of :func:`solve_dense`.
SOLVED = 0
NOT_CONVERGED = 1
NUMERICAL = 2

# Tolerances as Clarabel's defaults (the synthesis keeps 1e-6 of slack in hand: synthesis._TIGHTEN)
TOL_FEAS = 1e-8
TOL_GAP_ABS = 1e-8
TOL_GAP_REL = 1e-8
MAX_ITER = 60
_STEP = 0.99  # fraction of the step to the cone's boundary


@_jit_inline
def _dot1(a, b, o, d):
    """a1' b1 of the cone at offset o, dimension d (the parts after the first entry)."""
    if d == 3:  # most cones: straight-line code
        return a[o + 1] * b[o + 1] + a[o + 2] * b[o + 2]
    t = 0.0
    for j in range(1, d):
        t += a[o + j] * b[o + j]
    return t


@_jit
def scale(s, z, l, off, dims, wl, beta, v):
    """NT scaling of (s, z): for the linear rows wl = sqrt(s/z); per cone beta and v
    (W = beta (2 v v' - J)). Returns False when a point left the cone's interior."""
    for i in range(l):
        if s[i] <= 0.0 or z[i] <= 0.0:
            return False
        wl[i] = np.sqrt(s[i] / z[i])
    for k in range(dims.size):
        o, d = off[k], dims[k]
        s1 = np.sqrt(_dot1(s, s, o, d))
        z1 = np.sqrt(_dot1(z, z, o, d))
        if s[o] <= s1 or z[o] <= z1:
            return False
        sn = np.sqrt((s[o] - s1) * (s[o] + s1))
        zn = np.sqrt((z[o] - z1) * (z[o] + z1))
        dot = s[o] * z[o] + _dot1(s, z, o, d)
        gamma = np.sqrt(0.5 * (1.0 + dot / (sn * zn)))
        beta[k] = np.sqrt(sn / zn)
        # w = (s/sn + J z/zn) / (2 gamma); v = (w + e) / sqrt(2 (w0 + 1))
        w0 = (s[o] / sn + z[o] / zn) / (2.0 * gamma)
        c = 1.0 / np.sqrt(2.0 * (w0 + 1.0))
        v[o] = (w0 + 1.0) * c
        for j in range(1, d):
            v[o + j] = (s[o + j] / sn - z[o + j] / zn) / (2.0 * gamma) * c
    return True

@_jit
def apply_w(x, l, off, dims, wl, beta, v, inverse, out):
    """out = W x, or W^-1 x (W = beta (2 v v' - J), W^-1 = (2 J v v' J - J) / beta)."""
    for i in range(l):
        out[i] = x[i] / wl[i] if inverse else x[i] * wl[i]
    sign = -1.0 if inverse else 1.0  # W^-1 is W with v1 -> -v1 and beta -> 1 / beta
    for k in range(dims.size):
        o, d = off[k], dims[k]
        b = 1.0 / beta[k] if inverse else beta[k]
        if d == 3:
            v0, v1, v2 = v[o], sign * v[o + 1], sign * v[o + 2]
            t = 2.0 * (v0 * x[o] + v1 * x[o + 1] + v2 * x[o + 2])
            out[o] = b * (v0 * t - x[o])
            out[o + 1] = b * (v1 * t + x[o + 1])
            out[o + 2] = b * (v2 * t + x[o + 2])
        else:
            t = v[o] * x[o]
            for j in range(1, d):
                t += sign * v[o + j] * x[o + j]
            out[o] = b * (2.0 * v[o] * t - x[o])
            for j in range(1, d):
                out[o + j] = b * (2.0 * sign * v[o + j] * t + x[o + j])

@_jit
def apply_w_inv_cols(gt, l, off, dims, wl, beta, v, out):
    """out' = W^-1 G for gt = G' (n x rows: each coefficient's column of G as a row)."""
    n = gt.shape[0]
    for i in range(l):
        r = 1.0 / wl[i]
        for c in range(n):
            out[c, i] = gt[c, i] * r
    for k in range(dims.size):
        o, d = off[k], dims[k]
        b = 1.0 / beta[k]
        if d == 3:
            v0, v1, v2 = v[o], v[o + 1], v[o + 2]
            for c in range(n):
                g0, g1, g2 = gt[c, o], gt[c, o + 1], gt[c, o + 2]
                t = 2.0 * (v0 * g0 - v1 * g1 - v2 * g2)
                out[c, o] = b * (v0 * t - g0)
                out[c, o + 1] = b * (g1 - v1 * t)
                out[c, o + 2] = b * (g2 - v2 * t)
        else:
            for c in range(n):
                t = v[o] * gt[c, o]
                for j in range(1, d):
                    t -= v[o + j] * gt[c, o + j]
                out[c, o] = b * (2.0 * v[o] * t - gt[c, o])
                for j in range(1, d):
                    out[c, o + j] = b * (-2.0 * v[o + j] * t + gt[c, o + j])

@_jit
def jordan(u, w, l, off, dims, out):
    """out = u o w (Jordan product, per cone)."""
    for i in range(l):
        out[i] = u[i] * w[i]
    for k in range(dims.size):
        o, d = off[k], dims[k]
        if d == 3:
            out[o] = u[o] * w[o] + u[o + 1] * w[o + 1] + u[o + 2] * w[o + 2]
            out[o + 1] = u[o] * w[o + 1] + w[o] * u[o + 1]
            out[o + 2] = u[o] * w[o + 2] + w[o] * u[o + 2]
            continue
        t = 0.0
        for j in range(d):
            t += u[o + j] * w[o + j]
        out[o] = t
        for j in range(1, d):
            out[o + j] = u[o] * w[o + j] + w[o] * u[o + j]


@_jit
def jordan_solve(lam, r, l, off, dims, out):
    """out with lam o out = r (per cone)."""
    for i in range(l):
        out[i] = r[i] / lam[i]
    for k in range(dims.size):
        o, d = off[k], dims[k]
        l1r1 = _dot1(lam, r, o, d)
        n1 = np.sqrt(_dot1(lam, lam, o, d))
        u0 = (lam[o] * r[o] - l1r1) / ((lam[o] - n1) * (lam[o] + n1))
        out[o] = u0
        inv = 1.0 / lam[o]
        for j in range(1, d):
            out[o + j] = (r[o + j] - u0 * lam[o + j]) * inv


@_jit
def max_step(lam, dv, l, off, dims):
    """Largest a with lam + a dv in the cone (lam in its interior); inf when unbounded."""
    a = np.inf
    for i in range(l):
        if dv[i] < 0.0:
            a = min(a, -lam[i] / dv[i])
    for k in range(dims.size):
        o, d = off[k], dims[k]
        l1 = _dot1(lam, lam, o, d)
        d1 = _dot1(dv, dv, o, d)
        ld = _dot1(lam, dv, o, d)
        # f(a) = (l0 + a d0)^2 - |l1 + a d1|^2 = qa a^2 + qb a + qc, qc > 0
        qa = dv[o] * dv[o] - d1
        qb = 2.0 * (lam[o] * dv[o] - ld)
        qc = (lam[o] - np.sqrt(l1)) * (lam[o] + np.sqrt(l1))
        root = np.inf
        if qa == 0.0:
            if qb < 0.0:
                root = -qc / qb
        else:
            disc = qb * qb - 4.0 * qa * qc
            if disc >= 0.0:
                sq = np.sqrt(disc)
                # both roots, computed stably; the smallest positive one
                q = -0.5 * (qb + sq) if qb >= 0.0 else -0.5 * (qb - sq)
                r1 = q / qa
                r2 = qc / q if q != 0.0 else np.inf
                if r1 > 0.0:
                    root = min(root, r1)
                if r2 > 0.0:
                    root = min(root, r2)
        a = min(a, root)
    return a

@_jit
def shift_interior(u, l, off, dims):
    """u moved into the cone's interior as CVXOPT's coneqp starts: u + (1 + a) e when its
    smallest 'eigenvalue' a' = -a is not positive."""
    m = np.inf
    for i in range(l):
        m = min(m, u[i])
    for k in range(dims.size):
        o, d = off[k], dims[k]
        m = min(m, u[o] - np.sqrt(_dot1(u, u, o, d)))
    if m <= 0.0:
        sh = 1.0 - m
        for i in range(l):
            u[i] += sh
        for k in range(dims.size):
            u[off[k]] += sh

@_jit
def cholesky(a, out):
    """Lower Cholesky factor of a (n x n) into out; False when a is not positive definite."""
    n = a.shape[0]
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= out[j, k] * out[j, k]
        if not d > 0.0:
            return False
        out[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= out[i, k] * out[j, k]
            out[i, j] = t / out[j, j]
        for i in range(j):
            out[i, j] = 0.0
    return True

@_jit
def chol_solve(lo, b):
    """x with (lo lo') x = b."""
    n = b.size
    y = np.empty(n)
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= lo[i, k] * y[k]
        y[i] = t / lo[i, i]
    for i in range(n - 1, -1, -1):
        t = y[i]
        for k in range(i + 1, n):
            t -= lo[k, i] * y[k]
        y[i] = t / lo[i, i]
    return y

@_jit_sum
def mat_t_vec(at, x, out):
    """out = a' x for at = a' (n x rows): one dot product over the rows per coefficient."""
    n, rows = at.shape
    for c in range(n):
        t = 0.0
        a = at[c]
        for i in range(rows):
            t += a[i] * x[i]
        out[c] = t

@_jit_sum
def mat_vec(at, x, out):
    """out = a x for at = a' (n x rows)."""
    n, rows = at.shape
    for i in range(rows):
        out[i] = 0.0
    for c in range(n):
        a = at[c]
        xc = x[c]
        for i in range(rows):
            out[i] += a[i] * xc

@_jit_sum
def gram(at, out):
    """out = a' a for at = a' (n x rows)."""
    n, rows = at.shape
    for p in range(n):
        ap = at[p]
        for q in range(p, n):
            aq = at[q]
            t = 0.0
            for i in range(rows):
                t += ap[i] * aq[i]
            out[p, q] = t
            out[q, p] = t

@_jit
def _solve_compiled(gt, h, c, l, dims, tol_feas, tol_abs, tol_rel, max_iter):
    """The iteration (:func:`solve_dense`, with G given as G')."""
    n, rows = gt.shape
    nk = dims.size
    off = np.empty(nk, dtype=np.int64)
    o = l
    for k in range(nk):
        off[k] = o
        o += dims[k]
    nu = l + nk  # the cone's degree
    # start: x from least squares (G'G x = G'h - c), s = h - G x, z = -G (G'G)^-1 c, both shifted in
    gtg = np.empty((n, n))
    gram(gt, gtg)
    for i in range(n):
        gtg[i, i] += 1e-12 * (1.0 + gtg[i, i])
    chol = np.empty((n, n))
    if not cholesky(gtg, chol):
        return NUMERICAL, np.zeros(n), 0, np.zeros(4)
    vn = np.empty(n)
    mat_t_vec(gt, h, vn)
    x = chol_solve(chol, vn - c)
    s = np.empty(rows)
    mat_vec(gt, x, s)
    s = h - s
    z = np.empty(rows)
    mat_vec(gt, chol_solve(chol, c), z)
    z = -z
    shift_interior(s, l, off, dims)
    shift_interior(z, l, off, dims)
    wl = np.empty(l)
    beta = np.empty(nk)
    v = np.empty(rows)
    gs = np.empty((n, rows))
    hm = np.empty((n, n))
    lam = np.empty(rows)
    tmp = np.empty(rows)
    tmp2 = np.empty(rows)
    u = np.empty(rows)
    rs = np.empty(rows)
    dzt = np.empty(rows)
    dst = np.empty(rows)
    dza = np.empty(rows)
    dsa = np.empty(rows)
    rx = np.empty(n)
    rz = np.empty(rows)
    for it in range(max_iter):
        mat_t_vec(gt, z, rx)
        rx += c
        mat_vec(gt, x, rz)
        rz += s - h
        gap = np.sum(s * z)
        pcost = np.sum(c * x)
        dcost = -np.sum(h * z)
        # residuals relative to the terms they are made of (infinity norms, as Clarabel)
        pres = np.max(np.abs(rz)) / max(1.0, np.max(np.abs(h)), np.max(np.abs(s)))
        dres = np.max(np.abs(rx)) / max(1.0, np.max(np.abs(c)), np.max(np.abs(rx - c)))
        rel = abs(pcost - dcost) / max(1e-300, min(abs(pcost), abs(dcost)))
        if pres <= tol_feas and dres <= tol_feas and (gap <= tol_abs or gap <= tol_rel * max(1e-300, min(abs(pcost), abs(dcost)))):
            return SOLVED, x, it, np.array([pres, dres, gap, rel])
        if not scale(s, z, l, off, dims, wl, beta, v):
            return NUMERICAL, x, it, np.array([pres, dres, gap, rel])  # a point left its cone: rounding
        apply_w(z, l, off, dims, wl, beta, v, False, lam)  # lambda = W z
        apply_w_inv_cols(gt, l, off, dims, wl, beta, v, gs)  # (W^-1 G)'
        gram(gs, hm)
        for i in range(n):
            hm[i, i] += 1e-13 * (1.0 + hm[i, i])
        # the factorization, once for both directions
        if not cholesky(hm, chol):
            return NUMERICAL, x, it, np.array([pres, dres, gap, rel])  # normal equations not positive definite
        mu = gap / nu
        sigma = 0.0
        for step in range(2):
            # r_s: -lam o lam (predictor); then - dsa o dza + sigma mu e (corrector)
            jordan(lam, lam, l, off, dims, rs)
            for i in range(rows):
                rs[i] = -rs[i]
            if step == 1:
                jordan(dsa, dza, l, off, dims, tmp)
                for i in range(rows):
                    rs[i] -= tmp[i]
                for i in range(l):
                    rs[i] += sigma * mu
                for k in range(nk):
                    rs[off[k]] += sigma * mu
            jordan_solve(lam, rs, l, off, dims, u)  # u = lam \ r_s
            # G'W^-2 G dx = -rx - G'W^-1 (W^-1 rz + u)
            apply_w(rz, l, off, dims, wl, beta, v, True, tmp)
            for i in range(rows):
                tmp[i] += u[i]
            mat_t_vec(gs, tmp, vn)
            dx = chol_solve(chol, -rx - vn)
            # dz~ = W dz = W^-1 G dx + W^-1 rz + u; ds~ = u - dz~
            mat_vec(gs, dx, dzt)
            for i in range(rows):
                dzt[i] += tmp[i]
            # iterative refinement against the dual equation G' dz = -rx (G' dz = (W^-1 G)' dz~):
            # H formed from rows scaled by up to 1/mu loses what the step needs near the end
            for _ in range(2):
                mat_t_vec(gs, dzt, vn)
                dd = chol_solve(chol, -rx - vn)
                dx += dd
                mat_vec(gs, dd, tmp2)
                for i in range(rows):
                    dzt[i] += tmp2[i]
            for i in range(rows):
                dst[i] = u[i] - dzt[i]
            a = min(max_step(lam, dst, l, off, dims), max_step(lam, dzt, l, off, dims))
            if step == 0:
                alpha = min(1.0, a)
                sigma = (1.0 - alpha) ** 3
                dza[:] = dzt
                dsa[:] = dst
            else:
                alpha = min(1.0, _STEP * a)
        # back from the scaled directions: dz = W^-1 dz~, ds = W ds~
        apply_w(dzt, l, off, dims, wl, beta, v, True, tmp)
        apply_w(dst, l, off, dims, wl, beta, v, False, tmp2)
        for i in range(n):
            x[i] += alpha * dx[i]
        for i in range(rows):
            z[i] += alpha * tmp[i]
            s[i] += alpha * tmp2[i]
        if not np.isfinite(alpha) or alpha < 1e-10:
            return NUMERICAL, x, it, np.array([pres, dres, gap, rel])  # stalled
    return NOT_CONVERGED, x, max_iter, np.zeros(4)


def available() -> bool:
    """True when the compiled solver can be used (numba imported)."""
    return numba is not None


def solve_dense(g: np.ndarray, h: np.ndarray, c: np.ndarray, n_linear: int, soc_dims: np.ndarray) -> tuple[int, np.ndarray, int, np.ndarray]:
    """Solve minimize c'x subject to G x + s = h, s in R+^n_linear x Q^{soc_dims[0]} x ...

    Parameters
    ----------
    g : ndarray, shape (rows, n)
        Dense, the rows in the cones' order.
    h : ndarray, shape (rows,)
    c : ndarray, shape (n,)
    n_linear : int
        Rows of the nonnegative orthant, first.
    soc_dims : ndarray of int
        Dimensions of the second-order cones, in order, after the linear rows.

    Returns
    -------
    status : int
        ``SOLVED``; ``NOT_CONVERGED`` (iteration limit) or ``NUMERICAL`` (a scaling, a
        factorization or the step failed: an infeasible or numerically hard problem).
    x : ndarray
        The last iterate (the solution when solved).
    iterations : int
    residuals : ndarray
        Relative primal and dual residuals, s'z and the relative gap at the last check.
    """
    if numba is None:
        return NUMERICAL, np.zeros(c.size), 0, np.zeros(4)
    return _solve_compiled(np.ascontiguousarray(g.T, dtype=np.float64), np.ascontiguousarray(h, dtype=np.float64),
                           np.ascontiguousarray(c, dtype=np.float64), int(n_linear), np.ascontiguousarray(soc_dims, dtype=np.int64),
                           TOL_FEAS, TOL_GAP_ABS, TOL_GAP_REL, MAX_ITER)


def warm() -> None:
    """Compile the solver, or load it from numba's cache, now: a process that starts workers
    calls it first, so that forked workers inherit it instead of each compiling it again."""
    # min x1 + x2 with |x| <= 1 (a cone of dimension 3 over (1, x)) and x >= -1: x = -(1, 1)/sqrt(2)
    g = np.vstack([-np.eye(2), np.zeros((1, 2)), -np.eye(2)])
    solve_dense(g, np.r_[1.0, 1.0, 1.0, 0.0, 0.0], np.ones(2), 2, np.array([3]))

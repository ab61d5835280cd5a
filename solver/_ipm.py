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
    # error_model="numpy": a division by zero gives inf or nan instead of raising, so that the
    # loops need no zero test per division and are vectorized; the kernels' own tests (the cone's
    # interior, a finite step) catch such values
    _jit = numba.njit(cache=True, nogil=True, error_model="numpy")
    # the dot products over the rows may be summed in any order (SIMD): rounding-level changes only
    _jit_sum = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "contract"})
    # a small piece of the kernels, inlined where it is called (a call per cone was measured 65 %
    # slower on a search's subproblems)
    _jit_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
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


# The cones as the kernels walk them (:func:`_cone_layout`): each cone of another dimension than 3
# (the ball) on its own, the cones of dimension 3 (nearly all rows) in runs of consecutive ones.
# A run's loop indexes a view of its rows (3 j, 3 j + 1, 3 j + 2), which the compiler turns into
# vector instructions; walked one cone at a time through an offset table, with a return inside the
# loop, the same arithmetic ran one cone at a time. Each cone's arithmetic is written as before,
# so that the results are the same to the last bit.


@_jit_inline
def _dot1(a, b, o, d):
    """a1' b1 of the cone at offset o, dimension d (the parts after the first entry)."""
    t = 0.0
    for j in range(1, d):
        t += a[o + j] * b[o + j]
    return t


@_jit
def _cone_layout(l, dims):
    """(offset, dimension, index) of each cone whose dimension is not 3, and (offset, count,
    index of the first) of each run of consecutive cones of dimension 3."""
    nk = dims.size
    gen = np.empty((nk, 3), dtype=np.int64)
    runs = np.empty((nk, 3), dtype=np.int64)
    ng, nr = 0, 0
    o = l
    for k in range(nk):
        d = dims[k]
        if d != 3:
            gen[ng, 0], gen[ng, 1], gen[ng, 2] = o, d, k
            ng += 1
        elif nr > 0 and runs[nr - 1, 0] + 3 * runs[nr - 1, 1] == o:
            runs[nr - 1, 1] += 1
        else:
            runs[nr, 0], runs[nr, 1], runs[nr, 2] = o, 1, k
            nr += 1
        o += d
    return gen[:ng].copy(), runs[:nr].copy()


@_jit
def scale(s, z, l, gen, runs, wl, beta, v):
    """NT scaling of (s, z): for the linear rows wl = sqrt(s/z); per cone beta and v
    (W = beta (2 v v' - J)). Returns False when a point left the cone's interior."""
    outside = 0  # counted, not returned at once: a loop with an exit is not vectorized
    for i in range(l):
        outside += (s[i] <= 0.0) + (z[i] <= 0.0)
        wl[i] = np.sqrt(s[i] / z[i])
    for g in range(gen.shape[0]):
        o, d, k = gen[g, 0], gen[g, 1], gen[g, 2]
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
    for q in range(runs.shape[0]):
        o, r, k = runs[q, 0], runs[q, 1], runs[q, 2]
        sr, zr, vr, br = s[o:o + 3 * r], z[o:o + 3 * r], v[o:o + 3 * r], beta[k:k + r]
        for j in range(r):
            i = 3 * j
            s1 = np.sqrt(sr[i + 1] * sr[i + 1] + sr[i + 2] * sr[i + 2])
            z1 = np.sqrt(zr[i + 1] * zr[i + 1] + zr[i + 2] * zr[i + 2])
            outside += (sr[i] <= s1) + (zr[i] <= z1)
            sn = np.sqrt((sr[i] - s1) * (sr[i] + s1))
            zn = np.sqrt((zr[i] - z1) * (zr[i] + z1))
            dot = sr[i] * zr[i] + (sr[i + 1] * zr[i + 1] + sr[i + 2] * zr[i + 2])
            gamma = np.sqrt(0.5 * (1.0 + dot / (sn * zn)))
            br[j] = np.sqrt(sn / zn)
            w0 = (sr[i] / sn + zr[i] / zn) / (2.0 * gamma)
            c = 1.0 / np.sqrt(2.0 * (w0 + 1.0))
            vr[i] = (w0 + 1.0) * c
            vr[i + 1] = (sr[i + 1] / sn - zr[i + 1] / zn) / (2.0 * gamma) * c
            vr[i + 2] = (sr[i + 2] / sn - zr[i + 2] / zn) / (2.0 * gamma) * c
    return outside == 0


@_jit
def apply_w(x, l, gen, runs, wl, beta, v, inverse, out):
    """out = W x, or W^-1 x (W = beta (2 v v' - J), W^-1 = (2 J v v' J - J) / beta)."""
    for i in range(l):
        out[i] = x[i] / wl[i] if inverse else x[i] * wl[i]
    sign = -1.0 if inverse else 1.0  # W^-1 is W with v1 -> -v1 and beta -> 1 / beta
    for g in range(gen.shape[0]):
        o, d, k = gen[g, 0], gen[g, 1], gen[g, 2]
        b = 1.0 / beta[k] if inverse else beta[k]
        t = v[o] * x[o]
        for j in range(1, d):
            t += sign * v[o + j] * x[o + j]
        out[o] = b * (2.0 * v[o] * t - x[o])
        for j in range(1, d):
            out[o + j] = b * (2.0 * sign * v[o + j] * t + x[o + j])
    for q in range(runs.shape[0]):
        o, r, k = runs[q, 0], runs[q, 1], runs[q, 2]
        xr, vr, outr, br = x[o:o + 3 * r], v[o:o + 3 * r], out[o:o + 3 * r], beta[k:k + r]
        for j in range(r):
            i = 3 * j
            b = 1.0 / br[j] if inverse else br[j]
            v0, v1, v2 = vr[i], sign * vr[i + 1], sign * vr[i + 2]
            t = 2.0 * (v0 * xr[i] + v1 * xr[i + 1] + v2 * xr[i + 2])
            outr[i] = b * (v0 * t - xr[i])
            outr[i + 1] = b * (v1 * t + xr[i + 1])
            outr[i + 2] = b * (v2 * t + xr[i + 2])


@_jit
def apply_w_inv_cols(gt, l, gen, runs, wl, beta, v, out):
    """out' = W^-1 G for gt = G' (n x rows: each coefficient's column of G as a row)."""
    n = gt.shape[0]
    for c in range(n):
        gc, oc = gt[c], out[c]
        for i in range(l):
            oc[i] = gc[i] * (1.0 / wl[i])
        for g in range(gen.shape[0]):
            o, d, k = gen[g, 0], gen[g, 1], gen[g, 2]
            b = 1.0 / beta[k]
            t = v[o] * gc[o]
            for j in range(1, d):
                t -= v[o + j] * gc[o + j]
            oc[o] = b * (2.0 * v[o] * t - gc[o])
            for j in range(1, d):
                oc[o + j] = b * (-2.0 * v[o + j] * t + gc[o + j])
        for q in range(runs.shape[0]):
            o, r, k = runs[q, 0], runs[q, 1], runs[q, 2]
            gr, vr, outr, br = gc[o:o + 3 * r], v[o:o + 3 * r], oc[o:o + 3 * r], beta[k:k + r]
            for j in range(r):
                i = 3 * j
                b = 1.0 / br[j]
                v0, v1, v2 = vr[i], vr[i + 1], vr[i + 2]
                g0, g1, g2 = gr[i], gr[i + 1], gr[i + 2]
                t = 2.0 * (v0 * g0 - v1 * g1 - v2 * g2)
                outr[i] = b * (v0 * t - g0)
                outr[i + 1] = b * (g1 - v1 * t)
                outr[i + 2] = b * (g2 - v2 * t)


@_jit
def jordan(u, w, l, gen, runs, out):
    """out = u o w (Jordan product, per cone)."""
    for i in range(l):
        out[i] = u[i] * w[i]
    for g in range(gen.shape[0]):
        o, d = gen[g, 0], gen[g, 1]
        t = 0.0
        for j in range(d):
            t += u[o + j] * w[o + j]
        out[o] = t
        for j in range(1, d):
            out[o + j] = u[o] * w[o + j] + w[o] * u[o + j]
    for q in range(runs.shape[0]):
        o, r = runs[q, 0], runs[q, 1]
        ur, wr, outr = u[o:o + 3 * r], w[o:o + 3 * r], out[o:o + 3 * r]
        for j in range(r):
            i = 3 * j
            outr[i] = ur[i] * wr[i] + ur[i + 1] * wr[i + 1] + ur[i + 2] * wr[i + 2]
            outr[i + 1] = ur[i] * wr[i + 1] + wr[i] * ur[i + 1]
            outr[i + 2] = ur[i] * wr[i + 2] + wr[i] * ur[i + 2]


@_jit
def jordan_solve(lam, r_, l, gen, runs, out):
    """out with lam o out = r (per cone)."""
    for i in range(l):
        out[i] = r_[i] / lam[i]
    for g in range(gen.shape[0]):
        o, d = gen[g, 0], gen[g, 1]
        l1r1 = _dot1(lam, r_, o, d)
        n1 = np.sqrt(_dot1(lam, lam, o, d))
        u0 = (lam[o] * r_[o] - l1r1) / ((lam[o] - n1) * (lam[o] + n1))
        out[o] = u0
        inv = 1.0 / lam[o]
        for j in range(1, d):
            out[o + j] = (r_[o + j] - u0 * lam[o + j]) * inv
    for q in range(runs.shape[0]):
        o, r = runs[q, 0], runs[q, 1]
        lr, rr, outr = lam[o:o + 3 * r], r_[o:o + 3 * r], out[o:o + 3 * r]
        for j in range(r):
            i = 3 * j
            l1r1 = lr[i + 1] * rr[i + 1] + lr[i + 2] * rr[i + 2]
            n1 = np.sqrt(lr[i + 1] * lr[i + 1] + lr[i + 2] * lr[i + 2])
            u0 = (lr[i] * rr[i] - l1r1) / ((lr[i] - n1) * (lr[i] + n1))
            outr[i] = u0
            inv = 1.0 / lr[i]
            outr[i + 1] = (rr[i + 1] - u0 * lr[i + 1]) * inv
            outr[i + 2] = (rr[i + 2] - u0 * lr[i + 2]) * inv


@_jit_inline
def _cone_step(l0, l1, d0, d1, ld):
    """Largest a with (l0, l_) + a (d0, d_) in the second-order cone, from l0, |l_|^2, d0, |d_|^2
    and l_'d_ (the point in the interior); inf when unbounded."""
    # f(a) = (l0 + a d0)^2 - |l1 + a d1|^2 = qa a^2 + qb a + qc, qc > 0. Written with selects, not
    # branches, so that a run's loop is vectorized: every expression is computed (a division by
    # zero gives inf or nan, which a select then drops)
    qa = d0 * d0 - d1
    qb = 2.0 * (l0 * d0 - ld)
    qc = (l0 - np.sqrt(l1)) * (l0 + np.sqrt(l1))
    linear = -qc / qb if qb < 0.0 else np.inf
    disc = qb * qb - 4.0 * qa * qc
    sq = np.sqrt(disc if disc >= 0.0 else 0.0)
    # both roots, computed stably; the smallest positive one
    q = -0.5 * (qb + sq) if qb >= 0.0 else -0.5 * (qb - sq)
    r1 = q / qa
    r2 = qc / q if q != 0.0 else np.inf
    root = r1 if r1 > 0.0 else np.inf
    root = r2 if r2 > 0.0 and r2 < root else root
    root = root if disc >= 0.0 else np.inf
    return linear if qa == 0.0 else root


@_jit
def max_step(lam, dv, l, gen, runs, work):
    """Largest a with lam + a dv in the cone (lam in its interior); inf when unbounded. ``work``
    holds at least as many numbers as the cones."""
    a = np.inf
    for i in range(l):
        if dv[i] < 0.0:
            a = min(a, -lam[i] / dv[i])
    for g in range(gen.shape[0]):
        o, d = gen[g, 0], gen[g, 1]
        a = min(a, _cone_step(lam[o], _dot1(lam, lam, o, d), dv[o], _dot1(dv, dv, o, d), _dot1(lam, dv, o, d)))
    for q in range(runs.shape[0]):
        o, r = runs[q, 0], runs[q, 1]
        lr, dr = lam[o:o + 3 * r], dv[o:o + 3 * r]
        # each cone's step first (vectorized), then their minimum (a reduction by comparisons is not)
        for j in range(r):
            i = 3 * j
            work[j] = _cone_step(lr[i], lr[i + 1] * lr[i + 1] + lr[i + 2] * lr[i + 2], dr[i],
                                 dr[i + 1] * dr[i + 1] + dr[i + 2] * dr[i + 2], lr[i + 1] * dr[i + 1] + lr[i + 2] * dr[i + 2])
        for j in range(r):
            a = min(a, work[j])
    return a


@_jit
def shift_interior(u, l, gen, runs):
    """u moved into the cone's interior as CVXOPT's coneqp starts: u + (1 + a) e when its
    smallest 'eigenvalue' a' = -a is not positive."""
    m = np.inf
    for i in range(l):
        m = min(m, u[i])
    for g in range(gen.shape[0]):
        o, d = gen[g, 0], gen[g, 1]
        m = min(m, u[o] - np.sqrt(_dot1(u, u, o, d)))
    for q in range(runs.shape[0]):
        o, r = runs[q, 0], runs[q, 1]
        for j in range(r):
            i = o + 3 * j
            m = min(m, u[i] - np.sqrt(u[i + 1] * u[i + 1] + u[i + 2] * u[i + 2]))
    if m <= 0.0:
        sh = 1.0 - m
        for i in range(l):
            u[i] += sh
        for g in range(gen.shape[0]):
            u[gen[g, 0]] += sh
        for q in range(runs.shape[0]):
            for j in range(runs[q, 1]):
                u[runs[q, 0] + 3 * j] += sh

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
def chol_solve(lo, b, y):
    """y with (lo lo') y = b."""
    n = b.size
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
def _abs_max(a):
    """max |a| (0 for none)."""
    m = 0.0
    for i in range(a.size):
        m = max(m, abs(a[i]))
    return m

@_jit
def _solve_compiled(gt, h, c, l, dims, tol_feas, tol_abs, tol_rel, max_iter):
    """The iteration (:func:`solve_dense`, with G given as G')."""
    n, rows = gt.shape
    nk = dims.size
    gen, runs = _cone_layout(l, dims)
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
    rn = np.empty(n)
    x = np.empty(n)
    dx = np.empty(n)
    dd = np.empty(n)
    mat_t_vec(gt, h, vn)
    chol_solve(chol, vn - c, x)
    s = np.empty(rows)
    mat_vec(gt, x, s)
    s = h - s
    z = np.empty(rows)
    chol_solve(chol, c, dd)
    mat_vec(gt, dd, z)
    z = -z
    shift_interior(s, l, gen, runs)
    shift_interior(z, l, gen, runs)
    wl = np.empty(l)
    beta = np.empty(nk)
    v = np.empty(rows)
    gs = np.empty((n, rows))
    hm = np.empty((n, n))
    lam = np.empty(rows)
    lam2 = np.empty(rows)
    wrz = np.empty(rows)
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
    h_max = max(1.0, _abs_max(h))
    c_max = max(1.0, _abs_max(c))
    for it in range(max_iter):
        mat_t_vec(gt, z, rx)
        rx += c
        mat_vec(gt, x, rz)
        for i in range(rows):
            rz[i] += s[i] - h[i]
        # summed in order, as numba's np.sum of the products (the same numbers), without the arrays
        gap = 0.0
        for i in range(rows):
            gap += s[i] * z[i]
        pcost = 0.0
        for i in range(n):
            pcost += c[i] * x[i]
        dcost = 0.0
        for i in range(rows):
            dcost += h[i] * z[i]
        dcost = -dcost
        # residuals relative to the terms they are made of (infinity norms, as Clarabel)
        pres = _abs_max(rz) / max(h_max, _abs_max(s))
        gz_max = 0.0  # |G'z| = |rx - c|
        for i in range(n):
            gz_max = max(gz_max, abs(rx[i] - c[i]))
        dres = _abs_max(rx) / max(c_max, gz_max)
        rel = abs(pcost - dcost) / max(1e-300, min(abs(pcost), abs(dcost)))
        if pres <= tol_feas and dres <= tol_feas and (gap <= tol_abs or gap <= tol_rel * max(1e-300, min(abs(pcost), abs(dcost)))):
            return SOLVED, x, it, np.array([pres, dres, gap, rel])
        if not scale(s, z, l, gen, runs, wl, beta, v):
            return NUMERICAL, x, it, np.array([pres, dres, gap, rel])  # a point left its cone: rounding
        apply_w(z, l, gen, runs, wl, beta, v, False, lam)  # lambda = W z
        apply_w_inv_cols(gt, l, gen, runs, wl, beta, v, gs)  # (W^-1 G)'
        gram(gs, hm)
        for i in range(n):
            hm[i, i] += 1e-13 * (1.0 + hm[i, i])
        # the factorization, once for both directions
        if not cholesky(hm, chol):
            return NUMERICAL, x, it, np.array([pres, dres, gap, rel])  # normal equations not positive definite
        mu = gap / nu
        sigma = 0.0
        alpha = 0.0
        # the same in both directions: lam o lam and W^-1 rz
        jordan(lam, lam, l, gen, runs, lam2)
        apply_w(rz, l, gen, runs, wl, beta, v, True, wrz)
        for step in range(2):
            # r_s: -lam o lam (predictor); then - dsa o dza + sigma mu e (corrector)
            for i in range(rows):
                rs[i] = -lam2[i]
            if step == 1:
                jordan(dsa, dza, l, gen, runs, tmp)
                for i in range(rows):
                    rs[i] -= tmp[i]
                for i in range(l):
                    rs[i] += sigma * mu
                for g in range(gen.shape[0]):
                    rs[gen[g, 0]] += sigma * mu
                for q in range(runs.shape[0]):
                    for j in range(runs[q, 1]):
                        rs[runs[q, 0] + 3 * j] += sigma * mu
            jordan_solve(lam, rs, l, gen, runs, u)  # u = lam \ r_s
            # G'W^-2 G dx = -rx - G'W^-1 (W^-1 rz + u)
            for i in range(rows):
                tmp[i] = wrz[i] + u[i]
            mat_t_vec(gs, tmp, vn)
            for i in range(n):
                rn[i] = -rx[i] - vn[i]
            chol_solve(chol, rn, dx)
            # dz~ = W dz = W^-1 G dx + W^-1 rz + u; ds~ = u - dz~
            mat_vec(gs, dx, dzt)
            for i in range(rows):
                dzt[i] += tmp[i]
            # iterative refinement against the dual equation G' dz = -rx (G' dz = (W^-1 G)' dz~):
            # H formed from rows scaled by up to 1/mu loses what the step needs near the end
            for _ in range(2):
                mat_t_vec(gs, dzt, vn)
                for i in range(n):
                    rn[i] = -rx[i] - vn[i]
                chol_solve(chol, rn, dd)
                for i in range(n):
                    dx[i] += dd[i]
                mat_vec(gs, dd, tmp2)
                for i in range(rows):
                    dzt[i] += tmp2[i]
            for i in range(rows):
                dst[i] = u[i] - dzt[i]
            a = min(max_step(lam, dst, l, gen, runs, tmp2), max_step(lam, dzt, l, gen, runs, tmp2))
            if step == 0:
                alpha = min(1.0, a)
                sigma = (1.0 - alpha) ** 3
                dza[:] = dzt
                dsa[:] = dst
            else:
                alpha = min(1.0, _STEP * a)
        # back from the scaled directions: dz = W^-1 dz~, ds = W ds~
        apply_w(dzt, l, gen, runs, wl, beta, v, True, tmp)
        apply_w(dst, l, gen, runs, wl, beta, v, False, tmp2)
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

"""Compiled kernels (numba) of the response map and the posterior's nodal sources: the
separable table product's sparse spreading (`csr_dense`, summing in scipy's order), the
adjoint systems' triangular solves on SuperLU's factors with all right-hand sides at once
(`tri_solve`), and the posterior-mean source of a population (`mean_bumps`). Cached on disk
like `models/kernels.py`, whose cache placement they share.
"""

from __future__ import annotations

import numpy as np

from .kernels import _jit, exp_into


@_jit
def mean_bumps(centres, beta, points, weights, width):
    """`mean over p of sum over k of beta[p, k] g(c_pk) / integral g(c_pk)` `(n,)`: the mean
    nodal source of particles with centres `(N, K, 2)` and simplex weights `beta (N, K)`
    (`ResponseMap.sources(...).mean(0)` in one pass, without the `(N, K, n)` bumps)."""
    N, K = beta.shape
    n = points.shape[0]
    out = np.zeros(n)
    g, x = np.empty(n), np.empty(n)
    e = -0.5 / (width * width)
    for p in range(N):
        for k in range(K):
            if beta[p, k] == 0.0:
                continue
            cx, cy = centres[p, k, 0], centres[p, k, 1]
            for i in range(n):
                dx = points[i, 0] - cx
                dy = points[i, 1] - cy
                x[i] = (dx * dx + dy * dy) * e
            exp_into(x, g)
            # the bump's mass in four partial sums (independent chains: the loop runs
            # several times faster than one running sum, whose every addition waits for
            # the last)
            z0, z1, z2, z3 = 0.0, 0.0, 0.0, 0.0
            for i in range(0, n - 3, 4):
                z0 += g[i] * weights[i]
                z1 += g[i + 1] * weights[i + 1]
                z2 += g[i + 2] * weights[i + 2]
                z3 += g[i + 3] * weights[i + 3]
            for i in range(n - n % 4, n):
                z0 += g[i] * weights[i]
            z = (z0 + z1) + (z2 + z3)
            c = beta[p, k] / max(z, 1e-300)
            for i in range(n):
                out[i] += c * g[i]
    return out / N


@_jit
def csr_dense(indptr, indices, data, Y):
    """`S @ Y (R, c)` for a sparse `S (R, n)` in CSR (`indptr`, `indices`, `data`) and a
    dense C-contiguous `Y (n, c)`, in `Y`'s dtype: each output row sums its nonzeros' rows of
    `Y` in the CSR order, as scipy's `csr_matvecs` does, so the two agree bit for bit; the
    inner loop runs along a row of `Y` and vectorises (scipy's does not for float32)."""
    R, c = indptr.shape[0] - 1, Y.shape[1]
    out = np.empty((R, c), Y.dtype)
    for r in range(R):
        o = out[r]
        for k in range(c):
            o[k] = 0.0
        for p in range(indptr[r], indptr[r + 1]):
            v = data[p]
            y = Y[indices[p]]
            for k in range(c):
                o[k] += v * y[k]
    return out


@_jit
def tri_solve(indptr, indices, data, B, lower):
    """Solve `T X = B` in place for a sparse triangular `T (n, n)` in CSR (`indptr`,
    `indices`, `data`) and `B (n, k)` C-contiguous float64: rows forward (`lower`) or backward,
    each row's off-diagonal entries referring to rows already solved. The inner loop runs along
    a row of `B`, so the `k` right-hand sides are solved together in contiguous memory
    (SuperLU's multi-right-hand-side solve visits them one at a time)."""
    n, k = B.shape
    for ii in range(n):
        i = ii if lower else n - 1 - ii
        diag = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            if j == i:
                diag = data[p]
            else:
                v = data[p]
                for q in range(k):
                    B[i, q] -= v * B[j, q]
        inv = 1.0 / diag
        for q in range(k):
            B[i, q] *= inv

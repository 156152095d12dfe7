"""The compiled kernel of `joint.joint_information` (numba; its on-disk cache as
`models/kernels.py` places it).

One pass per candidate node, noise draw and component: the log densities of the component's
noisy reading under every component, their log-sum-exp over all components and over those of
the same source draw, without the `(candidates, J, K, K)` temporaries of the numpy reference.
The term `sigma^2 |eps|^2`, the same for every component a reading is scored under, cancels
between the two sums and is left out. The exponentials are `models.kernels.exp_into`'s
(within 1 ulp of numpy's, vectorised). `tests/test_joint.py` checks the kernel against the
reference.
"""

from __future__ import annotations

import numpy as np

from ..models.kernels import _jit, exp_into


@_jit
def joint_information_compiled(Ut, picked, eps, sigma, T):
    """`(n,)` joint information of the readings at `picked` plus each node (nats, clipped at
    0), from the transposed field draws `Ut (n, K)` (C-contiguous), node indices `picked
    (q,)`, noise draws `eps (K, J, q_max)` with `q_max > q`, sensor noise `sigma` and `T` field
    draws per source draw."""
    n, K = Ut.shape
    J = eps.shape[1]
    q = picked.shape[0]
    D = np.zeros((K, K))
    E = np.zeros((J, K, K))
    for r in range(K):
        for s in range(K):
            d2 = 0.0
            for a in range(q):
                dd = Ut[picked[a], r] - Ut[picked[a], s]
                d2 += dd * dd
            D[r, s] = d2
            for j in range(J):
                e = 0.0
                for a in range(q):
                    e += eps[r, j, a] * (Ut[picked[a], r] - Ut[picked[a], s])
                E[j, r, s] = e
    inv = 1.0 / (2.0 * sigma * sigma)
    two_sigma = 2.0 * sigma
    logK, logT = np.log(K), np.log(T)
    out = np.empty(n)
    a, b = np.empty(K), np.empty(K)
    for c in range(n):
        u = Ut[c]
        acc = 0.0
        for j in range(J):
            for r in range(K):
                ur = u[r]
                ec = eps[r, j, q]
                mx = -np.inf
                for s in range(K):
                    dc = ur - u[s]
                    v = -(D[r, s] + dc * dc + two_sigma * (E[j, r, s] + ec * dc)) * inv
                    a[s] = v
                    mx = max(mx, v)
                for s in range(K):
                    a[s] -= mx
                exp_into(a, b)
                tot = 0.0
                for s in range(K):
                    tot += b[s]
                own = 0.0
                g0 = (r // T) * T
                for s in range(g0, g0 + T):  # the components of r's source draw
                    own += b[s]
                acc += (np.log(own) - logT) - (np.log(tot) - logK)
        out[c] = max(acc / (J * K), 0.0)
    return out

"""Joint mutual information of a batch of readings (BatchBALD, Kirsch, van Amersfoort & Gal 2019).

For sites `A = (a_1..a_q)` the readings `y_A = u(A) + eps`, `eps ~ N(0, sigma^2 I_q)`, have the
predictive `(1/ST) sum_{s,t} N(u_st(A), sigma^2 I)` and, given source draw s, the mixture over
its `T` field draws. The batch's information is

    I(y_A; f | D) = H[y_A | D] - E_s H[y_A | f_s]
                  = E_{r, eps} [ log (1/T) sum_{t in g(r)} N(y; u_t(A)) - log (1/ST) sum_k N(y; u_k(A)) ],

`y = u_r(A) + sigma eps` with `r` uniform over the `ST` components and `g(r)` the field draws
of r's source draw. Monte Carlo over `n_noise` noise draws per component; the same draws for
every candidate (common random numbers), so the greedy comparison of candidates is smooth.
With exact draws (`T = 1`) the second term is `q` times the noise entropy.

Cost of `joint_information` for one greedy step: `O(n K^2 (q + J))` with `K = ST` components,
`J` noise draws and `n` candidates, in chunks of candidates (memory `O(chunk J K^2)`).
Identities (tested): a site taken twice equals one reading at noise `sigma / sqrt 2`; sites
whose readings are independent under the draws add.
"""

from __future__ import annotations

import numpy as np

_CHUNK = 1 << 21  # floats per (candidates, J, K, K) block


def noise_draws(K: int, q_max: int, n_noise: int, rng: np.random.Generator) -> np.ndarray:
    """Standard normals `(K, J, q_max)` shared by every candidate of one batch decision."""
    return rng.standard_normal((K, int(n_noise), int(q_max)))


#: implementations of `joint_information`: the compiled kernel (`joint_kernels.py`, the
#: default) and the numpy reference it is tested against
KERNELS = ("numba", "numpy")


def joint_information(
    field: np.ndarray, sigma: float, picked, eps: np.ndarray, kernels: str = "numba"
) -> np.ndarray:
    """`(n,)`: `I(y_{picked + [c]}; f | D)` for every node c (nats).

    `field (S, T, n)` posterior field draws, `picked` node indices already in the batch,
    `eps (S*T, J, q_max)` from `noise_draws` with `q_max > len(picked)`; `kernels` one of
    `KERNELS`."""
    S, T, n = field.shape
    K, q = S * T, len(picked)
    if eps.shape[0] != K or eps.shape[2] <= q:
        raise ValueError(f"noise draws {eps.shape} do not cover {K} components and {q + 1} sites")
    if kernels == "numba":
        from .joint_kernels import joint_information_compiled

        Ut = np.ascontiguousarray(np.asarray(field, dtype=np.float64).reshape(K, n).T)
        return joint_information_compiled(
            Ut,
            np.asarray(list(picked), dtype=np.int64),
            np.ascontiguousarray(eps, dtype=np.float64),
            float(sigma),
            int(T),
        )
    if kernels != "numpy":
        raise ValueError(f"kernels must be one of {', '.join(KERNELS)}, got {kernels!r}")
    U = field.reshape(K, n)
    J = eps.shape[1]
    UA = U[:, list(picked)]  # (K, q)
    diff = UA[:, None, :] - UA[None, :, :]  # (K, K, q): u_r - u_s
    D = np.sum(diff**2, -1)  # (K, K)
    E = np.einsum("rjq,rsq->jrs", eps[:, :, :q], diff)  # (J, K, K)
    e2 = np.sum(eps[:, :, : q + 1] ** 2, -1).T  # (J, K)
    same = (np.arange(K)[:, None] // T) == (np.arange(K)[None, :] // T)  # same source draw
    s2 = sigma**2
    eps_c = eps[:, :, q].T  # (J, K): the candidate's noise, per component r
    out = np.empty(n)
    step = max(1, _CHUNK // (J * K * K))
    for c0 in range(0, n, step):
        c = np.arange(c0, min(n, c0 + step))
        dc = U[:, c].T[:, :, None] - U[:, c].T[:, None, :]  # (C, K, K)
        # log N(y_rj; u_s) up to the shared normaliser: -(|y - u_s|^2) / (2 sigma^2)
        a = -(
            (D[None, None] + dc[:, None] ** 2)
            + 2 * sigma * (E[None] + eps_c[None, :, :, None] * dc[:, None])
            + s2 * e2[None, :, :, None]
        ) / (2 * s2)  # (C, J, K, K)
        mx = a.max(-1, keepdims=True)
        ex = np.exp(a - mx)
        total = np.log(ex.mean(-1))
        own = np.log(np.where(same[None, None], ex, 0.0).sum(-1) / T)
        out[c] = np.mean(own - total, axis=(1, 2))
    return np.maximum(out, 0.0)

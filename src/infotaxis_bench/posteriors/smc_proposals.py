"""The `smc` sampler's Metropolis-Hastings proposals: per-source centre moves (random walk,
population kernel density, prior) and flow moves (circle angle or hallway outlet set), with
the mixture densities their Hastings ratios use; helpers for birth/death moves."""

from __future__ import annotations

import numpy as np


def _builtin_region(region) -> bool:
    """Whether `region` tests membership by the built-in raster (compiled in the kernels)."""
    from ..models.prior import AdmissibleRegion

    return (
        type(region).contains is AdmissibleRegion.contains
        and type(region).sample is AdmissibleRegion.sample
    )


def _c2(c) -> np.ndarray:
    """Centres as a C-contiguous float64 `(P, 2)` array (the compiled kernels' layout)."""
    return np.ascontiguousarray(np.asarray(c, dtype=float).reshape(-1, 2))


#: proposal mixture weights: random walk, population kernel density, prior
P_WALK, P_KDE = 0.6, 0.3
_KDE_POINTS = 64
#: a birth's centre: the kernel density on all particles' centres, else uniform on A
P_JUMP_KDE = 0.8


def _insert(x, v, pos) -> np.ndarray:
    """`x (P, n, ...)` with `v (P, 1, ...)` inserted at index `pos (P,)` of axis 1."""
    P, n = x.shape[:2]
    out = np.empty((P, n + 1) + x.shape[2:], dtype=np.result_type(x, v))
    slot = np.arange(n + 1)[None, :]
    new = slot == pos[:, None]
    out[new] = v[:, 0]
    out[~new] = x.reshape((P * n,) + x.shape[2:])
    return out


def _remove(x, pos) -> np.ndarray:
    """`x (P, n, ...)` without index `pos (P,)` of axis 1."""
    P, n = x.shape[:2]
    keep = np.arange(n)[None, :] != pos[:, None]
    return x[keep].reshape((P, n - 1) + x.shape[2:])


def _lse3(a, b, c) -> np.ndarray:
    mx = np.maximum(np.maximum(a, b), c)
    return mx + np.log(np.exp(a - mx) + np.exp(b - mx) + np.exp(c - mx))


class _CentreProposal:
    """Mixture proposal for one centre: `P_WALK` a Gaussian random walk of scale `step`,
    `P_KDE` a draw from a Gaussian kernel density (bandwidth `step`) on a subsample of all
    particles' centres, the rest uniform on A. `propose` returns the proposal and the
    Hastings term `log q(c | c') - log q(c' | c)`."""

    def __init__(self, centres, step, region, rng, kernels=None, points=_KDE_POINTS):
        pts = centres.reshape(-1, 2)
        if len(pts) > points:
            pts = pts[rng.choice(len(pts), points, replace=False)]
        self.pts, self.h, self.region = _c2(pts), float(step), region
        self.log_u = -np.log(region.area)
        self.kernels = kernels

    def _sample_region(self, shape, rng):
        r = self.region
        if self.kernels is None or not _builtin_region(r):
            return r.sample(shape, rng)
        return self.kernels.region_sample(r, shape, rng)

    def log_kde(self, c):
        """Log kernel density `(P,)` at `c (P, 2)` (-inf where every kernel underflows: the
        mixture's other terms carry those points)."""
        if self.kernels is not None:
            return self.kernels.log_kde(_c2(c), self.pts, self.h)
        p = self.pts
        d2 = (c * c).sum(1)[:, None] + (p * p).sum(1)[None] - 2.0 * (c @ p.T)
        with np.errstate(divide="ignore"):
            s = np.log(np.exp(np.maximum(d2, 0.0) * (-0.5 / self.h**2)).sum(1))
        return s - np.log(len(p) * 2 * np.pi * self.h**2)

    def _log_q(self, kde, walk):
        """log of the mixture density at a point of kernel density `kde`; `walk` the random
        walk's term, the same both ways."""
        return _lse3(
            np.log(P_WALK) + walk, np.log(P_KDE) + kde, np.log(1 - P_WALK - P_KDE) + self.log_u
        )

    def propose(self, c, kde_c, step, rng):
        """Proposals for centres `c (N, 2)` whose kernel densities are `kde_c (N,)`; returns
        the proposals, the Hastings terms and the proposals' kernel densities."""
        N = len(c)
        u = rng.random(N)
        new = c + step * rng.standard_normal((N, 2))
        self.walk = u < P_WALK
        kde = (u >= P_WALK) & (u < P_WALK + P_KDE)
        j = rng.integers(0, len(self.pts), int(kde.sum()))
        new[kde] = self.pts[j] + self.h * rng.standard_normal((len(j), 2))
        prior = u >= P_WALK + P_KDE
        if prior.any():
            new[prior] = self._sample_region((int(prior.sum()),), rng)
        walk = -0.5 * np.sum((new - c) ** 2, 1) / step**2 - np.log(2 * np.pi * step**2)
        kde_new = self.log_kde(new)
        return new, self._log_q(kde_c, walk) - self._log_q(kde_new, walk), kde_new


class _FlowProposal:
    """Mixture proposal for the flow. Continuous angle: random walk of scale `step`, wrapped
    Gaussian kernel density on the particles' angles (bandwidth `step`), uniform. Finite
    family (outlet sets): flip one outlet (symmetric), or a draw from the particles'
    empirical distribution smoothed by one count per set."""

    def __init__(self, flow, step, rm, rng, kernels=None):
        self.rm, self.step, self.kernels = rm, float(step), kernels
        if rm.continuous:
            pts = flow if len(flow) <= _KDE_POINTS else rng.choice(flow, _KDE_POINTS, False)
            self.pts = np.ascontiguousarray(pts, dtype=float)
        else:
            counts = np.bincount(flow.astype(np.int64), minlength=rm.n_flows) + 1.0
            self.pmf = counts / counts.sum()
            self.bits = int(np.log2(rm.n_flows + 1))

    @staticmethod
    def _wrap(d):
        return np.mod(d + np.pi, 2 * np.pi) - np.pi

    def log_kde(self, to):
        """The wrapped kernel density `(P,)` at angles `to (P,)`."""
        h = self.step
        if self.kernels is not None:
            return self.kernels.log_kde_wrapped(np.ascontiguousarray(to, dtype=float), self.pts, h)
        d = self._wrap(to[:, None] - self.pts[None]) / h
        with np.errstate(divide="ignore"):
            return np.log(np.exp(-0.5 * d * d).sum(1)) - np.log(
                len(self.pts) * np.sqrt(2 * np.pi) * h
            )

    def _log_q(self, to, walk, kde=None):
        kde = self.log_kde(to) if kde is None else kde
        return _lse3(
            np.log(P_WALK) + walk,
            np.log(P_KDE) + kde,
            np.log(1 - P_WALK - P_KDE) - np.log(2 * np.pi),
        )

    def propose(self, flow, rng, kde_flow=None):
        """Proposals and Hastings terms for flows `flow (N,)`. For a continuous flow,
        `kde_flow` (the kernel density at `flow`, if known) is used, and the proposals'
        kernel densities are kept in `self.kde_new`."""
        N, h = len(flow), self.step
        u = rng.random(N)
        if self.rm.continuous:
            new = flow + h * rng.standard_normal(N)
            self.walk = u < P_WALK
            kde = (u >= P_WALK) & (u < P_WALK + P_KDE)
            new[kde] = rng.choice(self.pts, int(kde.sum())) + h * rng.standard_normal(
                int(kde.sum())
            )
            prior = u >= P_WALK + P_KDE
            new[prior] = rng.uniform(0, 2 * np.pi, int(prior.sum()))
            new = np.mod(new, 2 * np.pi)
            dd = self._wrap(new - flow) / h
            walk = -0.5 * dd * dd - np.log(np.sqrt(2 * np.pi) * h)
            self.kde_new = self.log_kde(new)
            return new, self._log_q(flow, walk, kde_flow) - self._log_q(new, walk, self.kde_new)
        # outlet sets: index j is set code j + 1
        code = flow.astype(np.int64) + 1
        flip = self.walk = u < P_WALK
        new_code = np.where(flip, code ^ (1 << rng.integers(0, self.bits, N)), 0)
        emp = ~flip
        new_code[emp] = rng.choice(len(self.pmf), int(emp.sum()), p=self.pmf) + 1
        valid = new_code > 0
        new = np.where(valid, new_code - 1.0, np.nan)
        nb = (
            valid & (np.bitwise_count(code ^ new_code) == 1)
            if hasattr(np, "bitwise_count")
            else (valid & (np.array([bin(v).count("1") for v in (code ^ new_code)]) == 1))
        )
        j_new = np.where(valid, new_code - 1, 0)
        q_fwd = np.where(nb, P_WALK / self.bits, 0) + (1 - P_WALK) * self.pmf[j_new]
        q_bwd = np.where(nb, P_WALK / self.bits, 0) + (1 - P_WALK) * self.pmf[code - 1]
        return new, np.where(valid, np.log(q_bwd) - np.log(q_fwd), 0.0)

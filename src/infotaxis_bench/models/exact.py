"""Exact-physics reference: Gaussian source prior, linear forward map per flow, conjugate update.

Not a model from the paper but the anchor the learned surrogates are measured against
(see `docs/smc.md` for the exact posterior of the scenario's own prior). For a known flow `h` the discrete
forward map is linear, `u = A_h^{-1} M f` (`physics/advection_diffusion.py`, g = 0), so with

* a low-rank Gaussian prior on the nodal source, `f = mu0 + Phi a`, `a ~ N(0, I_r)`, and
* Gaussian sensor noise, `d = H u + eps`, `eps ~ N(0, sigma^2 I)`, `H` the P1 interpolation
  at the sensor points,

the posterior over the mode coefficients `a` is Gaussian in closed form for every flow
hypothesis, and an unknown flow from a finite family (`scenario.flow_hypotheses()`: a grid of
angles on the circle, the open-outlet sets in the hallway) makes it a mixture whose weights are
the hypotheses' evidences `p(d | h)` (uniform prior over hypotheses, log-sum-exp normalised).

Prior (documented choices):

* **Covariance shape**: squared exponential `k(x, y) = s^2 exp(-|x-y|^2 / (2 l^2))` with
  `l = sqrt(2) w` by default, `w = scenario.width`. That is not arbitrary: for a normalised
  Gaussian bump of width `w` whose centre is uniform, `Cov(f(x), f(y))` is exactly an SE kernel of
  length `sqrt(2) w` (away from the walls). Its KL modes are the leading eigenvectors of the
  mass-weighted operator `D K D`, `D = diag(sqrt(m))` (`m` the lumped node weights), so the
  discrete modes approximate the continuum eigenfunctions whatever the mesh (mesh-consistent),
  and are `m`-orthonormal. Distances are Euclidean (across hallway walls too: an approximation).
* **Mean and variance** match the scenario's source prior (unit-integral sums of 1..K bumps,
  amplitudes uniform): `mu0(x) = E_c[g_c(x)]`, the average normalised bump over admissible
  centres (mesh nodes at least one width from the boundary, mass-weighted); `s^2 = kappa *
  mean_x Var_c[g_c(x)]` with `kappa = E[sum_j alpha_j^2]`, `alpha_j = a_j / sum a` (a fixed-seed
  Monte Carlo over the scenario's count and amplitude prior). For a mixture of bumps with
  independent centres, `E[f] = mu0` and `Var f(x) = kappa Var_c[g_c(x)]` exactly.
* Truncation to `n_modes` KL modes drops fine-scale variance; `explained_variance` reports the
  fraction kept.

Caveat: the true source is a non-negative density and the Gaussian prior is an approximation
(draws and posterior means can go negative). This model is the reference for *information*
and *physics* (the predictive, BALD, the forward map are exact under its own prior); as a
source estimate for W2 use `ExactPosterior.source_estimate()`, the posterior mean clipped at 0
(`metrics.node_measure` clips as well).

Predictive: for hypothesis `h` the noise-free reading `u(x_i)` at node `i` is Gaussian with mean
`mu_h(i)` and variance `s2_h(i)`; a reading adds `sigma^2`. Given `(f, h)` the reading is
`N(u(x), sigma^2)` with `u(x)` deterministic, so `E H[u | x, f] = 0.5 log(2 pi e sigma^2)`
exactly: BALD (Houlsby et al. 2011, paper eq. 1) is the mixture entropy minus that constant.
(The latent here is `(f, h)` jointly; once the data pin the flow, which a handful of readings
do, that equals `I[f; u(x) | D]`.)

Shapes: `n` mesh nodes, `r` modes, `H` hypotheses, `k` observations.

Size: the Gaussian reference's model and its closed-form posterior are one derivation.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from dataclasses import field as _field
from functools import cached_property

import numpy as np
import scipy.linalg as sla
from scipy.special import logsumexp

from ..config import is_integer, is_number
from ..errors import UserInputError
from ..sensing import Observations
from .base import SURROGATES

#: weights below this fraction of the largest are dropped from the predictive (their total
#: mass is < H * 1e-12, far below any quadrature error)
MIN_WEIGHT = 1e-12
_KAPPA_DRAWS = 20_000


@dataclass(frozen=True)
class NodalPredictive:
    """Closed-form predictive at the mesh nodes: a Gaussian mixture per node.

    `weights (H',)` (sum to 1), `mean (H', n)` and `var (H', n)` of the noise-free field
    `u(x_i)` under each kept hypothesis, `sigma` the sensor noise (a reading is
    `N(mean, var + sigma^2)` under hypothesis h), `hypotheses (H',)` their indices in the model.
    """

    weights: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    sigma: float
    hypotheses: np.ndarray


@dataclass(frozen=True)
class ExactPosterior:
    """Mixture-of-Gaussians posterior over the mode coefficients `a`.

    `weights (H,)`; `means (H, r)`; `chol (H, r, r)` lower Cholesky factors of the posterior
    *precisions* `P_h = I + B_h B_h^T / sigma^2` (so `cov_h = P_h^{-1}`); `log_evidence (H,)`
    the log marginal likelihood of each hypothesis; `B (H, r, k)` the mode fields at the
    observation points.
    """

    model: ExactPhysicsModel = _field(repr=False)
    weights: np.ndarray
    means: np.ndarray = _field(repr=False)
    chol: np.ndarray = _field(repr=False)
    log_evidence: np.ndarray
    sigma: float
    n_obs: int
    B: np.ndarray = _field(repr=False)

    @property
    def covariances(self) -> np.ndarray:
        """Posterior covariances `(H, r, r)` in mode space."""
        r = self.means.shape[1]
        eye = np.eye(r)
        return np.stack([sla.cho_solve((L, True), eye) for L in self.chol])

    def kept(self, min_weight: float = MIN_WEIGHT) -> np.ndarray:
        """Indices of hypotheses whose weight is at least `min_weight` times the largest."""
        return np.flatnonzero(self.weights >= min_weight * self.weights.max())

    def mean_coefficients(self) -> np.ndarray:
        """Mixture mean of `a`, `(r,)`."""
        return self.weights @ self.means

    def mean_source(self) -> np.ndarray:
        """Posterior mean source `(n,)` (may be negative somewhere: Gaussian prior)."""
        return self.model.mu0 + self.model.modes @ self.mean_coefficients()

    def source_estimate(self) -> np.ndarray:
        """Source estimate for W2: the posterior mean clipped at 0, `(n,)`."""
        return np.clip(self.mean_source(), 0.0, None)

    def map_hypothesis(self) -> int:
        return int(np.argmax(self.weights))

    def map_flow(self):
        """The most probable flow hypothesis (a scenario `Flow`)."""
        return self.model.hypotheses[self.map_hypothesis()]

    def predictive(self, min_weight: float = MIN_WEIGHT) -> NodalPredictive:
        """Per-hypothesis Gaussian predictive of `u` at every node (negligible weights dropped)."""
        keep = self.kept(min_weight)
        every = len(keep) == len(self.weights)
        G = self.model.field_modes if every else self.model.field_modes[keep]  # (H', n, r)
        mean = self.model.field_mean[keep] + (G @ self.means[keep][..., None])[..., 0]
        k, r = self.n_obs, self.means.shape[1]
        if k == 0:
            var = self.model.field_prior_var[keep].copy()
        elif k < r:
            # Woodbury: g^T P^{-1} g = |g|^2 - |Lk^{-1} B^T g|^2, Lk = chol(sigma^2 I + B^T B):
            # cost k r n per hypothesis instead of r^2 n (few readings: the usual case)
            B = self.B[keep]  # (H', r, k)
            S = self.sigma**2 * np.eye(k) + np.swapaxes(B, 1, 2) @ B
            Linv_t = np.swapaxes(np.linalg.inv(np.linalg.cholesky(S)), 1, 2)
            Z = (G @ B) @ Linv_t  # (H', n, k), rows (Lk^{-1} B^T g_i)^T
            var = self.model.field_prior_var[keep] - np.einsum("hnk,hnk->hn", Z, Z)
        else:
            var = np.empty_like(mean)
            for j, h in enumerate(keep):
                # g^T P^{-1} g = |L^{-1} g|^2
                Z = sla.solve_triangular(self.chol[h], G[j].T, lower=True, check_finite=False)
                var[j] = np.einsum("rn,rn->n", Z, Z)
        w = self.weights[keep] / self.weights[keep].sum()
        return NodalPredictive(w, mean, np.clip(var, 0.0, None), self.sigma, keep)

    def sample_coefficients(
        self, n: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """`n` joint draws: hypotheses `(n,)` by weight, coefficients `a (n, r)` from theirs."""
        h = rng.choice(len(self.weights), size=n, p=self.weights)
        z = rng.standard_normal((n, self.means.shape[1]))
        a = np.empty_like(z)
        for hh in np.unique(h):
            sel = h == hh
            # a = m + L^{-T} z has covariance L^{-T} L^{-1} = P^{-1}
            a[sel] = (
                self.means[hh]
                + sla.solve_triangular(
                    self.chol[hh], z[sel].T, lower=True, trans="T", check_finite=False
                ).T
            )
        return h, a


class ExactPhysicsModel:
    """Exact-physics reference surrogate for a scenario (no training).

    Parameters: `n_modes` KL modes of the prior; `length_scale` (default `sqrt(2) *
    scenario.width`) and `prior_std` (default matched to the source prior) of the SE
    covariance; `n_angles` flow hypotheses for scenarios whose `flow_hypotheses` takes it (the
    circle; others ignore it). Hypothesis solves are done once per instance, on first use.
    """

    name = "exact"
    has_forward_model = True
    learned = False

    def __init__(
        self,
        scenario,
        n_modes: int = 64,
        length_scale: float | None = None,
        prior_std: float | None = None,
        n_angles: int = 36,
    ) -> None:
        self.scenario = scenario
        self.domain = scenario.domain
        self.mesh_hash = scenario.domain.hash
        n = self.domain.n
        if not (is_integer(n_modes) and 1 <= n_modes <= n):
            raise UserInputError(
                f"n_modes must be an integer in 1..{n} (the number of mesh nodes), got {n_modes!r}"
            )
        if length_scale is not None and not (is_number(length_scale) and length_scale > 0):
            raise UserInputError(f"length_scale must be positive, got {length_scale}")
        if prior_std is not None and not (is_number(prior_std) and prior_std > 0):
            raise UserInputError(f"prior_std must be positive, got {prior_std}")
        if not (is_integer(n_angles) and n_angles >= 1):
            raise UserInputError(f"n_angles must be a positive integer, got {n_angles!r}")
        self.n_modes = int(n_modes)
        ls = np.sqrt(2.0) * scenario.width if length_scale is None else length_scale
        self.length_scale = float(ls)
        self.n_angles = int(n_angles)
        self._prior_std = prior_std

    # ---- prior --------------------------------------------------------------------------------
    @cached_property
    def _bump_stats(self) -> tuple[np.ndarray, float]:
        """Mean `mu0 (n,)` and mean pointwise variance of one normalised bump, centre uniform."""
        dom, w = self.domain, self.scenario.width
        centres = np.flatnonzero(dom.distance_to_boundary(dom.points) >= w)
        if len(centres) == 0:  # tiny meshes: fall back to interior nodes
            centres = np.flatnonzero(~dom.boundary)
        d2 = np.sum((dom.points[:, None, :] - dom.points[None, centres, :]) ** 2, axis=-1)
        g = np.exp(-d2 / (2 * w**2))
        g /= dom.weights @ g  # each column a unit-integral bump
        pc = dom.weights[centres] / dom.weights[centres].sum()
        mu0 = g @ pc
        var = (g**2) @ pc - mu0**2
        return mu0, float(dom.weights @ var / dom.weights.sum())

    @cached_property
    def kappa(self) -> float:
        """`E[sum_j alpha_j^2]` over the scenario's source count and amplitude prior."""
        rng = np.random.default_rng(0)  # fixed: a property of the prior, not of a run
        K = self.scenario.max_sources
        k = rng.integers(1, K + 1, size=_KAPPA_DRAWS)
        a = rng.uniform(*self.scenario.amplitude_range, size=(_KAPPA_DRAWS, K))
        a = np.where(np.arange(K)[None] < k[:, None], a, 0.0)
        return float(np.mean(np.sum(a**2, 1) / np.sum(a, 1) ** 2))

    @property
    def prior_std(self) -> float:
        if self._prior_std is not None:
            return float(self._prior_std)
        return float(np.sqrt(self.kappa * self._bump_stats[1]))

    @cached_property
    def mu0(self) -> np.ndarray:
        """Prior mean source `(n,)` (unit integral)."""
        return self._bump_stats[0]

    @cached_property
    def _kl(self) -> tuple[np.ndarray, np.ndarray]:
        x, m = self.domain.points, self.domain.weights
        d2 = np.sum((x[:, None, :] - x[None, :, :]) ** 2, axis=-1)
        sq = np.sqrt(m)
        Kw = self.prior_std**2 * np.exp(-d2 / (2 * self.length_scale**2)) * sq[:, None] * sq[None]
        n, r = len(m), self.n_modes
        lam, W = sla.eigh(Kw, subset_by_index=(n - r, n - 1))
        lam, W = np.clip(lam[::-1], 0.0, None), W[:, ::-1]
        return lam, W / sq[:, None]  # eigenfunctions, m-orthonormal

    @property
    def eigenvalues(self) -> np.ndarray:
        return self._kl[0]

    @cached_property
    def modes(self) -> np.ndarray:
        """`Phi (n, r)`: source = `mu0 + Phi a`, `a ~ N(0, I)`; columns `sqrt(lambda_k) v_k`."""
        lam, V = self._kl
        return V * np.sqrt(lam)[None]

    @property
    def explained_variance(self) -> float:
        """Fraction of the prior's total (mass-weighted) variance kept by the modes."""
        return float(self.eigenvalues.sum() / (self.prior_std**2 * self.domain.weights.sum()))

    # ---- hypotheses and forward map -----------------------------------------------------------
    @cached_property
    def hypotheses(self) -> list:
        fh = self.scenario.flow_hypotheses
        if "n_angles" in inspect.signature(fh).parameters:
            return list(fh(self.n_angles))
        return list(fh())

    @cached_property
    def _forward(self) -> tuple[np.ndarray, np.ndarray]:
        rhs = np.vstack([self.mu0[None], self.modes.T])  # (1 + r, n)
        sols = np.stack([self.scenario.solve(rhs, flow) for flow in self.hypotheses])
        return sols[:, 0], np.ascontiguousarray(np.swapaxes(sols[:, 1:], 1, 2))

    @property
    def field_mean(self) -> np.ndarray:
        """`u0 (H, n)`: the field of the prior mean source under each hypothesis."""
        return self._forward[0]

    @property
    def field_modes(self) -> np.ndarray:
        """`G (H, n, r)`: the field of each mode under each hypothesis (u = u0_h + G_h a)."""
        return self._forward[1]

    @cached_property
    def field_prior_var(self) -> np.ndarray:
        """`(H, n)` prior variance of the field at each node under each hypothesis."""
        return np.einsum("hnr,hnr->hn", self.field_modes, self.field_modes)

    def source(self, a: np.ndarray) -> np.ndarray:
        """Nodal sources `(..., n)` of coefficients `a (..., r)`."""
        return self.mu0 + np.asarray(a) @ self.modes.T

    def field(self, a: np.ndarray, h: np.ndarray | int) -> np.ndarray:
        """Exact fields `(..., n)` of coefficients `a (..., r)` under hypotheses `h (...)`."""
        h, a = np.asarray(h), np.asarray(a, dtype=float)
        if h.ndim == 1 and a.ndim == 2:  # a batch: one matrix product per distinct hypothesis
            out = self.field_mean[h].copy()
            for hh in np.unique(h):
                sel = h == hh
                out[sel] += a[sel] @ self.field_modes[hh].T
            return out
        return self.field_mean[h] + (self.field_modes[h] @ a[..., None])[..., 0]

    # ---- conditioning -------------------------------------------------------------------------
    def posterior(self, obs: Observations) -> ExactPosterior:
        """Closed-form posterior given observations (any number, including none)."""
        if not isinstance(obs, Observations):
            raise UserInputError(f"expected an Observations instance, got {type(obs).__name__}")
        s2 = float(obs.sigma) ** 2
        H, r, k = len(self.hypotheses), self.n_modes, len(obs)
        if k:
            B = self.domain.interpolate(np.swapaxes(self.field_modes, 1, 2), obs.x)  # (H, r, k)
            res = obs.d[None] - self.domain.interpolate(self.field_mean, obs.x)  # (H, k)
        else:
            B, res = np.zeros((H, r, 0)), np.zeros((H, 0))
        P = np.eye(r)[None] + np.einsum("hrk,hsk->hrs", B, B) / s2
        L = np.linalg.cholesky(P)
        Bt_r = np.einsum("hrk,hk->hr", B, res) / s2
        means = np.stack([sla.cho_solve((L[h], True), Bt_r[h]) for h in range(H)])
        logdet = 2 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(1)
        quad = np.einsum("hk,hk->h", res, res) / s2 - np.einsum("hr,hr->h", Bt_r, means)
        log_ev = -0.5 * (k * np.log(2 * np.pi * s2) + logdet + quad)
        w = np.exp(log_ev - logsumexp(log_ev))
        return ExactPosterior(self, w / w.sum(), means, L, log_ev, float(obs.sigma), k, B)


@SURROGATES.register("exact")
def _load_exact(scenario, **kw) -> ExactPhysicsModel:
    return ExactPhysicsModel(scenario, **kw)

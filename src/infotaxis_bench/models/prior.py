"""The scenarios' source and flow prior in numpy: what `exact@smc` samples and scores.

The specification is the Pyro program `models.generative.GenerativeModel.prior_particles`,
and this module computes the same law without torch or pyro, so the exact path imports
neither:

    flow  ~ U[0, 2 pi)  (circle: the angle)  | U{0..F-1}  (hallway: an outlet-set index)
    c_k   ~ U(A), A = {c in Omega : dist(c, dOmega) >= w}      (N, n, 2)
    a_k   ~ U[a_lo, a_hi]                                       (N, n)

`ScenarioPrior.sample_prior(n, N, rng)` returns the very draws the Pyro program makes when
`GenerativeModel.draw` seeds torch from the same generator: `TorchStream` replays torch's CPU
generator (its Mersenne Twister seeded by `manual_seed`, `torch.rand`'s 53-bit doubles,
`randint`'s 64-bit words and the exponential race `torch.multinomial` runs for one draw of a
categorical), so the SMC's populations, and every figure made with them, are unchanged.
`log_prob` is the program's log-density with the count fixed. `tests/test_lean_prior.py`
compares both with the Pyro program on the same seeds and the same values.

`AdmissibleRegion` (the set A and its fast membership test) lives here too, for the same
reason; `models.generative` re-exports it.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from ..errors import UserInputError

_MASK32 = 0xFFFFFFFF
_MASK53 = np.uint64((1 << 53) - 1)


class AdmissibleRegion:
    """The set A of admissible source centres of a scenario, with a fast membership test.

    The scenario's rule is: inside Omega and at least one width `w` from the walls
    (`exact`). `contains` applies it to the bilinear interpolant of the signed distance to the
    boundary on a raster of step `w / 8`, computed once: a few hundred times faster, and it
    differs from the exact rule only within the interpolation error of a distance function
    near its level set `w` (of order step^2 / (8 w) = w / 512 at corners, far less along
    straight or gently curved walls), which `tests/test_smc.py` bounds.
    """

    def __init__(self, domain, width: float, raster: float | None = None) -> None:
        self.domain = domain
        self.width = float(width)
        self.step = self.width / 8 if raster is None else float(raster)
        self.lo = domain.points.min(0)
        self.hi = domain.points.max(0)

    def exact(self, c: np.ndarray) -> np.ndarray:
        c = np.asarray(c, dtype=float).reshape(-1, 2)
        ok = self.domain.contains(c)
        if ok.any():
            ok[ok] = self.domain.distance_to_boundary(c[ok]) >= self.width
        return ok

    @cached_property
    def _raster(self) -> np.ndarray:
        nx, ny = (np.ceil((self.hi - self.lo) / self.step).astype(int) + 1).tolist()
        gx = self.lo[0] + self.step * np.arange(nx)
        gy = self.lo[1] + self.step * np.arange(ny)
        pts = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
        inside = self.domain.contains(pts)
        sd = self.domain.distance_to_boundary(pts)
        return np.where(inside, sd, -sd).reshape(nx, ny)

    def contains(self, c: np.ndarray) -> np.ndarray:
        """Bool `(P,)`: centres `c (P, 2)` in A."""
        c = np.asarray(c, dtype=float).reshape(-1, 2)
        R = self._raster
        out = np.zeros(len(c), dtype=bool)
        inbox = np.all((c >= self.lo) & (c <= self.hi), axis=1)
        u = (c[inbox] - self.lo) / self.step
        i0 = np.minimum(np.floor(u).astype(int), np.array(R.shape) - 2)
        t = u - i0
        i, j = i0[:, 0], i0[:, 1]
        v = (
            R[i, j] * (1 - t[:, 0]) * (1 - t[:, 1])
            + R[i + 1, j] * t[:, 0] * (1 - t[:, 1])
            + R[i, j + 1] * (1 - t[:, 0]) * t[:, 1]
            + R[i + 1, j + 1] * t[:, 0] * t[:, 1]
        ) - self.width
        out[np.flatnonzero(inbox)] = v >= 0
        return out

    @cached_property
    def area(self) -> float:
        """Area of A (Monte Carlo over the bounding box, fixed seed, 1e6 points)."""
        rng = np.random.default_rng(0)
        box = float(np.prod(self.hi - self.lo))
        pts = self.lo + (self.hi - self.lo) * rng.random((1_000_000, 2))
        return box * float(self.contains(pts).mean())

    def sample(self, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        """Uniform draws `(*shape, 2)` from A by rejection from the bounding box."""
        total = int(np.prod(shape))
        out = np.empty((0, 2))
        for _ in range(1000):
            cand = self.lo + (self.hi - self.lo) * rng.random((2 * total + 16, 2))
            out = np.vstack([out, cand[self.contains(cand)]])
            if len(out) >= total:
                return out[:total].reshape(*shape, 2)
        raise UserInputError(f"no admissible source centres (width {self.width} too large)")


class TorchStream:
    """torch's CPU generator after `torch.manual_seed(seed)`, replayed in numpy.

    torch seeds a 32-bit Mersenne Twister with the seed's low 32 bits (the reference
    `init_genrand`); a 64-bit word is two outputs, the first the high half. `torch.rand`
    (float64) keeps a word's low 53 bits times 2^-53, and `torch.randint(0, 2**62, ())` takes
    a word modulo 2^62. numpy's `MT19937` holds the same state, set here through its public
    `state`.
    """

    def __init__(self, seed: int) -> None:
        key = np.empty(624, dtype=np.uint64)
        key[0] = int(seed) & _MASK32
        for i in range(1, 624):  # init_genrand
            prev = int(key[i - 1])
            key[i] = (1812433253 * (prev ^ (prev >> 30)) + i) & _MASK32
        self._bits = np.random.MT19937()
        self._bits.state = {"bit_generator": "MT19937", "state": {"key": key, "pos": 624}}

    def words(self, k: int) -> np.ndarray:
        """The next `k` 64-bit words, uint64 `(k,)`."""
        raw = self._bits.random_raw(2 * k).astype(np.uint64)
        return (raw[0::2] << np.uint64(32)) | raw[1::2]

    def rand(self, shape: tuple[int, ...]) -> np.ndarray:
        """`torch.rand(shape, dtype=torch.float64)`: doubles in [0, 1)."""
        k = int(np.prod(shape))
        return ((self.words(k) & _MASK53).astype(np.float64) * 2.0**-53).reshape(shape)

    def seed62(self) -> int:
        """`torch.randint(0, 2**62, ())`."""
        return int(self.words(1)[0]) % 2**62

    def uniform_index(self, shape: tuple[int, ...], F: int) -> np.ndarray:
        """`Categorical(probs=ones(F) / F).sample()` of batch `shape`: torch draws one
        exponential per category (row-major, F per draw) and takes argmax(p / q); with equal
        p that is the category of the smallest uniform, except where two of them are within
        round-off of each other (a chance of order 1e-14 a draw)."""
        u = self.rand((*shape, F))
        return np.argmin(u, axis=-1)


class ScenarioPrior:
    """The prior of one scenario's sources and flow, in numpy (the module docstring).

    `region` the admissible set A, `min_sources` the least count, `continuous` whether the
    flow is the circle's angle, `n_flows` the number of outlet sets otherwise.
    """

    def __init__(self, scenario) -> None:
        self.scenario = scenario
        self.region = getattr(scenario, "admissible_region", None) or AdmissibleRegion(
            scenario.domain, scenario.width
        )
        self.min_sources = int(getattr(scenario, "min_sources", 1))
        if not 1 <= self.min_sources <= scenario.max_sources:
            raise UserInputError(
                f"min_sources must be in 1..max_sources = {scenario.max_sources}, "
                f"got {self.min_sources}"
            )
        self.continuous = scenario.flow_param == "theta"
        self.n_flows = None if self.continuous else len(scenario.flow_hypotheses())

    def flow_of(self, value: float):
        """The scenario `Flow` of a flow value."""
        if self.continuous:
            return self.scenario.flow(float(value))
        return self.scenario.flow_hypotheses()[int(value)]

    def sample_prior(self, n: int, N: int, rng: np.random.Generator):
        """`flow (N,)`, `centres (N, n, 2)`, `amplitudes (N, n)`: `N` particles with `n`
        sources, the draws of `GenerativeModel.sample_prior(n, N, rng)` (one integer of `rng`
        seeds the stream, as it seeds torch there)."""
        stream = TorchStream(int(rng.integers(0, 2**62)))
        if self.continuous:  # Uniform(0, 2 pi): low + rand * (high - low)
            flow = 0.0 + stream.rand((N,)) * (2 * np.pi - 0.0)
        else:
            flow = stream.uniform_index((N,), self.n_flows).astype(float)
        centres = self.region.sample((N, n), np.random.default_rng(stream.seed62()))
        lo, hi = (float(v) for v in self.scenario.amplitude_range)
        amplitudes = lo + stream.rand((N, n)) * (hi - lo)
        return flow, centres.reshape(N, n, 2), amplitudes

    def log_prob(self, flow, centres, amplitudes) -> np.ndarray:
        """Log-density `(N,)` of particles `flow (N,)`, `centres (N, n, 2)`, `amplitudes
        (N, n)` under the prior with the count fixed (-inf outside its support): the sum of
        the Pyro program's site log-probabilities."""
        flow = np.asarray(flow, dtype=float).reshape(-1)
        N = len(flow)
        centres = np.asarray(centres, dtype=float).reshape(N, -1, 2)
        amplitudes = np.asarray(amplitudes, dtype=float).reshape(N, -1)
        n = amplitudes.shape[1]
        if self.continuous:
            ok = (flow >= 0) & (flow < 2 * np.pi)
            lp_flow = -np.log(2 * np.pi)
        else:
            ok = (flow == np.round(flow)) & (flow >= 0) & (flow < self.n_flows)
            lp_flow = -np.log(self.n_flows)
        lo, hi = (float(v) for v in self.scenario.amplitude_range)
        ok &= self.in_support(centres, amplitudes)
        lp = lp_flow - n * (np.log(self.region.area) + np.log(hi - lo))
        return np.where(ok, lp, -np.inf)

    def in_support(self, centres: np.ndarray, amplitudes: np.ndarray) -> np.ndarray:
        """Bool `(N,)`: every centre admissible and every amplitude in range."""
        lo, hi = self.scenario.amplitude_range
        N = len(amplitudes)
        ok = self.region.contains(centres.reshape(-1, 2)).reshape(N, -1).all(1)
        return ok & np.all((amplitudes >= lo) & (amplitudes <= hi), axis=1)

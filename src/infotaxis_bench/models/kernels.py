"""Compiled kernels (numba) of the SMC engine's hot paths, one loop per particle.

Each kernel fuses what the reference path (`ResponseMap.responses`, `ResponseMap.mass`,
`SMCEngine._loglik` in numpy) does in several array passes with temporaries: the 4 x 4 cubic stencil of a centre and the
two-point flow stencil, the gather of the table rows, the bump mass, the simplex weights and
the Gaussian log-likelihood split into the assimilated and the new readings. The random numbers
are drawn by the caller in numpy, in the reference's order, so both paths consume the same
stream; the kernels accumulate in float64 (the reference's gather in float32), which is where
the two paths differ (`tests/test_smc_kernels.py` bounds it).

Compilation is cached on disk (`cache=True`), so it is paid once per machine and source
version, not per process or dask worker. numba's cache index is a pickle: whoever can write
the cache runs code in the next study, so only a cache private to the user is used. It is
numba's own beside this file (`models/__pycache__`, `acquisitions/__pycache__`) when those
folders are writable and no one else can write them (an editable install of one's own); else
it goes under the project's cache (`paths.cache_dir("numba")`, which follows
`INFOTAXIS_BENCH_CACHE`, created 0o700 and refused when another user could write it), since
numba's fallback, the user-wide cache, may be unwritable too; a `NUMBA_CACHE_DIR` the user set
wins, checked the same way. With no writable cache the kernels compile once per process. The kernels take fixed dtypes and layouts (float32
tables, C-contiguous float64 arrays), so each compiles once. The one-time cost is in
`reports/benchmarks.md`.

Shapes: `N` particles, `n` sources, `m` readings (`m0` of them assimilated), `F x L` table
rows (flows x lattice centres), `P` queries. The proposals' kernels (kernel densities, the
admissible region's raster) are in `models/proposal_kernels.py`, the compiled sweeps that
combine both in `models/sweeps.py`.
"""

from __future__ import annotations

import os
import tempfile

import numba
import numpy as np


def _in_tree_folders() -> list[str]:
    """numba's in-tree caches of the package's compiled modules (models/, acquisitions/)."""
    pkg = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return [os.path.join(pkg, sub, "__pycache__") for sub in ("models", "acquisitions")]


def _private_in_tree(here: str) -> bool:
    """Whether the in-tree cache `here` can be written and no one else can write it or its
    folder (else another user could plant an index there, which numba unpickles)."""
    from ..paths import unsafe_reason

    try:
        os.makedirs(here, mode=0o700, exist_ok=True)
        tempfile.TemporaryFile(dir=here).close()
        return unsafe_reason(here) is None and unsafe_reason(os.path.dirname(here)) is None
    except OSError:
        return False


def _place_cache(here: str | list[str] | None = None) -> str:
    """Where the compiled kernels are cached (see the module docstring): numba's in-tree
    `__pycache__` folders (`here`) when writable and private to this user, else a private
    folder under the project's cache, set as numba's `CACHE_DIR` (numba's own fallback, the
    user-wide cache, may be unwritable too, and then `cache=True` fails). A cache folder
    another user could write is refused (`paths.CacheError`), the user's `NUMBA_CACHE_DIR`
    included; with no writable cache the kernels are cached for this process only, in a
    fresh private temporary folder (never a predictable path another user could create
    first)."""
    from ..paths import cache_dir, private_dir

    if numba.config.CACHE_DIR:  # the user's NUMBA_CACHE_DIR (created 0o700 where missing)
        private_dir(numba.config.CACHE_DIR, what="NUMBA_CACHE_DIR", env="NUMBA_CACHE_DIR")
        return numba.config.CACHE_DIR
    if here is None:
        here = _in_tree_folders()
    folders = [here] if isinstance(here, str) else list(here)
    if all(_private_in_tree(f) for f in folders):
        return folders[0]
    try:
        path = str(cache_dir("numba"))
        tempfile.TemporaryFile(dir=path).close()
    except OSError as exc:  # not a CacheError (refused above): no writable cache at all
        import atexit
        import shutil
        import warnings

        path = tempfile.mkdtemp(prefix="infotaxis_bench-numba-")  # 0o700, unguessable
        atexit.register(shutil.rmtree, path, True)
        warnings.warn(
            f"no writable kernel cache ({exc.strerror or exc}: "
            f"{getattr(exc, 'filename', None) or 'the cache folder'}); the kernels compile "
            "again in each process (set INFOTAXIS_BENCH_CACHE to a writable folder)",
            stacklevel=2,
        )
    numba.config.CACHE_DIR = path
    return path


CACHE_DIR = _place_cache()

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
_KEYS_A = -0.5
_TWO_PI = 2.0 * np.pi

#: `exp_into`'s constants: log2(e), and ln 2 split in two (fdlibm's split: the high part has
#: 32 significant bits, so k * hi is exact for |k| < 2^21) for the Cody-Waite reduction
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
#: below this, `exp_into` gives 0 (numpy's exp gives subnormals down to -745)
EXP_MIN = -708.0
# 1 / k! for k = 2..13: the Taylor series of exp on |r| <= ln(2) / 2, whose remainder after
# the r^13 term is under 4e-18 relative
_I2, _I3, _I4, _I5 = 1 / 2, 1 / 6, 1 / 24, 1 / 120
_I6, _I7, _I8, _I9 = 1 / 720, 1 / 5040, 1 / 40320, 1 / 362880
_I10, _I11, _I12, _I13 = 1 / 3628800, 1 / 39916800, 1 / 479001600, 1 / 6227020800


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
def exp_into(x, out):
    """`out[:] = exp(x[:])` for C-contiguous float64 arrays `(n,)`, within 1 ulp of numpy's
    `exp` for -708 <= x <= 709, and 0 below -708 (no subnormals). numba's `np.exp` is a
    scalar call per element; this loop (x = k ln 2 + r, exp(r) by its Taylor polynomial, 2^k
    added to the exponent bits) vectorises when `out` and `x` are distinct arrays. `out` may
    be `x`, with the same numbers, but then the loop runs scalar, about as slow as `np.exp`
    (`tests/test_smc_kernels.py` checks the accuracy; the timings are in
    `reports/benchmarks.md`)."""
    bits = out.view(np.int64)
    for i in range(x.shape[0]):
        xi = x[i]
        c = min(max(xi, EXP_MIN), 709.0)
        k = np.floor(c * _LOG2E + 0.5)
        r = (c - k * _LN2_HI) - k * _LN2_LO
        p = _I12 + r * _I13
        p = _I11 + r * p
        p = _I10 + r * p
        p = _I9 + r * p
        p = _I8 + r * p
        p = _I7 + r * p
        p = _I6 + r * p
        p = _I5 + r * p
        p = _I4 + r * p
        p = _I3 + r * p
        p = _I2 + r * p
        p = 1.0 + r * p
        out[i] = 1.0 + r * p
        bits[i] += np.int64(k) << 52
        if xi < EXP_MIN:
            out[i] = 0.0


@_jit
def _keys4(t, out):
    """Keys' cubic-convolution weights of offsets -1, 0, 1, 2 at fraction `t` in [0, 1)."""
    a = _KEYS_A
    for q in range(4):
        s = 1.0 + t - q if q < 2 else q - 1.0 - t
        if s <= 1.0:
            out[q] = ((a + 2.0) * s - (a + 3.0)) * s * s + 1.0
        else:
            out[q] = ((a * s - 5.0 * a) * s + 8.0 * a) * s - 4.0 * a


@_jit
def _stencil(cx, cy, ox, oy, step, nx, ny, idx, w, wx, wy):
    """The 16 lattice indices `idx` and cubic weights `w` of centre (cx, cy)."""
    ux = (cx - ox) / step
    uy = (cy - oy) / step
    ix = np.floor(ux)
    iy = np.floor(uy)
    _keys4(ux - ix, wx)
    _keys4(uy - iy, wy)
    i0, j0 = int(ix), int(iy)
    q = 0
    for a in range(4):
        i = min(max(i0 + a - 1, 0), nx - 1)
        for b in range(4):
            j = min(max(j0 + b - 1, 0), ny - 1)
            idx[q] = i * ny + j
            w[q] = wx[a] * wy[b]
            q += 1


@_jit
def _flow_stencil(flow, n_flows, continuous):
    """(j0, j1, w0, w1): the tabulated flows and weights of a flow parameter."""
    if not continuous:
        j = int(flow)
        return j, j, 1.0, 0.0
    u = (flow % _TWO_PI) * n_flows / _TWO_PI
    fl = np.floor(u)
    j0 = int(fl) % n_flows
    t = u - fl
    return j0, (j0 + 1) % n_flows, 1.0 - t, t


@_jit
def _gather(table, L, c0, c1, j0, j1, fw0, fw1, idx, w, out):
    """`out[:] = sum over the 2 x 16 stencil rows of table[row, c0:c1]` (float64)."""
    k = c1 - c0
    for c in range(k):
        out[c] = 0.0
    for f in range(2):
        fw = fw0 if f == 0 else fw1
        if fw == 0.0:
            continue
        base = (j0 if f == 0 else j1) * L
        for q in range(16):
            ww = fw * w[q]
            tr = table[base + idx[q], c0:c1]  # a slice: the loop below vectorises
            for c in range(k):
                out[c] += ww * tr[c]


@_jit
def responses(table, L, c0, c1, flows, centres, origin, step, nx, ny, n_flows, continuous):
    """Readings `(P, c1 - c0)` of unit bumps at `centres (P, 2)` under `flows (P,)`, from the
    table's columns `c0:c1` (`table (F * L, k)` float32)."""
    P = centres.shape[0]
    out = np.empty((P, c1 - c0))
    idx = np.empty(16, np.int64)
    w, wx, wy = np.empty(16), np.empty(4), np.empty(4)
    for p in _order(flows, centres, origin, step, ny, n_flows, continuous):
        _stencil(centres[p, 0], centres[p, 1], origin[0], origin[1], step, nx, ny, idx, w, wx, wy)
        j0, j1, fw0, fw1 = _flow_stencil(flows[p], n_flows, continuous)
        _gather(table, L, c0, c1, j0, j1, fw0, fw1, idx, w, out[p])
    return out


@_jit
def mass(mass_table, centres, origin, step, nx, ny):
    """Bump integrals `(P,)` at `centres (P, 2)` (cubic interpolation of `mass_table (L,)`)."""
    P = centres.shape[0]
    out = np.empty(P)
    idx = np.empty(16, np.int64)
    w, wx, wy = np.empty(16), np.empty(4), np.empty(4)
    for p in range(P):
        _stencil(centres[p, 0], centres[p, 1], origin[0], origin[1], step, nx, ny, idx, w, wx, wy)
        s = 0.0
        for q in range(16):
            s += w[q] * mass_table[idx[q]]
        out[p] = s
    return out


@_jit
def _split_ll(beta, Rp, k, rk, d, m0, inv_sigma, const, pred):
    """(ll of readings :m0, ll of readings m0:) of one particle with weights `beta (n,)` and
    responses `Rp (n, m)`, whose row `k` is replaced by `rk (m,)` if `k >= 0`; `pred (m,)` is
    work space."""
    n = beta.shape[0]
    m = d.shape[0]
    for c in range(m):
        pred[c] = 0.0
    for j in range(n):
        b = beta[j]
        row = rk if j == k else Rp[j]
        for c in range(m):
            pred[c] += b * row[c]
    lo = 0.0
    ln = 0.0
    for c in range(m0):
        r = (d[c] - pred[c]) * inv_sigma
        lo += r * r
    for c in range(m0, m):
        r = (d[c] - pred[c]) * inv_sigma
        ln += r * r
    return -0.5 * lo - m0 * const, -0.5 * ln - (m - m0) * const


@_jit
def _beta(amp, Z, p, beta):
    n = beta.shape[0]
    s = 0.0
    for j in range(n):
        beta[j] = amp[p, j] * Z[p, j]
        s += beta[j]
    for j in range(n):
        beta[j] /= s


@_jit
def _order(flows, centres, origin, step, ny, n_flows, continuous):
    """The particles ordered by tabulated flow, then lattice cell of `centres (P, 2)`: nearby
    particles read nearby table rows, which stay in cache (the order does not change any
    particle's result)."""
    P = centres.shape[0]
    key = np.empty(P, np.int64)
    for p in range(P):
        f = flows[p]
        j0 = _flow_stencil(f, n_flows, continuous)[0] if np.isfinite(f) else n_flows
        i = int(np.floor((centres[p, 0] - origin[0]) / step))
        j = int(np.floor((centres[p, 1] - origin[1]) / step))
        key[p] = (j0 * (ny + 8) + i) * (ny + 8) + j
    return _argsort_keys(key)


@_jit
def _argsort_keys(key):
    """A stable argsort of integer keys, by least-significant-digit radix sort (11-bit
    digits over `key - key.min()`). numba's `np.argsort` compiles a quicksort, several seconds
    of every cold compilation; this compiles in a fraction of that and is as fast on a
    population's keys."""
    P = key.shape[0]
    order, spare = np.arange(P), np.empty(P, np.int64)
    if P == 0:
        return order
    rel = key - key.min()
    span = rel.max()
    count = np.empty(2049, np.int64)
    shift = 0
    while shift == 0 or (span >> shift) > 0:
        count[:] = 0
        for p in range(P):
            count[(rel[order[p]] >> shift & 2047) + 1] += 1
        for b in range(2048):
            count[b + 1] += count[b]
        for p in range(P):
            b = rel[order[p]] >> shift & 2047
            spare[count[b]] = order[p]
            count[b] += 1
        order, spare = spare, order
        shift += 11
    return order


@_jit
def loglik(amp, Z, R, d, m0, sigma):
    """Log-likelihoods `(lo, ln)`, each `(N,)`, of the readings `d[:m0]` and `d[m0:]` for
    particles with amplitudes and masses `(N, n)` and responses `R (N, n, m)`."""
    N, n = amp.shape
    lo, ln = np.empty(N), np.empty(N)
    beta, pred = np.empty(n), np.empty(d.shape[0])
    inv, const = 1.0 / sigma, 0.5 * np.log(_TWO_PI * sigma * sigma)
    for p in range(N):
        _beta(amp, Z, p, beta)
        lo[p], ln[p] = _split_ll(beta, R[p], -1, pred, d, m0, inv, const, pred)
    return lo, ln


@_jit
def _workspace(n, m, sigma):
    """A move kernel's per-particle work space (a centre's lattice stencil `idx, w` and its
    axis weights `wx, wy`, the simplex weights `beta (n,)`, the prediction `pred (m,)`) and
    the Gaussian likelihood's `1 / sigma` and `log(sqrt(2 pi) sigma)`."""
    idx = np.empty(16, np.int64)
    w, wx, wy = np.empty(16), np.empty(4), np.empty(4)
    beta, pred = np.empty(n), np.empty(m)
    return idx, w, wx, wy, beta, pred, 1.0 / sigma, 0.5 * np.log(_TWO_PI * sigma * sigma)


@_jit
def centre_move(
    table, L, mass_table, flows, new, ok, k, amp, Z, R, d, m0, sigma,
    origin, step, nx, ny, n_flows, continuous,
):  # fmt: skip
    """Source `k` of each particle moved to `new (N, 2)` where `ok`: its responses
    `(N, m)`, its mass `(N,)` and the log-likelihoods `(lo, ln)` of the moved particle
    (rows where not `ok` are left unset)."""
    N, n = amp.shape
    m = d.shape[0]
    r_new = np.empty((N, m))
    z_new = np.empty(N)
    lo, ln = np.zeros(N), np.zeros(N)
    ws = _workspace(n, m, sigma)
    for p in _order(flows, new, origin, step, ny, n_flows, continuous):
        if ok[p]:
            z_new[p], lo[p], ln[p] = moved_source(
                table, L, mass_table, flows, new, p, k, amp, Z, R, d, m0,
                origin, step, nx, ny, n_flows, continuous, ws, r_new[p],
            )  # fmt: skip
    return r_new, z_new, lo, ln


@_jit
def moved_source(
    table, L, mass_table, flows, new, p, k, amp, Z, R, d, m0,
    origin, step, nx, ny, n_flows, continuous, ws, r_row,
):  # fmt: skip
    """Particle `p` with source `k` moved to `new[p]`: its responses into `r_row (m,)`, and
    its bump mass and log-likelihoods `(z, lo, ln)`; `ws` a `_workspace`."""
    idx, w, wx, wy, beta, pred, inv, const = ws
    n = amp.shape[1]
    _stencil(new[p, 0], new[p, 1], origin[0], origin[1], step, nx, ny, idx, w, wx, wy)
    j0, j1, fw0, fw1 = _flow_stencil(flows[p], n_flows, continuous)
    _gather(table, L, 0, d.shape[0], j0, j1, fw0, fw1, idx, w, r_row)
    s = 0.0
    for q in range(16):
        s += w[q] * mass_table[idx[q]]
    tot = 0.0
    for j in range(n):
        beta[j] = amp[p, j] * (s if j == k else Z[p, j])
        tot += beta[j]
    for j in range(n):
        beta[j] /= tot
    lo, ln = _split_ll(beta, R[p], k, r_row, d, m0, inv, const, pred)
    return s, lo, ln


@_jit
def _gather_sources(table, L, c1, j0, j1, fw0, fw1, cs, origin, step, nx, ny, idx, w, wx, wy, out):
    """`out[j, :c1]` := the table columns `:c1` of source `j` at `cs[j] (n, 2)` under one flow
    stencil, for every source of a particle."""
    for j in range(cs.shape[0]):
        _stencil(cs[j, 0], cs[j, 1], origin[0], origin[1], step, nx, ny, idx, w, wx, wy)
        _gather(table, L, 0, c1, j0, j1, fw0, fw1, idx, w, out[j, :c1])


@_jit
def flow_move(
    table, L, new, ok, centres, amp, Z, d, m0, sigma, origin, step, nx, ny, n_flows, continuous
):
    """Every source of each particle under the flow `new (N,)` where `ok`: the responses
    `(N, n, m)` and the log-likelihoods `(lo, ln)` (rows where not `ok` are left unset)."""
    N, n = amp.shape
    m = d.shape[0]
    R_new = np.empty((N, n, m))
    lo, ln = np.zeros(N), np.zeros(N)
    idx, w, wx, wy, beta, pred, inv, const = _workspace(n, m, sigma)
    for p in _order(new, centres[:, 0], origin, step, ny, n_flows, continuous):
        if not ok[p]:
            continue
        j0, j1, fw0, fw1 = _flow_stencil(new[p], n_flows, continuous)
        _gather_sources(
            table, L, m, j0, j1, fw0, fw1, centres[p], origin, step, nx, ny, idx, w, wx, wy,
            R_new[p],
        )  # fmt: skip
        _beta(amp, Z, p, beta)
        lo[p], ln[p] = _split_ll(beta, R_new[p], -1, pred, d, m0, inv, const, pred)
    return R_new, lo, ln


@_jit
def flow_bound(
    table, L, new, ok, centres, amp, Z, d, m0, sigma, done, in_buf, prefix, origin, step, nx,
    ny, n_flows, continuous,
):  # fmt: skip
    """Upper bounds `(lo, ln)` on `flow_move`'s log-likelihoods where a flow's table columns
    are computed for its first `done[f]` sensors only: the readings a particle's flow stencil
    has columns for are scored as `flow_move` scores them, each of the others at its largest
    possible value (`-log(sqrt(2 pi) sigma)`, a reading fitted exactly). A proposal refused
    by its bound is refused by its likelihood, so the Metropolis decision needs the missing
    columns only where the bound does not refuse. A flow with `in_buf[f]` False has its
    `done[f]` columns in `prefix` (rows `(F * L, k'')`, the same layout) instead of `table`
    (`smc._Columns`); a stencil with such a flow reads both of its flows from the prefix."""
    N, n = amp.shape
    m = d.shape[0]
    lo, ln = np.zeros(N), np.zeros(N)
    R = np.empty((n, m))
    idx, w, wx, wy, beta, pred, inv, const = _workspace(n, m, sigma)
    for p in _order(new, centres[:, 0], origin, step, ny, n_flows, continuous):
        if not ok[p]:
            continue
        j0, j1, fw0, fw1 = _flow_stencil(new[p], n_flows, continuous)
        a = m
        out = False  # a flow of the stencil has its columns in the prefix
        if fw0 != 0.0:
            a = min(a, done[j0])
            out = out or not in_buf[j0]
        if fw1 != 0.0:
            a = min(a, done[j1])
            out = out or not in_buf[j1]
        if out:
            a = min(a, prefix.shape[1])
        src = prefix if out else table
        _gather_sources(
            src, L, a, j0, j1, fw0, fw1, centres[p], origin, step, nx, ny, idx, w, wx, wy, R
        )
        _beta(amp, Z, p, beta)
        k0 = m0 if m0 < a else a
        lo_p, ln_p = _split_ll(beta, R[:, :a], -1, pred, d[:a], k0, inv, const, pred)
        lo[p] = lo_p - (m0 - k0) * const
        ln[p] = ln_p - (m - (a if a > m0 else m0)) * const
    return lo, ln

"""What bounds the SMC sweeps' table gathers: two table layouts and software prefetching,
side by side in one process on synthetic tables of the circle's size.

A particle's response under a continuous flow reads 2 flows x 16 lattice rows of the table
(`models/kernels.py`, `_gather`): 32 rows of m float32 readings, in 8 runs of 4 adjacent rows.
The populations are visited in table order (flow, then lattice cell), as `kernels._order`
visits them. Two regimes: the particles spread over every flow and cell (the first tempering
stages, near the prior) and concentrated on a few flows (a posterior of many readings). Three
kernels on the same rows:

- `float32`: the shipped gather (float32 rows, float64 accumulation);
- `int16`: rows quantised to int16 with one scale per flow and sensor column (half the bytes
  per row), accumulated per flow and scaled once;
- `prefetch k`: the float32 gather that first asks the CPU (`llvm.prefetch`) for the rows of
  the particle k places ahead.

Usage: python benchmarks/bench_gather.py [--m 100] [--reps 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numba  # noqa: E402
import numpy as np  # noqa: E402
from llvmlite import ir  # noqa: E402
from numba import types  # noqa: E402
from numba.extending import intrinsic  # noqa: E402

#: the circle's default table: 144 flows x 2,025 lattice centres, 125 columns of capacity
F, L, CAP, NY = 144, 2025, 125, 45


@intrinsic
def _prefetch(typingctx, arr, i):
    """Ask for the cache line of `arr.ravel()[i]` (read, high locality)."""

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = builder.bitcast(builder.gep(ary.data, [args[1]]), ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [ptr.type, i32, i32, i32])
        name = "llvm.prefetch.p0i8"
        fn = builder.module.globals.get(name) or ir.Function(builder.module, fnty, name=name)
        builder.call(fn, [ptr, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return types.void(arr, i), codegen


@numba.njit(error_model="numpy")
def _row(flow, f, cell, q):
    return (flow + f) * L + cell + (q // 4) * NY + q % 4


@numba.njit(error_model="numpy")
def gather_f32(table, m, cells, flows, w, out, ahead):
    flat = table.ravel()
    P = cells.shape[0]
    for p in range(P):
        if ahead > 0 and p + ahead < P:
            for f in range(2):
                for q in range(16):
                    r = _row(flows[p + ahead], f, cells[p + ahead], q)
                    for off in range(0, m, 16):  # one request per 64-byte line
                        _prefetch(flat, r * CAP + off)
        for c in range(m):
            out[c] = 0.0
        for f in range(2):
            for q in range(16):
                tr = table[_row(flows[p], f, cells[p], q), :m]
                ww = w[q]
                for c in range(m):
                    out[c] += ww * tr[c]
    return out[0]


@numba.njit(error_model="numpy")
def gather_i16(table, scale, m, cells, flows, w, out, acc):
    for p in range(cells.shape[0]):
        for c in range(m):
            out[c] = 0.0
        for f in range(2):
            for c in range(m):
                acc[c] = 0.0
            for q in range(16):
                tr = table[_row(flows[p], f, cells[p], q), :m]
                ww = w[q]
                for c in range(m):
                    acc[c] += ww * tr[c]
            s = scale[flows[p] + f]
            for c in range(m):
                out[c] += acc[c] * s[c]
    return out[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--m", type=int, default=100, help="readings (table columns read)")
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    m = args.m
    rng = np.random.default_rng(0)
    t32 = rng.random((F * L, CAP)).astype(np.float32)
    t16 = (rng.random((F * L, CAP)) * 32767).astype(np.int16)
    scale = rng.random((F, CAP))
    w = rng.random(16)
    out, acc = np.empty(m), np.empty(m)
    P = 512 * 3  # one population of 512 particles with 3 sources
    rows = []
    for label, n_flows in (
        ("spread over every flow (near the prior)", F - 1),
        ("on 8 flows (a posterior)", 8),
    ):
        flows = rng.integers(0, n_flows, P)
        cells = rng.integers(0, L - 4 * NY, P)
        o = np.lexsort((cells, flows))
        flows, cells = flows[o], cells[o]
        kernels = {
            "float32": lambda: gather_f32(t32, m, cells, flows, w, out, 0),
            "int16": lambda: gather_i16(t16, scale, m, cells, flows, w, out, acc),
            "float32, prefetch 1": lambda: gather_f32(t32, m, cells, flows, w, out, 1),
            "float32, prefetch 2": lambda: gather_f32(t32, m, cells, flows, w, out, 2),
        }
        best = {k: np.inf for k in kernels}
        for fn in kernels.values():
            fn()  # compile
        for _ in range(args.reps):  # interleaved, the best of reps each
            for k, fn in kernels.items():
                t = time.perf_counter()
                fn()
                best[k] = min(best[k], time.perf_counter() - t)
        for k, t in best.items():
            rows.append(f"| {label} | {k} | {t / P * 1e6:.2f} us | {best['float32'] / t:.2f}x |")
    print(f"# bench_gather: {platform.node()} ({platform.machine()}), {time.strftime('%Y-%m-%d')}")
    print(f"`python benchmarks/bench_gather.py --m {m} --reps {args.reps}`\n")
    print("| particles | kernel | per response (32 rows) | float32 / kernel |\n|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()

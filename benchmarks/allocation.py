"""Allocation benchmark: microseconds per solve and error against an exact reference.

    python benchmarks/allocation.py [--cases N] [--seed S]

Rows: the persistent OSQP allocator (emmae's default), a fresh qpsolvers OSQP
call per solve, DAQP through qpsolvers (when installed), and the QP path of the
compiled closed loop (:func:`emmae.sim.compiled_loop.allocate_many`: OSQP's
embedded code and the KKT certificate, all cases in one C call, so its median
is the mean; the cases without a rate window get the trim's, since the
compiled step always has one, and the persistent Python allocator flies the
same sequence to compare).  The reference is scipy's BVLS on the same
objective (fixed surfaces eliminated).
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np
import qpsolvers
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from emmae.allocation import AllocatorSettings, ControlAllocator
from emmae.codegen import FunctionSet
from emmae.models.units import DEG



def reference(al, v, lb, ub):
    eps = al.settings.eps
    A = np.vstack([al.Wv[:, None] * al.B, math.sqrt(eps) * np.diag(al.Wd)])
    b = np.concatenate([al.Wv * v, math.sqrt(eps) * al.Wd * al.delta_pref])
    fixed = lb >= ub
    x = np.where(fixed, lb, 0.0)
    free = ~fixed
    x[free] = lsq_linear(A[:, free], b - A[:, fixed] @ lb[fixed], bounds=(lb[free], ub[free]),
                         method="bvls", tol=1e-15).x
    return x


def cases(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        v = rng.normal(0, 1, 3) * np.array([0.03, 0.15, 0.03]) * rng.choice([0.1, 1.0, 5.0])
        failed = {int(i): rng.uniform(-15 * DEG, 15 * DEG) for i in rng.choice(5, size=rng.integers(0, 3), replace=False)}
        prev = rng.uniform(-20 * DEG, 20 * DEG, 5) if rng.random() < 0.5 else None
        out.append((v, failed, prev))
    return out


def fresh_osqp(al):
    """qpsolvers' OSQP, set up from scratch every solve, at tight tolerances (no polishing: it prints)."""
    def solve(v, prev):
        H, q, l, u, c, D = al.scaled_problem(v, prev)
        x = qpsolvers.solve_qp(sp.csc_matrix(H), q, lb=l, ub=u, solver="osqp",
                               eps_abs=1e-9, eps_rel=1e-9, max_iter=20000, verbose=False)
        return c + D * x
    return solve


def run(name, al, data, solve=None):
    times, errs, fallbacks = [], [], 0
    for v, failed, prev in data:
        al.failed = dict(failed)
        lb, ub = al.bounds(prev)
        if solve is None:
            t = time.perf_counter()
            r = al.allocate(v, prev)
            times.append(time.perf_counter() - t)
            delta = r.delta
            fallbacks += r.solver != al.solver
        else:
            t = time.perf_counter()
            delta = solve(v, prev)
            times.append(time.perf_counter() - t)
        errs.append(np.max(np.abs(delta - reference(al, v, lb, ub))))
    us = np.array(times) * 1e6
    errs = np.array(errs)
    print(f"{name:34s} {np.median(us):9.1f} {np.percentile(us, 90):9.1f} {us.max():9.1f} "
          f"{errs.max():11.2e} {int((errs > 1e-6).sum()):9d} {fallbacks:9d}")


def compiled_row(al, data, reference_every: int = 1):
    """The compiled step's QP path on ``data`` (one QP per case), against BVLS (every
    ``reference_every``-th case) and the Python allocator (every case)."""
    from emmae.sim.compiled_loop import allocate_many

    n, N = len(data), al.n
    v = np.array([c[0] for c in data])
    prev = np.array([np.zeros(N) if c[2] is None else c[2] for c in data])
    fixed, value = np.zeros((n, N)), np.zeros((n, N))
    for j, (_, failed, _) in enumerate(data):
        for i, d in failed.items():
            fixed[j, i], value[j, i] = 1.0, d
    twin = ControlAllocator(al.B, al.lower, al.upper, al.rate, al.Ts, al.settings, "osqp", al.names)
    delta, ok, seconds = allocate_many(twin, v, prev, fixed, value)
    py = ControlAllocator(al.B, al.lower, al.upper, al.rate, al.Ts, al.settings, "osqp", al.names)
    errs, same = [], 0
    for j, (vj, failed, _) in enumerate(data):
        py.failed = dict(failed)
        r = py.allocate(vj, prev[j])
        lb, ub = py.bounds(prev[j])
        if ok[j]:
            if j % reference_every == 0:
                errs.append(np.max(np.abs(delta[j] - reference(py, vj, lb, ub))))
            same += bool(np.array_equal(delta[j], r.delta))
    return {"us": seconds / n * 1e6, "errors": np.array(errs), "fallbacks": int((~ok).sum()), "same": same,
            "certified": int(ok.sum())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    fs = FunctionSet(backend="compiled")
    data = cases(args.cases, args.seed)
    print(f"{args.cases} random allocations (one third saturating, 0-2 merged surfaces, half rate-limited)")
    print(f"{'solver':34s} {'median us':>9s} {'p90 us':>9s} {'max us':>9s} {'max error':>11s} {'>1e-6':>9s} {'fallbacks':>9s}")
    # one QP per solve: failed surfaces commanded at their estimates (the default "healthy"
    # command adds a second QP whenever a surface has failed)
    one_qp = AllocatorSettings(failed_command="estimate")
    al = ControlAllocator.from_functions(fs, settings=one_qp)
    run("emmae persistent OSQP", al, data)
    run("emmae persistent OSQP, healthy commands", ControlAllocator.from_functions(fs), data)
    fresh = ControlAllocator.from_functions(fs, settings=one_qp)
    run("qpsolvers OSQP, fresh each solve", fresh, data, fresh_osqp(fresh))
    if "daqp" in qpsolvers.available_solvers:
        run("qpsolvers DAQP", ControlAllocator.from_functions(fs, solver="daqp", settings=one_qp), data)
    else:
        print("qpsolvers DAQP                     not installed")
    c = compiled_row(ControlAllocator.from_functions(fs, settings=one_qp), data)
    print(f"{'compiled step QP path (mean)':34s} {c['us']:9.2f} {'':>9s} {'':>9s} {c['errors'].max():11.2e} "
          f"{int((c['errors'] > 1e-6).sum()):9d} {c['fallbacks']:9d}   the same deflections as the Python "
          f"allocator in {c['same']} of {c['certified']} certified cases")


if __name__ == "__main__":
    main()

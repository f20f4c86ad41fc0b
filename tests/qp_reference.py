"""Independent exact solution of the allocation QP by active-set enumeration.

For a strictly convex QP with box constraints the optimum is the unique point
satisfying the KKT conditions; with 5 variables all 3^5 patterns (free, at
lower, at upper) can be tried.  Nothing here is shared with the allocator.
"""
import itertools

import numpy as np


def qp_terms(B, v, Wv, Wd, eps, pref):
    WB = Wv[:, None] * B
    H = 2 * (WB.T @ WB + eps * np.diag(Wd**2))
    q = -2 * (WB.T @ (Wv * v) + eps * Wd**2 * pref)
    return H, q


def kkt_violation(H, q, x, lb, ub, tol=1e-9):
    """Largest violation of the KKT conditions of min 0.5 x'Hx + q'x, lb <= x <= ub."""
    g = H @ x + q
    viol = max(0.0, np.max(lb - x), np.max(x - ub))
    for i in range(x.size):
        at_lb = x[i] <= lb[i] + tol
        at_ub = x[i] >= ub[i] - tol
        if at_lb and at_ub:
            continue
        if at_lb:
            viol = max(viol, -g[i])
        elif at_ub:
            viol = max(viol, g[i])
        else:
            viol = max(viol, abs(g[i]))
    return viol


def enumerate_qp(H, q, lb, ub):
    n = q.size
    best = None
    for pattern in itertools.product((0, 1, 2), repeat=n):
        x = np.zeros(n)
        fixed = np.array([p != 0 for p in pattern])
        x[fixed] = [lb[i] if pattern[i] == 1 else ub[i] for i in range(n) if fixed[i]]
        free = ~fixed
        if free.any():
            Hff = H[np.ix_(free, free)]
            rhs = -(q[free] + H[np.ix_(free, fixed)] @ x[fixed])
            x[free] = np.linalg.solve(Hff, rhs)
        if np.any(x < lb - 1e-12) or np.any(x > ub + 1e-12):
            continue
        g = H @ x + q
        ok = True
        for i in range(n):
            if pattern[i] == 1 and lb[i] < ub[i] and g[i] < -1e-12 * max(1, abs(q[i])):
                ok = False
            if pattern[i] == 2 and lb[i] < ub[i] and g[i] > 1e-12 * max(1, abs(q[i])):
                ok = False
        if ok:
            val = 0.5 * x @ H @ x + q @ x
            if best is None or val < best[0]:
                best = (val, x)
    return best[1]

"""Could an innovation test on the no-fault filter start the supervisor sooner than p_i > 5 %?

    python benchmarks/innovation_trigger.py [--drifts 6 7 10 15] [--quick]

A measurement made before building the option (issue: "innovation-based triggering,
CUSUM / GLR on the no-fault filter, instead of waiting for p_i > 5 %").  Every run
is flown with emmae's defaults and the supervisor, its flight log replayed through
:class:`emmae.fdi.EmmaeFdi`, and at each sample the no-fault filter's normalized
innovation squared

    NIS_k = r_k' S_k^-1 r_k          (chi-square with 5 degrees of freedom without a fault)

feeds the one-sided CUSUM  g_k = max(0, g_{k-1} + NIS_k - nu)  for each drift nu
(``--drifts``).  Its threshold h is the largest g of the fault-free tuning runs (seeds
21-30 of paper-viii's fault-free circuit, severe turbulence, and 70 s straight and
level in moderate and severe turbulence at 22 and 38 m/s, seeds 21-22), so it
raises no alarm there.  On the check runs (paper-vii and paper-viii seeds 1-20, and
locks 2 deg either side of zero on each surface at 22 and 38 m/s in moderate and
severe turbulence, seeds 1-2; fault-free: paper-viii's circuit seeds 1-20) it prints,
per drift, the false alarms and, per fault, whether the CUSUM alarm comes before
the supervisor started on the failed surface (the flight is the same up to then,
so the lead is what the option would have bought) and by how much.
"""
from __future__ import annotations

import argparse
import dataclasses
from importlib import resources

import numpy as np

from emmae.codegen import FunctionSet
from emmae.fdi import EmmaeFdi
from emmae.models.units import DEG
from emmae.sim import Fault, FaultSchedule, Simulation
from emmae.sim.scenario import load_scenario

CIRCUIT_NOFAULT, STRAIGHT = "paper-viii-nofault", "bases/robustness-straight.toml"


def scenario(name: str, tmp):
    """A built-in paper scenario with emmae's defaults (``preset = "default"``)."""
    text = resources.files("emmae.sim").joinpath("scenarios", f"{name}.toml").read_text()
    path = tmp / f"{name}.toml"
    path.write_text(text.replace('preset = "paper"', 'preset = "default"'))
    return load_scenario(path)


def straight():
    return load_scenario(resources.files("emmae.sim").joinpath("campaigns", STRAIGHT))


def trace(cfg, fs):
    """(t, NIS of the no-fault filter, surface probabilities, excited flags, quiet) of a run;
    quiet: no surface declared or excited, the only samples where the CUSUM runs (while a
    fault is declared or suspected the no-fault filter is not the flight's model)."""
    r = Simulation(cfg, fs).run()
    h = r.history
    rows = r.data[:, [h.index[c] for c in h.replay_columns()]]
    fdi = EmmaeFdi(fs, cfg.fdi)
    lay = fdi.row
    u_prev = np.zeros(len(fdi.surfaces))
    T, nis, sp, ex, quiet = [], [], [], [], []
    for row in rows:
        if fdi.step(row[lay.t], row[lay.y], row[lay.V], u_prev):
            R, S = fdi.residuals[0], fdi.residual_covariances[0]
            T.append(row[lay.t])
            nis.append(float(R @ np.linalg.solve(S, R)) if np.isfinite(R).all() else 0.0)
            sp.append(fdi.surface_p.copy())
            ex.append(fdi.excited.copy())
            quiet.append(not (fdi.excited.any() or fdi.declared.any()))
        u_prev = row[lay.u]
    return np.array(T), np.array(nis), np.array(sp), np.array(ex), np.array(quiet)


def cusum(nis, nu, quiet):
    """g_k = max(0, g_{k-1} + NIS_k - nu) on quiet samples, 0 on the others."""
    g, out = 0.0, np.empty(len(nis))
    for k, x in enumerate(nis):
        g = max(0.0, g + x - nu) if quiet[k] else 0.0
        out[k] = g
    return out


def main() -> None:
    import tempfile
    from pathlib import Path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drifts", type=float, nargs="+", default=(6.0, 7.0, 10.0, 15.0))
    ap.add_argument("--quick", action="store_true", help="a few runs of each set (a look, not the measurement)")
    args = ap.parse_args()
    fs = FunctionSet()
    n = 3 if args.quick else None
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        circuit_nf, base = scenario(CIRCUIT_NOFAULT, tmp), straight()
        vii, viii = scenario("paper-vii", tmp), scenario("paper-viii", tmp)

    def straight_cfg(seed, V, turb, faults=()):
        return dataclasses.replace(base.config, seed=seed, V0=V, turbulence=turb, faults=FaultSchedule(list(faults)))

    tuning = [dataclasses.replace(circuit_nf.config, seed=s) for s in range(21, 31)][:n]
    tuning += [straight_cfg(s, V, tb) for s in (21, 22) for V in (22.0, 38.0) for tb in ("moderate", "severe")][:n]
    check_nf = [dataclasses.replace(circuit_nf.config, seed=s) for s in range(1, 21)][:n]
    check = [(f"paper-vii seed {s}", dataclasses.replace(vii.config, seed=s)) for s in range(1, 21)][:n]
    check += [(f"paper-viii seed {s}", dataclasses.replace(viii.config, seed=s)) for s in range(1, 21)][:n]
    locks = [(f"{sf} {v:+.0f} deg {V:.0f} m/s {tb} seed {s}",
              straight_cfg(s, V, tb, [Fault(sf, "lock", 20.0, 50.0, value=v * DEG)]))
             for s in (1, 2) for V in (22.0, 38.0) for tb in ("moderate", "severe")
             for sf in ("da1", "da2", "de1", "de2", "dr") for v in (-2.0, 2.0)]
    check += locks[:n]

    t_after = 5.0  # the filters' start-up
    hmax = {nu: 0.0 for nu in args.drifts}
    nis_free = []
    for cfg in tuning:
        t, nis, _, _, q = trace(cfg, fs)
        keep = t >= t_after
        nis_free.append(nis[keep & q])
        for nu in args.drifts:
            hmax[nu] = max(hmax[nu], float(cusum(nis[keep], nu, q[keep]).max()))
    allfree = np.concatenate(nis_free)
    print(f"tuning: {len(tuning)} fault-free runs, {allfree.size} quiet samples; NIS mean {allfree.mean():.2f} "
          f"(5 without turbulence), median {np.median(allfree):.2f}, p99 {np.percentile(allfree, 99):.1f}")
    for nu in args.drifts:
        print(f"  drift {nu:g}: threshold h = {hmax[nu]:.1f}")

    alarms = {nu: 0 for nu in args.drifts}
    hours = 0.0
    for cfg in check_nf:
        t, nis, _, _, q = trace(cfg, fs)
        keep = t >= t_after
        hours += (t[keep][-1] - t[keep][0]) / 3600
        for nu in args.drifts:
            g = cusum(nis[keep], nu, q[keep])
            alarms[nu] += int(np.sum((g[1:] > hmax[nu]) & (g[:-1] <= hmax[nu])))
    print(f"check, fault-free: {len(check_nf)} runs, {hours:.2f} h")
    for nu in args.drifts:
        print(f"  drift {nu:g}: {alarms[nu]} alarms ({alarms[nu] / max(hours, 1e-9):.1f} per hour)")

    names = list(fs.registry.surfaces)
    leads = {nu: [] for nu in args.drifts}
    rows, looks = [], {}
    g_free = 0.0  # the largest g of the check runs without the reset while the FDI is not quiet
    for label, cfg in check:
        t, nis, sp, ex, q = trace(cfg, fs)
        g_free = max(g_free, float(cusum(nis[t >= t_after], args.drifts[0], np.ones(int(np.sum(t >= t_after)), bool)).max()))
        for f in cfg.faults.faults:
            i = names.index(f.surface)
            during = (t >= f.start) & (t < f.end)
            k_tr = np.flatnonzero(during & ex[:, i])
            t_tr = t[k_tr[0]] - f.start if k_tr.size else np.inf
            if k_tr.size:  # the innovations from the fault to the supervisor's start, and before the fault
                t_s = t[k_tr[0]]
                around = (t >= t_s - 0.5) & (t < t_s + 0.5)
                looks[(label, f.surface)] = (float(nis[(t >= f.start) & (t < t_s)].mean()) if t_s > f.start else np.nan,
                                             float(nis[(t >= f.start - 40) & (t < f.start) & (t >= t_after)].mean()),
                                             float(sp[around, i].min()), float(sp[around, i].max()))
            for nu in args.drifts:
                g = cusum(nis[t >= t_after], nu, q[t >= t_after])
                tt = t[t >= t_after]
                k_cu = np.flatnonzero((tt >= f.start) & (tt < f.end) & (g > hmax[nu]))
                t_cu = tt[k_cu[0]] - f.start if k_cu.size else np.inf
                leads[nu].append(t_tr - t_cu if t_cu < t_tr else 0.0)
                rows.append((label, f.surface, nu, t_tr, t_cu))
    n_f = len(next(iter(leads.values())))
    print(f"check, faults: {n_f} faults in {len(check)} runs; supervisor start after the fault's start "
          f"[s]: median {np.median([r[3] for r in rows if r[2] == args.drifts[0]]):.2f}, "
          f"worst {max(r[3] for r in rows if r[2] == args.drifts[0]):.2f}")
    for nu in args.drifts:
        ld = np.array(leads[nu])
        won = ld > 0
        print(f"  drift {nu:g}: CUSUM before the supervisor in {won.sum()} of {n_f}; lead median "
              f"{np.median(ld[won]) if won.any() else 0:.2f} s, largest {ld.max():.2f} s")
    print(f"  without the reset while a surface is declared or excited, g (drift {args.drifts[0]:g}) reaches "
          f"{g_free:.3g} on the check runs")
    slow = sorted({(r[0], r[1], r[3]) for r in rows}, key=lambda x: -x[2])[:8]
    print("slowest supervisor starts (the CUSUM's alarm after the fault's start, per drift; NIS mean from the "
          "fault to the start and over the 40 s before the fault; the surface's p in the second around the start):")
    for label, s, t_tr in slow:
        cu = ", ".join(f"{r[4]:.2f}" for r in rows if r[0] == label and r[1] == s)
        look = looks.get((label, s))
        extra = (f"; NIS {look[0]:.2f} / {look[1]:.2f}; p {look[2]:.3f}-{look[3]:.3f}" if look else "")
        print(f"  {label} {s}: {t_tr:.2f} s; CUSUM {cu}{extra}")


if __name__ == "__main__":
    main()

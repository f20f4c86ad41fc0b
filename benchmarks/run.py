"""emmae benchmark suite: prints a table of what each path costs on this machine.

    python benchmarks/run.py [--steps N]

Rows (each says what it measures):

* numpy reference bank: the six EKFs and the Bayes test written with numpy in
  this file, calling the generated f and F functions normally from Python;
* emmae bank step from Python: one call of the compiled ``emmae_bank``
  through CasADi's buffer interface (``FilterBank.step``);
* emmae FDI step from Python: the bank plus declaration, supervisor, second
  stage and second-fault logic (``EmmaeFdi.step``);
* classical MMAE bank (16 filters) from Python, for the cost claim of Sec. IV.G;
* batch replay, C library: a whole log in one C call (``CompiledFdi.run``);
* C library in a C loop: ``replay_example --bench`` (needs make; the log in
  memory through ``emmae_run_table``, which also copies out each ``fdi.csv``
  row), built
  portable (``-O2``, the Makefile's default) and for this machine
  (``make ARCH=-march=native``); the probabilities it prints (12 digits)
  are compared with the Python FDI's; and the library of the filters with
  the rotational-gust states (``gust_states``) at ``gust_rms`` = 0 and of
  the deflection rate states (``rate_states``) at ``q_rate`` = ``P0_rate`` = 0,
  whose probabilities are the same, and of the float filters
  (``float_filters``), compared with the Python FDI on their own functions;
* allocator: persistent OSQP solve (median over random cases), and the QP
  path of the compiled closed loop (OSQP's embedded code and the KKT
  certificate in C, ``benchmarks/allocation.py``'s cases in one call: the
  mean per solve, its largest error against BVLS and how many cases give the
  Python allocator's deflections bit for bit);
* FDI step on the C library from Python: ``CompiledFdi.step``;
* closed loop: wall time of the 300 s paper-vii scenario (plant, autopilot,
  FDI, supervisor, allocator), on the Python engine with :class:`EmmaeFdi`
  and with the FDI on the C library, and on the compiled engine (the
  default), best of 3 each, alternated; the compiled run's time history,
  FDI outputs and events are compared with the Python engine's;
* ``emmae replay`` of a 10^6-row log (the paper-vii flight, 30,001 rows,
  tiled 34 times with increasing time: 2.8 h at 100 Hz), wall time and peak
  RSS of the command in a subprocess (the libraries compiled and cached by a
  short replay first; ``--replay-before`` also times the whole-log path it
  replaced, ``read_log``, ``check_log``, ``replay``, ``write_outputs``, and
  checks that both write the same bytes);
* campaigns (``--no-campaign`` skips them): the same 20 runs (70 s of
  paper-vii, seeds 1-20) on a 2-worker and a 1-worker ``LocalCluster``
  (clusters started and warmed before the clock starts), beside the same 20
  runs in 2 and 1 plain worker processes (what this machine allows two
  processes); the worker-side overhead per run (everything the worker does
  but ``run_scenario``) and the whole per-run overhead of the 1-worker
  campaign (its wall time per run against ``run_scenario``'s time on the
  worker: scheduling, transfers, results files); a metrics-only 300 s
  paper-viii run against the same run writing all of ``emmae simulate``'s
  outputs; 1,000 runs of the ``robustness`` campaign (seed 1, every
  1.47th variant) on 2 workers with the compiled engine, and 100 of them on
  the Python engine (the same runs' metrics compared).

Results that must be identical across paths are compared in the same run.
"""
from __future__ import annotations

import argparse
import copy
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from emmae.codegen import FunctionSet, Registry
from emmae.codegen.library import compile_library, generate_library
from emmae.fdi import CompiledFdi, EmmaeFdi, FdiSettings, FilterBank
from emmae.fdi.replay import ROW_T, ROW_U, ROW_V, ROW_Y
from emmae.models import MEASUREMENT
from emmae.sim import SimConfig, Simulation
from emmae.sim.scenario import load_scenario


def numpy_bank(fs, settings, y0, Y, U, V):
    """A plain numpy EKF bank (predict, Joseph update, log-domain Bayes with clip-and-share floor)."""
    reg = fs.registry
    hyps = reg.emmae
    fns = [(fs[f"{h.name}_f"], fs[f"{h.name}_F"]) for h in hyps]
    Ts = settings.Ts
    Rv = np.diag(settings.Rv)
    zs, Ps = [], []
    for k, h in enumerate(hyps):
        n = 5 + len(h.estimated)
        z = np.r_[y0, U[0][[i for i, s in enumerate(reg.reduced.inputs) if s in h.estimated]]]
        zs.append(z)
        Ps.append(np.diag([settings.P0_state] * 5 + [settings.P0_delta] * (n - 5)))
    p = np.full(len(hyps), settings.floor)
    p[0] = 1 - (len(hyps) - 1) * settings.floor
    out = np.zeros((len(Y), len(hyps)))
    for k in range(len(Y)):
        ll = np.zeros(len(hyps))
        for i, (f, F) in enumerate(fns):
            z, P = zs[i], Ps[i]
            n = z.size
            Q = np.diag(list(np.asarray(settings.Rw) * Ts) + [settings.q_delta * Ts] * (n - 5))
            Phi = np.eye(n) + np.asarray(F(z, U[k], V[k])) * Ts
            zp = z + Ts * np.asarray(f(z, U[k], V[k])).ravel()
            Pp = Phi @ P @ Phi.T + Q
            H = np.hstack([np.eye(5), np.zeros((5, n - 5))])
            r = Y[k] - zp[:5]
            S = H @ Pp @ H.T + Rv
            L = np.linalg.cholesky(S)
            K = np.linalg.solve(S, H @ Pp).T
            zs[i] = zp + K @ r
            IKH = np.eye(n) - K @ H
            Ps[i] = IKH @ Pp @ IKH.T + K @ Rv @ K.T
            w = np.linalg.solve(L, r)
            ll[i] = -0.5 * (w @ w + 2 * np.sum(np.log(np.diag(L))) + 5 * math.log(2 * math.pi))
        l = np.log(p) + ll
        q = np.exp(l - l.max())
        q /= q.sum()
        low = q < settings.floor
        for _ in range(len(q)):
            pp = np.where(low, settings.floor, q * (1 - settings.floor * low.sum()) / q[~low].sum())
            low |= pp < settings.floor
        p = pp
        out[k] = p
    return out


def synthetic_log(fs, n, seed=1):
    sim = Simulation(SimConfig(duration=(n - 1) * 0.01, fdi=FdiSettings(), seed=seed), fs).run()
    return sim


def fdi_history(fdi, rows):
    """Probabilities of an FDI after each log row, NaN where it skipped the row.

    Each row is processed with the previous finite row's commands (the
    replay contract); the slicing is done before the loop, so the loop times
    the FDI steps and little else.
    """
    out = np.full((len(rows), fdi.n_filters), np.nan)
    t, V = rows[:, ROW_T].tolist(), rows[:, ROW_V].tolist()
    y, u = list(rows[:, ROW_Y]), list(rows[:, ROW_U])
    u_ok = np.isfinite(rows[:, ROW_U]).all(axis=1).tolist()
    u_prev = np.zeros(5)
    for k in range(len(rows)):
        if fdi.step(t[k], y[k], V[k], u_prev):
            out[k] = fdi.p
        if u_ok[k]:
            u_prev = u[k]
    return out


def c_loop(lib, logf, arch, p_py):
    """ns per step of ``replay_example --bench`` built with ARCH=arch (best of three runs), and its max |dp| vs p_py."""
    subprocess.run(["make", "-s", "-C", str(lib), "clean"], check=True, capture_output=True)
    if subprocess.run(["make", "-s", "-C", str(lib), f"ARCH={arch}"], capture_output=True).returncode != 0:
        return None, None
    exe = str(lib / "replay_example")
    ns = min(float(subprocess.run([exe, str(logf), "--bench", "20"], capture_output=True, text=True,
                                  check=True).stdout.split()[0]) for _ in range(3))
    printed = np.loadtxt(subprocess.run([exe, str(logf)], capture_output=True, text=True, check=True).stdout.splitlines()[1:],
                         delimiter=",", ndmin=2)
    ok = ~np.isnan(p_py[:, 0])
    if ok.sum() != len(printed):
        return ns, float("inf")
    return ns, float(np.max(np.abs(printed[:, 1:1 + p_py.shape[1]] - p_py[ok])))


MEASURE = """import resource, subprocess, sys, time
t0 = time.perf_counter()
code = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL).returncode
print(time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, code)
"""

WHOLE_LOG = """import sys
from emmae.codegen import FunctionSet
from emmae.fdi import FdiSettings
from emmae.fdi.replay import check_log, read_log, replay, write_outputs
fs, st = FunctionSet(), FdiSettings()
checked = check_log(read_log(sys.argv[1]), st, (fs.aircraft.surface_min, fs.aircraft.surface_max))
fdi, table = replay(checked.rows, fs, st)
write_outputs(sys.argv[2], fdi.names, table, fdi.events, fdi.skipped, fdi.kind,
              extra={"samples": fdi.sample_counts, "log_warnings": checked.warnings})
"""


def measured(cmd):
    """Wall time [s] and peak RSS [MB] of ``cmd`` run alone under a fresh Python parent."""
    out = subprocess.run([sys.executable, "-c", MEASURE, *cmd], capture_output=True, text=True, check=True).stdout
    wall, rss, code = out.split()
    if int(code) != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed")
    return float(wall), int(rss) / 1024


def tiled_log(result, path, n=1_000_000):
    """``result``'s flight log repeated with increasing time until it has ``n`` rows."""
    from emmae.fdi.replay import LOG_COLUMNS, read_log

    one = Path(path).with_name("one.csv")
    result.write_log(one)
    rows = read_log(one)
    span = rows[-1, ROW_T] - rows[0, ROW_T] + result.config.fdi.Ts
    with open(path, "w") as fh:
        fh.write(",".join(LOG_COLUMNS) + "\n")
        for k in range(0, -(-n // len(rows))):
            block = rows[: n - k * len(rows)].copy()
            block[:, ROW_T] += k * span
            fh.write("".join(",".join(map(repr, r)) + "\n" for r in block.tolist()))


def replay_rows(result, before: bool):
    """``emmae replay`` of a 10^6-row log: wall time and peak RSS (module docstring)."""
    import filecmp

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        log = tmp / "million.csv"
        tiled_log(result, log)
        result.write_log(tmp / "short.csv")
        cli = [sys.executable, "-m", "emmae.cli", "replay"]
        measured([*cli, str(tmp / "short.csv"), "--out", str(tmp / "warm")])
        wall, rss = measured([*cli, str(log), "--out", str(tmp / "new")])
        note = "1,000,000 rows, streamed in blocks of 16,384 through the C library"
        if before:
            w0, r0 = measured([sys.executable, "-c", WHOLE_LOG, str(log), str(tmp / "old")])
            same = all(filecmp.cmp(tmp / "old" / f, tmp / "new" / f, shallow=False) for f in ("fdi.csv", "events.json"))
            note += f"; the whole-log path {w0:.1f} s, {r0:.0f} MB; same bytes: {same}"
        row("emmae replay, 10^6-row log", f"{wall:.2f}", "s wall", note, target=(15, "<= 15 s"))
        print(f"{'':44s} {rss:>10.0f} {'MB peak':10s} {'<= 300 MB: ' + ('met' if rss <= 300 else 'NOT met'):22s}")


def row(name, value, unit, note="", target=None):
    """One table row; ``target`` = (limit, text): the issue's speed target for it, met or not."""
    check = ""
    if target is not None:
        limit, text = target
        check = f"{text}: {'met' if float(value) <= limit else 'NOT met'}"
    print(f"{name:44s} {value:>10s} {unit:10s} {check:22s} {note}")


_POOL_FS = None


def _pool_init():
    global _POOL_FS
    _POOL_FS = FunctionSet()


def _pool_run(seed):
    from emmae.sim.runner import run_scenario

    sc = load_scenario("paper-vii")
    sc.config.duration = 70.0
    return run_scenario(sc, seed, functions=_POOL_FS)[2]["false_alarm_time"]


def campaign_rows(fs):
    """Campaign throughput, per-run overhead and metrics-only runs (see the module docstring)."""
    import json
    import logging
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from distributed import Client, LocalCluster

    from emmae.fdi.replay import write_outputs
    from emmae.sim.campaign import campaign_from_dict, read_results, run_campaign
    from emmae.sim.campaign.engine import warm
    from emmae.sim.figures import write_all
    from emmae.sim.runner import run_scenario

    sc = load_scenario("paper-vii")
    sc.config.duration = 70.0
    t0 = time.perf_counter()
    for seed in range(1, 21):
        run_scenario(sc, seed, functions=fs)
    alone = (time.perf_counter() - t0) / 20
    camp = campaign_from_dict({"name": "bench", "base": "paper-vii", "seeds": [1, 20], "duration": 70.0}, "bench")
    walls, tables = {}, {}
    for n in (2, 1):
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client, \
                tempfile.TemporaryDirectory() as tmp:
            client.run(warm)
            run_campaign(camp, Path(tmp) / "warm", client=client, progress=False, summary=False)
            t0 = time.perf_counter()
            run_campaign(camp, Path(tmp) / "c", client=client, progress=False, summary=False)
            walls[n] = time.perf_counter() - t0
            tables[n] = read_results(Path(tmp) / "c").drop_duplicates("run_id")
    cols = ["run_id", "isolation", "declared", "removal", "false_alarm_time"]
    same = tables[1][cols].sort_values("run_id").reset_index(drop=True).equals(
        tables[2][cols].sort_values("run_id").reset_index(drop=True))
    pool = {}
    for n in (2, 1):
        with ProcessPoolExecutor(n, mp_context=get_context("spawn"), initializer=_pool_init) as ex:
            list(ex.map(_pool_run, range(1, n + 1)))
            t0 = time.perf_counter()
            list(ex.map(_pool_run, range(1, 21)))
            pool[n] = time.perf_counter() - t0
    row("campaign, 20 x 70 s runs, 2 workers", f"{walls[2]:.2f}", "s wall",
        f"{walls[1] / walls[2]:.2f}x 1 worker ({walls[1]:.2f} s); same metrics: {same}; two plain processes "
        f"{pool[1] / pool[2]:.2f}x one ({pool[2]:.2f} vs {pool[1]:.2f} s)")
    print(f"{'':44s} {walls[1] / walls[2]:>10.2f} {'x':10s} {'>= 1.7x: ' + ('met' if walls[1] / walls[2] >= 1.7 else 'NOT met'):22s}")
    t1 = tables[1]
    sim = float(t1["sim_time"].mean())
    worker_side = float((t1["wall_time"] - t1["sim_time"]).mean())
    row("campaign worker-side overhead per run", f"{100 * worker_side / sim:.2f}", "% of run",
        f"{worker_side * 1e3:.1f} ms beside run_scenario's {sim:.3f} s (scenario build, rows)", target=(5, "<= 5 %"))
    whole = walls[1] / 20 - sim
    row("campaign overhead per run, 1 worker, all in", f"{100 * whole / sim:.2f}", "% of run",
        f"{walls[1] / 20:.3f} s per run in the campaign vs {sim:.3f} s in run_scenario on the worker "
        f"(scheduling, transfer, results files); {alone:.3f} s per run in this process", target=(5, "<= 5 %"))

    robustness_rows()

    sc8 = load_scenario("paper-viii")
    t0 = time.perf_counter()
    _, r, m = run_scenario(sc8, 1, functions=fs)
    t_metrics = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        _, r, m = run_scenario(sc8, 1, functions=fs)
        out = Path(tmp)
        r.write_timeseries(out / "timeseries.csv")
        write_outputs(out, r.fdi_names, r.fdi_table(), r.events, r.skipped, r.config.fdi_kind)
        (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
        write_all(r, out, sc8.second_stage)
        t_all = time.perf_counter() - t0
    row("paper-viii 300 s, metrics only", f"{t_metrics:.2f}", "s wall",
        f"{t_metrics / t_all:.2f}x the run writing all outputs ({t_all:.2f} s: time series, fdi.csv, events, figures)")
    print(f"{'':44s} {t_metrics / t_all:>10.2f} {'x':10s} {'<= 0.6x: ' + ('met' if t_metrics / t_all <= 0.6 else 'NOT met'):22s}")


def flight_qps(fs) -> list:
    """The main allocator's QPs of paper-viii flown with reconfiguration (Python engine):
    ``(v, failed, prev)`` per step, as :func:`allocation.cases` gives them."""
    from emmae.allocation import ControlAllocator

    recorded, real = [], ControlAllocator.allocate

    def record(self, v, delta_prev=None, lower=None, upper=None, prefer=None):
        if not recorded or recorded[0][0] is self:  # the main allocator, not its healthy twin
            recorded.append((self, np.array(v), dict(self.failed), np.array(delta_prev)))
        return real(self, v, delta_prev, lower, upper, prefer)

    sc = load_scenario("paper-viii")
    sc.config.engine, sc.config.reconfigure = "python", True
    ControlAllocator.allocate = record
    try:
        Simulation(sc.config, fs).run()
    finally:
        ControlAllocator.allocate = real
    return [(v, failed, prev) for _, v, failed, prev in recorded]


def robustness_rows(n_runs: int = 1000, n_python: int = 100):
    """1,000 runs of the robustness campaign on 2 workers, compiled engine; 100 of them on the Python engine."""
    import logging

    from distributed import Client, LocalCluster

    from emmae.sim.campaign import load_campaign, read_results, run_campaign
    from emmae.sim.campaign.engine import warm

    camp = load_campaign("robustness")
    camp.seeds = (1, 1)
    pick = np.unique(np.linspace(0, len(camp.variants) - 1, n_runs).round().astype(int))
    camp.variants = [camp.variants[i] for i in pick]
    sample = copy.copy(camp)
    sample.variants = camp.variants[:: max(1, len(camp.variants) // n_python)][:n_python]
    warmup = copy.copy(camp)
    warmup.variants = camp.variants[:4]
    walls, tables = {}, {}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client, \
            tempfile.TemporaryDirectory() as tmp:
        client.run(warm)
        run_campaign(warmup, Path(tmp) / "warm", client=client, progress=False, summary=False, engine="compiled")
        for name, c, engine in (("compiled", camp, "compiled"), ("python", sample, "python"),
                                ("compiled-sample", sample, "compiled")):
            t0 = time.perf_counter()
            run_campaign(c, Path(tmp) / name, client=client, progress=False, summary=False, engine=engine)
            walls[name] = time.perf_counter() - t0
            tables[name] = read_results(Path(tmp) / name).drop_duplicates(["run_id", "fault_index"])
    cols = ["run_id", "fault_index", "isolation", "declared", "removal", "false_alarm_time", "error"]
    same = tables["python"][cols].sort_values(["run_id", "fault_index"]).reset_index(drop=True).equals(
        tables["compiled-sample"][cols].sort_values(["run_id", "fault_index"]).reset_index(drop=True))
    errors = int(tables["compiled"]["error"].notna().sum())
    row(f"robustness campaign, {len(camp.variants)} runs of 70 s, 2 workers, compiled", f"{walls['compiled']:.1f}",
        "s wall", f"{errors} failed runs; {len(sample.variants)} of them on the Python engine "
        f"{walls['python']:.1f} s ({walls['python'] / walls['compiled-sample']:.1f}x the compiled engine's "
        f"{walls['compiled-sample']:.1f} s), the same metrics: {same}", target=(180, "<= 180 s"))


def main(argv=None):
    ap = argparse.ArgumentParser(description="emmae benchmarks")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--no-campaign", action="store_true", help="skip the campaign rows")
    ap.add_argument("--campaign-only", action="store_true", help="only the campaign rows")
    ap.add_argument("--replay-only", action="store_true", help="only the 10^6-row replay row")
    ap.add_argument("--replay-before", action="store_true",
                    help="also time the whole-log replay path (about 90 s and 1.6 GB)")
    args = ap.parse_args(argv)
    if args.campaign_only:
        print(f"{'what':44s} {'value':>10s} {'unit':10s} {'target':22s} note")
        campaign_rows(FunctionSet())
        return
    n = args.steps
    fs = FunctionSet()
    if args.replay_only:
        print(f"{'what':44s} {'value':>10s} {'unit':10s} {'target':22s} note")
        replay_rows(Simulation(load_scenario("paper-vii").config, fs).run(), args.replay_before)
        return
    st = FdiSettings()
    log = synthetic_log(fs, n + 1)
    y_all = np.column_stack([log[f"y_{m}"] for m in MEASUREMENT])
    u_all = np.column_stack([log[f"cmd_{s}"] for s in log.surfaces])
    y0, Y = y_all[0], y_all[1:]
    U, V = u_all[:-1], log["y_V"][:-1]
    print(f"emmae benchmarks ({n} steps of a closed-loop log, Ts = 0.01 s)")
    print(f"{'what':44s} {'value':>10s} {'unit':10s} {'target':22s} note")

    m = min(n, 300)
    t0 = time.perf_counter()
    ref = numpy_bank(fs, st, y0, Y[:m], U[:m], V[:m])
    t_ref = (time.perf_counter() - t0) / m * 1e6
    row("numpy reference bank (6 EKFs + Bayes)", f"{t_ref:.1f}", "us/step", f"{m} steps")

    bank = FilterBank(fs, st)
    bank.initialize(y0, U[0])
    P = np.zeros((n, 6))
    t0 = time.perf_counter()
    for k in range(n):
        bank.step(Y[k], U[k], V[k])
        P[k] = bank.p
    t_bank = (time.perf_counter() - t0) / n * 1e6
    same = np.max(np.abs(P[:m] - ref))
    row("emmae bank step from Python", f"{t_bank:.2f}", "us/step", f"{t_ref / t_bank:.0f}x numpy (target >= 50x); max |dp| vs numpy {same:.1e}",
        target=(15, "<= 15"))

    rows = np.column_stack([log.t, y_all, log["y_V"], u_all])  # the columns of emmae.fdi.replay.LOG_ROW
    t0 = time.perf_counter()
    p_py = fdi_history(EmmaeFdi(fs, st), rows)
    t_fdi = (time.perf_counter() - t0) / len(rows) * 1e6
    ok = ~np.isnan(p_py[:, 0])
    row("emmae FDI step from Python (bank + logic)", f"{t_fdi:.2f}", "us/step", "EmmaeFdi")

    mm = FilterBank(fs, st, kind="mmae")
    mm.initialize(y0, U[0])
    t0 = time.perf_counter()
    for k in range(n):
        mm.step(Y[k], U[k], V[k])
    t_mm = (time.perf_counter() - t0) / n * 1e6
    row("classical MMAE bank, 16 filters, from Python", f"{t_mm:.2f}", "us/step", f"{t_mm / t_bank:.1f}x the 6-filter EMMAE bank")

    with tempfile.TemporaryDirectory() as tmp:
        lib = Path(tmp) / "lib"
        generate_library(Registry(fs.aircraft), lib, st)
        so = compile_library(lib, Path(tmp) / "libfdi.so")
        t0 = time.perf_counter()
        p_c = fdi_history(CompiledFdi(fs, st, library=so), rows)
        t_cstep = (time.perf_counter() - t0) / len(rows) * 1e6
        row("FDI step on the C library from Python", f"{t_cstep:.2f}", "us/step",
            f"CompiledFdi; max |dp| vs EmmaeFdi {np.max(np.abs(p_c[ok] - p_py[ok])):.1e}")
        t0 = time.perf_counter()
        pc = CompiledFdi(fs, st, library=so).run(rows)
        t_batch = (time.perf_counter() - t0) / len(rows) * 1e6
        row("batch replay, C library, one call", f"{t_batch:.2f}", "us/step",
            f"CompiledFdi.run; max |dp| vs EmmaeFdi {np.max(np.abs(pc[ok] - p_py[ok])):.1e}", target=(4, "<= 4"))
        if shutil.which("make"):
            logf = Path(tmp) / "log.csv"
            log.write_log(logf)
            for arch, label in (("", "portable -O2"), ("-march=native", "-O2 -march=native")):
                ns, dp = c_loop(lib, logf, arch, p_py)
                if ns is None:
                    row(f"C library in a C loop, {label}", "n/a", "", "this compiler cannot build it")
                    continue
                row(f"C library in a C loop, {label}", f"{ns / 1000:.2f}", "us/step",
                    f"replay_example, best of 3 x 20 passes; max |dp| vs EmmaeFdi {dp:.1e} (12 digits printed)",
                    target=(1.7, "<= 1.7"))
            # the libraries of two options at the values that give the default filters' numbers: the
            # rotational-gust states (8-9 states each) with the turbulence meter's filter (in their step,
            # on or off) at gust_rms = 0, and a rate state for each deflection at q_rate = P0_rate = 0
            options = (("gust states", {"gusts": True},
                        FdiSettings(gust_states=True, gust_meter=True, gust_rms=(0.0, 0.0, 0.0)),
                        "gust_states and gust_meter with gust_rms = 0"),
                       ("rate states", {"rates": True}, FdiSettings(rate_states=True, q_rate=0.0, P0_rate=0.0),
                        "rate_states with q_rate = P0_rate = 0"))
            for label, structure, settings, note in options:
                olib = Path(tmp) / f"lib_{label.replace(' ', '_')}"
                generate_library(Registry(fs.aircraft, **structure), olib, settings)
                shutil.copy(logf, olib / "log.csv")
                ns, dp = c_loop(olib, olib / "log.csv", "", p_py)
                if ns is not None:
                    row(f"C library in a C loop, {label}, portable", f"{ns / 1000:.2f}", "us/step",
                        f"{note}; max |dp| vs EmmaeFdi without them {dp:.1e} (12 digits printed)")
            # the float filters (2N + 1 filters) at their defaults, against EmmaeFdi on their functions
            fl_fs, fl_st = FunctionSet(floats=True), FdiSettings(float_filters=True)
            p_fl = fdi_history(EmmaeFdi(fl_fs, fl_st), rows)
            olib = Path(tmp) / "lib_float_filters"
            generate_library(fl_fs.registry, olib, fl_st)
            shutil.copy(logf, olib / "log.csv")
            ns, dp = c_loop(olib, olib / "log.csv", "", p_fl)
            if ns is not None:
                row("C library in a C loop, float filters (11), portable", f"{ns / 1000:.2f}", "us/step",
                    f"float_filters; max |dp| vs EmmaeFdi on their functions {dp:.1e} (12 digits printed)")

    sys.path.insert(0, str(Path(__file__).parent))
    from allocation import cases, compiled_row
    from emmae.allocation import AllocatorSettings, ControlAllocator

    data = cases(3000, 1)
    for command, label in (("estimate", "one QP"), ("healthy", "the default: a second QP while a surface has failed")):
        al = ControlAllocator.from_functions(fs, settings=AllocatorSettings(failed_command=command))
        ts = []
        for v, failed, prev in data:
            al.failed = dict(failed)
            t0 = time.perf_counter()
            al.allocate(v, prev)
            ts.append(time.perf_counter() - t0)
        row(f"allocator, persistent OSQP (median), failed_command = {command!r}", f"{np.median(ts) * 1e6:.1f}",
            "us/solve", f"3000 random cases (0-2 failed surfaces); {label}")

    one_qp = AllocatorSettings(failed_command="estimate")
    c = compiled_row(ControlAllocator.from_functions(fs, settings=one_qp), data)
    row("allocator, compiled step's QP path, random (mean)", f"{c['us']:.2f}", "us/solve",
        f"{len(data)} independent cases in one C call; max error vs BVLS {c['errors'].max():.1e}, "
        f"{int((c['errors'] > 1e-6).sum())} cases > 1e-6; {c['fallbacks']} fallbacks; the Python allocator's "
        f"deflections in {c['same']} of {c['certified']}")
    flight = flight_qps(fs)
    c = compiled_row(ControlAllocator.from_functions(fs, settings=one_qp), flight, reference_every=10)
    row("allocator inside the compiled step (mean)", f"{c['us']:.2f}", "us/solve",
        f"the {len(flight)} QPs of paper-viii with reconfiguration, in order, one C call; max error vs BVLS "
        f"(every 10th) {c['errors'].max():.1e}, {int((c['errors'] > 1e-6).sum())} > 1e-6; {c['fallbacks']} "
        f"fallbacks; the Python allocator's deflections in {c['same']} of {c['certified']}", target=(3, "<= 3"))

    configs = (("python", "auto", "Python engine, EmmaeFdi"), ("python", "c", "Python engine, C library FDI"),
               ("compiled", "auto", "compiled engine (the default)"))
    walls, results = {}, {}
    for _ in range(3):
        for engine, fdi_engine, label in configs:
            sc = load_scenario("paper-vii")
            sc.config.engine, sc.config.fdi_engine = engine, fdi_engine
            t0 = time.perf_counter()
            r = Simulation(sc.config, fs).run()
            walls[label] = min(walls.get(label, math.inf), time.perf_counter() - t0)
            results[label] = r
    ref = results[configs[0][2]]
    for engine, fdi_engine, label in configs:
        r, wall = results[label], walls[label]
        note = f"{300 / wall:.0f}x real time, best of 3"
        if r is not ref:
            same = (np.array_equal(r.data, ref.data, equal_nan=True) and np.array_equal(r.fdi_p, ref.fdi_p)
                    and [(e.t, e.surface, e.kind) for e in r.events] == [(e.t, e.surface, e.kind) for e in ref.events])
            note += f"; the Python engine's numbers bit for bit: {same}"
        if engine == "compiled":
            note += f"; {walls[configs[0][2]] / wall:.1f}x the Python engine (target >= 4x)"
        row(f"paper-vii, 300 s closed loop, {label}", f"{wall:.2f}", "s wall", note,
            target=(0.3, "<= 0.3") if engine == "compiled" else None)
    ratio = walls[configs[0][2]] / walls[configs[2][2]]
    print(f"{'':44s} {ratio:>10.1f} {'x':10s} {'>= 4x: ' + ('met' if ratio >= 4 else 'NOT met'):22s}")
    flight = ref
    replay_rows(flight, args.replay_before)

    if not args.no_campaign:
        campaign_rows(fs)


if __name__ == "__main__":
    main()

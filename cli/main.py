"""The ``emmae`` command line."""
from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np


def _cmd_codegen(args) -> int:
    from emmae.codegen import Registry, compile_shared, generate_c
    from emmae.codegen.generate import library_suffix
    from emmae.models import load_aircraft

    ac = load_aircraft(args.aircraft)
    reg = Registry(ac)
    if args.library:
        from emmae.codegen.library import generate_library

        files = generate_library(reg, args.out)
        print(f"wrote the embeddable FDI library for '{ac.name}' to {args.out}: {', '.join(p.name for p in files)}")
        print(f"build it with: make -C {args.out}")
        return 0
    c_path, h_path = generate_c(reg, args.out)
    print(f"wrote {c_path} and {h_path}: {len(reg.entries)} functions for aircraft '{ac.name}' ({ac.source})")
    if not args.no_compile:
        so = compile_shared(c_path, Path(args.out) / f"lib{ac.name}{library_suffix()}", opt=args.opt)
        print(f"compiled {so}")
    return 0


def _cmd_trim(args) -> int:
    from emmae.models import load_aircraft, trim_straight_level

    ac = load_aircraft(args.aircraft)
    t = trim_straight_level(ac, V=args.speed, altitude=args.altitude)
    print(f"aircraft {ac.name}: straight-level trim at V = {t.V:g} m/s")
    print(f"  alpha    = {np.degrees(t.alpha):8.4f} deg")
    print(f"  elevator = {np.degrees(t.elevator):8.4f} deg (de1 = de2)")
    print(f"  thrust   = {t.thrust:8.3f} N (throttle {t.throttle:.3f})")
    return 0


def _functions(aircraft):
    from emmae.codegen import FunctionSet

    return FunctionSet(aircraft)


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def _cmd_simulate(args) -> int:
    import json

    from emmae.fdi.replay import write_outputs
    from emmae.sim.figures import write_all

    from emmae.sim.runner import run_scenario

    sc, r, m = run_scenario(args.scenario, args.seed, progress=not args.no_progress, aircraft=args.aircraft,
                            fdi_engine=args.fdi_engine)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    r.write_timeseries(out / "timeseries.csv")
    if r.fdi_p is not None:
        write_outputs(out, r.fdi_names, r.fdi_table(), r.events, r.skipped, r.config.fdi_kind,
                      extra={"scenario": sc.name, "seed": r.config.seed})
    (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    figs = [] if args.no_figures else write_all(r, out, sc.second_stage)
    print(f"scenario {sc.name}: {sc.description}")
    if r.stopped:
        print(f"  run stopped early: {r.stopped}")
    for f in m.get("faults", []):
        iso = f["isolation_filtered"] if sc.second_stage else f["isolation"]
        print(f"  {f['surface']:4s} {f['kind']:12s} {f['start']:6.1f}-{f['end'] or 0:6.1f} s: "
              f"detected {_fmt(f['detection'])} s, isolated {_fmt(iso)} s, removed {_fmt(f['removal'])} s")
    if "false_alarm_time" in m:
        print(f"  false-alarm time {m['false_alarm_time']:.2f} s, {m['declarations']} declarations")
    print(f"wrote {out}/timeseries.csv, fdi.csv, events.json, metrics.json and {len(figs)} figures")
    return 0


def _cmd_scenarios(args) -> int:
    from emmae.sim.scenario import builtin_scenarios, load_scenario

    for name in builtin_scenarios():
        print(f"{name:28s} {load_scenario(name).description}")
    return 0


def _cmd_replay(args) -> int:
    from emmae.fdi import FdiSettings
    from emmae.fdi.replay import read_log, replay, write_outputs

    st = FdiSettings(Ts=args.Ts)
    st.supervisor.enabled = args.supervisor
    fdi, table = replay(read_log(args.log), _functions(args.aircraft), st, args.kind)
    write_outputs(args.out, fdi.bank.names, table, fdi.events, fdi.skipped, fdi.kind)
    print(f"replayed {len(table)} samples ({fdi.skipped} skipped): {len(fdi.events)} events; wrote {args.out}/fdi.csv, events.json")
    return 0


def _cmd_table(args) -> int:
    from emmae.sim.report import comparison_table, update_readme

    try:
        text = comparison_table(jobs=args.jobs, out=args.campaign_dir)
    except _campaign_errors() as exc:
        print(f"emmae: {exc}", file=sys.stderr)
        return 2
    print(text)
    if args.update_readme:
        update_readme(args.update_readme, text)
        print(f"updated {args.update_readme}")
    return 0


def _cmd_golden(args) -> int:
    import json

    from emmae.sim.runner import run_scenario

    _, _, m = run_scenario(args.scenario)
    text = json.dumps(m, indent=2, sort_keys=True) + "\n"
    if args.write:
        Path(args.write).write_text(text)
        print(f"wrote {args.write}")
    else:
        print(text)
    return 0


def _campaign_errors():
    from emmae.sim.errors import CampaignError, CampaignFileError

    return CampaignError, CampaignFileError


def _cmd_campaign(args) -> int:
    try:
        return _campaign(args)
    except _campaign_errors() as exc:
        print(f"emmae: {exc}", file=sys.stderr)
        return 2


def _campaign(args) -> int:
    from emmae.sim.campaign import load_campaign, run_campaign, write_summary
    from emmae.sim.errors import CampaignError

    if args.spec == "summarize":
        if args.dir is None:
            raise CampaignError("campaign summarize: give the campaign directory (emmae campaign summarize DIR)")
        s = write_summary(args.dir)
        print(f"{args.dir}: {s['runs']} runs ({s['failed']} failed); wrote summary.md, summary.json"
              + (f" and {', '.join(s['figures'])}" if s["figures"] else ""))
        return 0
    if args.dir is not None:
        raise CampaignError(f"campaign {args.spec}: unexpected argument {args.dir!r} (the output goes to --out DIR)")
    camp = load_campaign(args.spec)
    if args.dry_run:
        print(f"campaign {camp.name}: {camp.n_runs} runs ({len(camp.variants)} variants x "
              f"{camp.seeds[1] - camp.seeds[0] + 1} seeds {camp.seeds[0]}-{camp.seeds[1]})")
        for run in itertools.islice(camp.runs(), args.show):
            print(f"  {run.run_id}  seed {run.seed:3d}  {Path(run.base).stem}  "
                  + "  ".join(f"{k}={v}" for k, v in run.values.items()))
        if camp.n_runs > args.show:
            print(f"  ... and {camp.n_runs - args.show} more")
        return 0
    if args.out is None:
        raise CampaignError(f"campaign {args.spec}: --out DIR is required")
    if args.workers is not None and args.workers < 1:
        raise CampaignError(f"--workers must be >= 1, got {args.workers}")
    o = run_campaign(camp, args.out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                     keep_logs=args.keep_logs, progress=False if args.no_progress else None)
    print(f"campaign {camp.name}: {o.flown} runs flown in {o.wall:.1f} s, {o.skipped} done before, "
          f"{o.failed} failed; results in {o.out}/results.parquet, results.csv, summary.md")
    if o.interrupted:
        print(f"interrupted: {o.skipped + o.flown} of {o.total} runs kept; continue with --resume", file=sys.stderr)
        return 130
    return 0


def _cmd_campaigns(args) -> int:
    from emmae.sim.campaign import builtin_campaigns, load_campaign

    for name in builtin_campaigns():
        c = load_campaign(name)
        print(f"{name:14s} {c.n_runs:6d} runs  {c.description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="emmae", description="EMMAE actuator fault detection, isolation and reconfiguration")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("codegen", help="generate (and compile) the C code of an aircraft")
    c.add_argument("--aircraft", default=None, help="built-in name or TOML file (default: paper_uav)")
    c.add_argument("--out", default="emmae_generated", help="output directory")
    c.add_argument("--no-compile", action="store_true", help="write the C sources only")
    c.add_argument("--opt", default="-O2", help="optimization flag for the compiler")
    c.add_argument("--library", action="store_true", help="write the embeddable C FDI library instead")
    c.set_defaults(func=_cmd_codegen)

    t = sub.add_parser("trim", help="straight-level trim of an aircraft")
    t.add_argument("--aircraft", default=None)
    t.add_argument("--speed", type=float, default=30.0, help="airspeed [m/s]")
    t.add_argument("--altitude", type=float, default=100.0, help="altitude [m]")
    t.set_defaults(func=_cmd_trim)

    s = sub.add_parser("simulate", help="fly a scenario closed loop with the FDI")
    s.add_argument("scenario", nargs="?", default="paper-vii", help="built-in name (emmae scenarios) or TOML file")
    s.add_argument("--seed", type=int, default=None)
    s.add_argument("--out", default="emmae_out")
    s.add_argument("--aircraft", default=None)
    s.add_argument("--no-figures", action="store_true")
    s.add_argument("--no-progress", action="store_true")
    s.add_argument("--fdi-engine", choices=("auto", "c", "python"), default="auto",
                   help="FDI implementation: the compiled C library or the Python EmmaeFdi (same numbers)")
    s.set_defaults(func=_cmd_simulate)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=_cmd_scenarios)

    s = sub.add_parser("replay", help="run the FDI offline on a recorded flight log")
    s.add_argument("log", help="CSV with t, p, q, r, alpha, beta, V, da1, da2, de1, de2, dr (SI, rad)")
    s.add_argument("--out", default="emmae_replay")
    s.add_argument("--aircraft", default=None)
    s.add_argument("--kind", choices=("emmae", "mmae"), default="emmae")
    s.add_argument("--Ts", type=float, default=0.01, help="nominal sampling period [s]")
    s.add_argument("--supervisor", action="store_true", help="run the supervisor logic (excitation cannot be applied offline)")
    s.set_defaults(func=_cmd_replay)

    s = sub.add_parser("table", help="fly the paper scenarios over 20 seeds and print the paper-vs-emmae table")
    s.add_argument("--update-readme", default=None, metavar="README", help="replace the table in this file")
    s.add_argument("--jobs", type=int, default=2, help="worker processes of the paper-seeds campaign")
    s.add_argument("--campaign-dir", default=None, metavar="DIR",
                   help="keep the paper-seeds runs in DIR (resumed if it holds some); default: a temporary directory")
    s.set_defaults(func=_cmd_table)

    s = sub.add_parser("golden", help="metrics of a golden scenario (to update tests/golden deliberately)")
    s.add_argument("scenario", nargs="?", default="golden-short")
    s.add_argument("--write", default=None, metavar="JSON")
    s.set_defaults(func=_cmd_golden)

    s = sub.add_parser("campaign", help="fly many runs on Dask and summarize them (emmae campaign summarize DIR rebuilds a summary)")
    s.add_argument("spec", help="built-in campaign (emmae campaigns), a campaign TOML file, or 'summarize'")
    s.add_argument("dir", nargs="?", default=None, help="with 'summarize': the campaign directory")
    s.add_argument("--out", default=None, metavar="DIR", help="output directory (results, summary, figures)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, help="local worker processes (default: the machine's cores)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS", help="a running dask scheduler, tcp://HOST:PORT")
    s.add_argument("--resume", action="store_true", help="keep DIR's results and fly only the missing runs")
    s.add_argument("--keep-logs", action="store_true", help="write each run's time series, FDI outputs and events to DIR/runs/")
    s.add_argument("--dry-run", action="store_true", help="print the number of runs and the first variants")
    s.add_argument("--show", type=int, default=10, help="variants printed by --dry-run")
    s.add_argument("--no-progress", action="store_true")
    s.set_defaults(func=_cmd_campaign)

    s = sub.add_parser("campaigns", help="list the built-in campaigns")
    s.set_defaults(func=_cmd_campaigns)
    return p


def main(argv=None) -> int:
    from emmae.fdi import LogFormatError
    from emmae.models import AircraftFileError
    from emmae.sim import ScenarioFileError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (AircraftFileError, ScenarioFileError, LogFormatError) as exc:
        print(f"emmae: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

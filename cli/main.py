"""The ``emmae`` command line."""
from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

from emmae.models.errors import ConfigurationError, EmmaeError

#: emmae.sim.simulation.ENGINES, without importing the simulation to build the parser (a test compares them)
_ENGINES = ("auto", "python", "compiled")


class UsageError(ConfigurationError):
    """A command-line argument that cannot work (checked before any work starts)."""


def _out_dir(path, inputs=()) -> Path:
    """``--out``: a directory (created if missing), never an existing file nor the directory of an
    input (whose fdi.csv and events.json, a simulation's or the input itself, it would write over)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {path}: exists and is not a directory")
    for f in inputs:
        f = Path(f)
        if f.exists() and f.resolve().parent == out.resolve():
            raise UsageError(f"--out {path}: is the directory of the input {f}; its fdi.csv and events.json "
                             "would write over the input or the files next to it: give another directory")
    return out


def _number(text: str, convert, ok, rule: str):
    """An argparse value: ``convert(text)`` that passes ``ok`` (``rule`` says what it must be)."""
    try:
        v = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {'a whole number' if convert is int else 'a number'}, "
                                          f"got {text!r}") from None
    if not ok(v):
        raise argparse.ArgumentTypeError(f"must be {rule}, got {text}")
    return v


def _nonnegative_int(text: str) -> int:
    return _number(text, int, lambda v: v >= 0, ">= 0")


def _positive_int(text: str) -> int:
    return _number(text, int, lambda v: v >= 1, ">= 1")


def _positive_float(text: str) -> float:
    return _number(text, float, lambda v: 0 < v < float("inf"), "positive and finite")


def _dpi(text: str) -> float:
    return _number(text, float, lambda v: 0 < v <= 1200, "positive and at most 1200 (a figure of 30,000 pixels)")


def _nonnegative_float(text: str) -> float:
    return _number(text, float, lambda v: 0 <= v < float("inf"), ">= 0 and finite")


def _cmd_codegen(args) -> int:
    from emmae.codegen import Registry, compile_shared, generate_c
    from emmae.codegen.generate import library_suffix
    from emmae.models import load_aircraft

    _out_dir(args.out)
    ac = load_aircraft(args.aircraft)
    reg = Registry(ac, measurement=args.measurement, gusts=args.gust_states, rates=args.rate_states,
                   floats=args.float_filters)
    if args.library:
        from emmae.codegen.library import generate_library

        files = generate_library(reg, args.out, kind=args.kind)
        print(f"wrote the embeddable FDI library for '{ac.name}' to {args.out}: {', '.join(p.name for p in files)}")
        print(f"build it with: make -C {args.out}")
        return 0
    c_path, h_path = generate_c(reg, args.out)
    print(f"wrote {c_path} and {h_path}: {len(reg.entries)} functions for aircraft '{ac.name}' ({ac.source})")
    if not args.no_compile:
        so = compile_shared(c_path, Path(args.out) / f"lib{reg.model_name}{library_suffix()}", opt=args.opt)
        print(f"compiled {so}")
    return 0


def _cmd_export_jsbsim(args) -> int:
    from emmae.models import load_aircraft
    from emmae.models.jsbsim_export import export_jsbsim

    ac = load_aircraft(args.aircraft)
    path = export_jsbsim(ac, args.out)
    print(f"wrote {path}: JSBSim aircraft '{ac.name}' from {ac.source}")
    if not args.no_check:
        from emmae.sim.jsbsim_plant import load_fdm

        load_fdm(args.out, ac.name)  # a typed error (exit code 2) when JSBSim is missing or refuses the file
        print(f"JSBSim loads it: jsbsim.FGFDMExec('{args.out}').load_model('{ac.name}')")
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


def _functions(aircraft, **structure):
    from emmae.codegen import FunctionSet

    return FunctionSet(aircraft, **structure)


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.2f}"


#: The fault-free circuit with the supervisor and without it (Fig. 13 draws both).
NOFAULT_PAIR = {"paper-viii-nofault": "paper-viii-nofault-nosup", "paper-viii-nofault-nosup": "paper-viii-nofault"}


def _cmd_simulate(args) -> int:
    import json

    from emmae.fdi.replay import write_outputs
    from emmae.sim.figures import write_all

    from emmae.sim.runner import run_scenario

    out = _out_dir(args.out)
    progress = not args.no_progress and sys.stderr.isatty()
    sc, r, m = run_scenario(args.scenario, args.seed, progress=progress, aircraft=args.aircraft,
                            fdi_engine=args.fdi_engine, engine=args.engine)
    out.mkdir(parents=True, exist_ok=True)
    r.write_timeseries(out / "timeseries.csv")
    r.write_parquet(out / "timeseries.parquet")
    if args.log:
        r.write_log(out / "log.csv")
    if r.fdi_p is not None:
        write_outputs(out, r.fdi_names, r.fdi_table(), r.events, r.skipped, r.config.fdi_kind,
                      extra={"scenario": sc.name, "seed": r.config.seed}, row=r.history.log_row)
    (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    pair = None
    if sc.name in NOFAULT_PAIR and not args.no_figures:  # Fig. 13 compares the two
        other = NOFAULT_PAIR[sc.name]
        _, r2, _ = run_scenario(other, r.config.seed, aircraft=args.aircraft, fdi_engine=args.fdi_engine,
                                engine=args.engine)
        pair = (r2, r) if sc.name == "paper-viii-nofault" else (r, r2)
    figs = [] if args.no_figures else write_all(r, out, sc.second_stage, scenario=sc.name, fmt=args.format,
                                                 dpi=args.dpi, nofault_pair=pair)
    print(f"scenario {sc.name}: {sc.description}")
    if sc.config.plant != "emmae":
        print(f"  truth plant: {sc.config.plant}"
              + (" in its own turbulence" if sc.config.turbulence_model == "jsbsim" else ""))
    if r.stopped:
        print(f"  run stopped early: {r.stopped}")
    for f in m.get("faults", []):
        iso = f["isolation_filtered"] if sc.second_stage else f["isolation"]
        print(f"  {f['surface']:4s} {f['kind']:12s} {f['start']:6.1f}-{f['end'] or 0:6.1f} s: "
              f"detected {_fmt(f['detection'])} s, isolated {_fmt(iso)} s, removed {_fmt(f['removal'])} s")
    if "false_alarm_time" in m:
        print(f"  false-alarm time {m['false_alarm_time']:.2f} s, {m['declarations']} declarations")
    print(f"wrote {out}/timeseries.csv (and .parquet), fdi.csv, events.json, metrics.json"
          f"{', log.csv' if args.log else ''} and {len(figs)} figures")
    return 0


def _cmd_scenarios(args) -> int:
    from emmae.sim.scenario import builtin_scenarios, load_scenario

    for name in builtin_scenarios():
        print(f"{name:28s} {load_scenario(name).description}")
    return 0


def _is_flight_log(args) -> bool:
    """A PX4 or ArduPilot log (by its suffix, or a map given) rather than a CSV log."""
    from emmae.fdi.logs import FORMATS

    return args.map is not None or Path(args.log).suffix.lower() in {suffix for _, suffix in FORMATS.values()}


def _log_rows(args, Ts: float, surfaces, measurement):
    """Rows of a PX4 or ArduPilot log through ``--map`` on the time base of ``Ts`` [s], and their time unit."""
    from emmae.fdi.logs import read_flight_log

    if args.map is None:
        raise UsageError(f"{args.log}: a PX4 or ArduPilot log needs --map (px4, ardupilot or a map file)")
    if args.time_unit != "s":
        raise UsageError(f"--time-unit {args.time_unit}: applies to CSV logs; the map gives the time unit of {args.log}")
    return read_flight_log(args.log, args.map, Ts, surfaces, measurement), "s"


def _cmd_log_convert(args) -> int:
    from emmae.fdi.logs import read_flight_log
    from emmae.sim.simulation import write_log_rows

    out, log = Path(args.out), Path(args.log)
    if out.is_dir():
        raise UsageError(f"--out {args.out}: is a directory (give the CSV file to write)")
    if out.exists() and log.exists() and out.resolve() == log.resolve():
        raise UsageError(f"--out {args.out}: would write over the input {args.log}")
    if not out.parent.is_dir():
        raise UsageError(f"--out {args.out}: no directory {out.parent}")
    from emmae.codegen.tables import row_layout
    from emmae.models import MEASUREMENT_SETS, load_aircraft

    surfaces, measurement = load_aircraft(args.aircraft).surface_layout, MEASUREMENT_SETS[args.measurement]
    rows = read_flight_log(log, args.map, args.Ts, surfaces, measurement)
    write_log_rows(out, rows, row_layout(surfaces, measurement))
    print(f"wrote {out}: {len(rows)} rows at Ts = {args.Ts:g} s from {rows[0, 0]:g} s to {rows[-1, 0]:g} s")
    return 0


def _cmd_replay(args) -> int:
    from emmae.codegen.fdi_settings import FDI_PRESETS, structure
    from emmae.fdi.replay import blocks_of, read_log_blocks, replay_log

    _out_dir(args.out, inputs=[args.log])
    st = FDI_PRESETS[args.preset]()
    st.Ts = args.Ts
    st.supervisor.enabled = args.supervisor
    if args.Rv is not None:
        st.Rv = tuple(args.Rv)
    if args.q_delta is not None:
        st.q_delta = args.q_delta
    if args.q_isolated is not None:
        st.q_isolated = args.q_isolated
    if args.servo_model is not None:
        st.servo_model = args.servo_model == "on"
    if args.mixing_rate is not None:
        st.mixing_rate = args.mixing_rate
    if args.first_confirm is not None:
        st.first_confirm = args.first_confirm
    if args.gust_states:
        st.gust_states = True
    if args.gust_meter:
        st.gust_states = st.gust_meter = True
    if args.rate_states:
        st.rate_states = True
    if args.float_filters:
        st.float_filters = True
    st.validate()
    fs = _functions(args.aircraft, **structure(st))
    if _is_flight_log(args):  # a reader of a whole rows array (LOG_COLUMNS) feeds the same blocks
        rows, time_unit = _log_rows(args, st.Ts, fs.registry.surfaces, fs.registry.output)
        blocks = blocks_of(rows, args.block_rows)
    else:
        blocks, time_unit = read_log_blocks(args.log, args.block_rows, fs.registry.row), args.time_unit
    r = replay_log(blocks, args.out, fs, st, args.kind, limits=(fs.aircraft.surface_min, fs.aircraft.surface_max),
                   time_unit=time_unit, row=fs.registry.row)
    fdi = r.fdi
    for w in r.warnings:
        print(f"emmae: warning: {w}", file=sys.stderr)
    print(f"replayed {r.rows} rows: {r.processed} processed, {fdi.skipped} skipped; {len(fdi.events)} events")
    for text, n in fdi.sample_counts.items():
        print(f"  {n:8d}  {text}")
    print(f"wrote {args.out}/fdi.csv, events.json")
    return 0


def _cmd_table(args) -> int:
    from emmae.sim.report import (ENVELOPE_COLUMNS, comparison_table, envelope_table, plants_comparison,
                                  update_block, update_readme)

    if sum([args.plants, args.envelope is not None, args.vtail]) > 1:
        raise UsageError("--plants, --envelope and --vtail: give one of them")
    if args.vtail:  # the paper scenarios on the V-tail beside the paper aircraft
        from emmae.sim.report import vtail_comparison

        text = vtail_comparison(jobs=args.jobs, out=args.campaign_dir, paper_out=args.paper_dir)
        print(text)
        if args.update_readme:
            update_block(args.update_readme, "vtail", text)
            print(f"updated {args.update_readme}")
        return 0
    if args.plants:  # the plants campaign: emmae's plant and JSBSim side by side
        text = plants_comparison(jobs=args.jobs, out=args.campaign_dir)
        print(text)
        if args.update_readme:
            update_block(args.update_readme, "plants", text)
            print(f"updated {args.update_readme}")
        return 0
    if args.envelope is not None:
        from emmae.sim.campaign.summary import read_results

        text = envelope_table(read_results(args.envelope, columns=ENVELOPE_COLUMNS))
        print(text)
        if args.update_readme:
            update_block(args.update_readme, "envelope", text)
            print(f"updated {args.update_readme}")
        return 0
    text = comparison_table(jobs=args.jobs, out=args.campaign_dir)  # campaign errors reach main's handler
    print(text)
    if args.update_readme:
        update_readme(args.update_readme, text)
        print(f"updated {args.update_readme}")
    return 0


def _cmd_settings(args) -> int:
    from emmae.codegen.fdi_settings import settings_markdown
    from emmae.sim.report import update_block

    text = settings_markdown()
    print(text)
    if args.update_readme:
        update_block(args.update_readme, "settings", text)
        print(f"updated {args.update_readme}")
    return 0


def _cmd_golden(args) -> int:
    import json

    from emmae.sim.runner import golden_record

    text = json.dumps(golden_record(args.scenario), indent=2, sort_keys=True) + "\n"
    if args.write:
        Path(args.write).write_text(text)
        print(f"wrote {args.write}")
    else:
        print(text)
    return 0


def _cmd_campaign(args) -> int:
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
    if args.seeds is not None:
        first, last = args.seeds
        if first > last:
            raise CampaignError(f"--seeds {first} {last}: out of order (first > last)")
        camp.seeds = (first, last)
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
                     keep_logs=args.keep_logs, progress=False if args.no_progress else None, engine=args.engine)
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
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = argparse.ArgumentParser(prog="emmae", description="EMMAE actuator fault detection, isolation and reconfiguration",
                                formatter_class=fmt)
    p.add_argument("--version", action="version", version=f"emmae {_version()}")
    sub = p.add_subparsers(dest="command", required=True)
    _add = sub.add_parser

    def add_parser(name, **kw):
        return _add(name, formatter_class=fmt, **kw)

    sub.add_parser = add_parser

    c = sub.add_parser("codegen", help="generate (and compile) the C code of an aircraft")
    c.add_argument("--aircraft", default=None, help="built-in name or TOML file (None: paper_uav)")
    c.add_argument("--out", default="emmae_generated", help="output directory")
    c.add_argument("--no-compile", action="store_true", help="write the C sources only")
    c.add_argument("--opt", default="-O2", help="optimization flag for the compiler")
    c.add_argument("--library", action="store_true", help="write the embeddable C FDI library instead")
    c.add_argument("--kind", choices=("emmae", "mmae"), default="emmae", help="bank of the C library (with --library)")
    c.add_argument("--measurement", choices=("paper", "vaneless"), default="paper",
                   help="the filters' measurement set: p q r alpha beta (the paper's), or p q r ay az (model "
                        "<aircraft>_vaneless)")
    c.add_argument("--gust-states", action="store_true",
                   help="filters that also estimate the rotational gusts (model <aircraft>[_<set>]_gusts; their RMS "
                        "is the gust_rms setting)")
    c.add_argument("--rate-states", action="store_true",
                   help="a rate state for each estimated deflection (model <aircraft>[_<set>][_gusts]_rates; its "
                        "process noise is the q_rate setting)")
    c.add_argument("--float-filters", action="store_true",
                   help="a float filter (with a rate state) beside each surface's lock filter, 2N + 1 filters (model "
                        "<aircraft>[_<set>][_gusts]_floats; not with --rate-states)")
    c.set_defaults(func=_cmd_codegen)

    s = sub.add_parser("export", help="write an aircraft in another tool's format (emmae export jsbsim)")
    esub = s.add_subparsers(dest="export_format", required=True)
    s = esub.add_parser("jsbsim", formatter_class=fmt, help="a JSBSim aircraft definition (DIR/aircraft/NAME/NAME.xml)")
    s.add_argument("--aircraft", default=None, help="built-in name or TOML file (None: paper_uav)")
    s.add_argument("--out", default="emmae_jsbsim", metavar="DIR", help="JSBSim root directory to write into")
    s.add_argument("--no-check", action="store_true", help="do not load the file into JSBSim to check it")
    s.set_defaults(func=_cmd_export_jsbsim)

    t = sub.add_parser("trim", help="straight-level trim of an aircraft")
    t.add_argument("--aircraft", default=None, help="built-in name or TOML file (None: paper_uav)")
    t.add_argument("--speed", type=_positive_float, default=30.0, help="airspeed [m/s]")
    t.add_argument("--altitude", type=float, default=100.0, help="altitude [m]")
    t.set_defaults(func=_cmd_trim)

    s = sub.add_parser("simulate", help="fly a scenario closed loop with the FDI")
    s.add_argument("scenario", nargs="?", default="paper-vii", help="built-in name (emmae scenarios) or TOML file")
    s.add_argument("--seed", type=_nonnegative_int, default=None, help="noise seed (None: the scenario's)")
    s.add_argument("--out", default="emmae_out", help="output directory (created)")
    s.add_argument("--aircraft", default=None, help="built-in name or TOML file (None: paper_uav, or the scenario's)")
    s.add_argument("--no-figures", action="store_true", help="write no figures")
    s.add_argument("--format", choices=("png", "pdf", "svg"), default="png", help="figure file format")
    s.add_argument("--dpi", type=_dpi, default=150, help="figure resolution (150 to 1200; below 150 is 150)")
    s.add_argument("--log", action="store_true", help="also write log.csv, the flight log emmae replay reads")
    s.add_argument("--no-progress", action="store_true", help="no progress bar (there is none when stderr is not a terminal)")
    s.add_argument("--fdi-engine", choices=("auto", "c", "python"), default="auto",
                   help="FDI binding: auto and python, EmmaeFdi; c, the C library (the same generated step and numbers)")
    s.add_argument("--engine", choices=_ENGINES, default=None,
                   help="closed-loop engine: python, the reference loop; compiled, the whole step in C (the same "
                        "numbers); auto, compiled where it can (default: the scenario's, auto)")
    s.set_defaults(func=_cmd_simulate)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=_cmd_scenarios)

    s = sub.add_parser("replay", help="run the FDI offline on a recorded flight log")
    s.add_argument("log", help="CSV with t, p, q, r, alpha, beta, V and the aircraft's surfaces "
                   "(paper_uav: da1, da2, de1, de2, dr; SI, rad); "
                               "or a PX4 .ulg or ArduPilot .bin log with --map")
    s.add_argument("--out", default="emmae_replay", help="output directory (created; never the log's own)")
    s.add_argument("--aircraft", default=None, help="built-in name or TOML file (None: paper_uav)")
    s.add_argument("--kind", choices=("emmae", "mmae"), default="emmae", help="filter bank")
    s.add_argument("--Ts", type=_positive_float, default=0.01, help="nominal sampling period [s]")
    s.add_argument("--time-unit", choices=("s", "ms", "us"), default="s", help="unit of the log's t column")
    s.add_argument("--supervisor", action="store_true", help="run the supervisor logic (excitation cannot be applied offline)")
    s.add_argument("--preset", choices=("default", "paper", "vaneless"), default="default",
                   help="FDI settings to start from: emmae's defaults, the paper's configuration, or the defaults "
                        "with the vane-less measurement set (the log's columns p q r ay az instead of p q r alpha beta)")
    s.add_argument("--Rv", type=_positive_float, nargs=5, default=None, metavar=("P", "Q", "R", "Y4", "Y5"),
                   help="measurement noise variances of your sensors [rad^2/s^2 x 3, then rad^2 x 2 for alpha beta "
                        "or m^2/s^4 x 2 for ay az] (None: the preset's)")
    s.add_argument("--q-delta", type=_positive_float, default=None, metavar="Q",
                   help="process noise intensity of the estimated deflections [rad^2/s] (None: the preset's; "
                        "1e-4 by default; 1e-3 follows floating surfaces)")
    s.add_argument("--q-isolated", type=_nonnegative_float, default=None, metavar="Q",
                   help="process noise intensity of a declared fault's deflection in its own filter [rad^2/s] "
                        "(None: the preset's; 0 keeps q-delta, the paper's)")
    s.add_argument("--servo-model", choices=("on", "off"), default=None,
                   help="the filters take the healthy surfaces' deflections from a model of the aircraft file's "
                        "servos driven by the log's surface columns (on: the columns are commands) or the columns "
                        "themselves (off: the paper's, or measured deflections) (None: the preset's, on by default)")
    s.add_argument("--mixing-rate", type=_nonnegative_float, default=None, metavar="R",
                   help="mixing of the filters' state means, as the IMM estimator's [1/s] (None: the preset's, "
                        "0 by default and the paper's, which keeps the filters apart)")
    s.add_argument("--first-confirm", type=_nonnegative_float, default=None, metavar="S",
                   help="time a declared fault's own filter must dominate before it becomes the first fault of "
                        "Sec. X [s] (None: the preset's, 0.5 by default; 0 at its declaration, the paper's)")
    s.add_argument("--gust-states", action="store_true",
                   help="filters that also estimate the rotational gusts, at the preset's gust_rms (severe "
                        "turbulence by default; README, Rotational gusts and the FDI)")
    s.add_argument("--gust-meter", action="store_true",
                   help="the gust states (implies --gust-states) at the preset's gust_rms times the level a "
                        "turbulence meter measures in the log (gust_meter)")
    s.add_argument("--rate-states", action="store_true",
                   help="a rate state for each estimated deflection, at the preset's q_rate (README, Diagnosis "
                        "beyond the paper)")
    s.add_argument("--float-filters", action="store_true",
                   help="a float filter beside each surface's lock filter, at the preset's q_float and "
                        "q_float_isolated (README, Diagnosis beyond the paper; not with --rate-states)")
    s.add_argument("--map", default=None, metavar="MAP",
                   help="log map of a PX4 .ulg or ArduPilot .bin log: px4, ardupilot or a map file (TOML)")
    s.add_argument("--block-rows", type=_positive_int, default=16384,
                   help="rows read, checked, replayed and written at a time (the memory a replay needs)")
    s.set_defaults(func=_cmd_replay)

    s = sub.add_parser("log", help="flight-log tools (emmae log convert FLIGHT --map MAP --out log.csv)")
    lsub = s.add_subparsers(dest="log_command", required=True)
    s = lsub.add_parser("convert", formatter_class=fmt, help="a PX4 .ulg or ArduPilot .bin log as the CSV emmae replay reads")
    s.add_argument("log", help="PX4 ULog (.ulg) or ArduPilot DataFlash (.bin) file")
    s.add_argument("--map", required=True, metavar="MAP", help="log map: px4, ardupilot or a map file (TOML)")
    s.add_argument("--out", required=True, metavar="CSV", help="CSV file to write (never the input)")
    s.add_argument("--Ts", type=_positive_float, default=0.01, help="step of the time base [s] (the FDI's rate)")
    s.add_argument("--aircraft", default=None, help="built-in name or TOML file whose surfaces the map names "
                   "(None: paper_uav)")
    s.add_argument("--measurement", choices=("paper", "vaneless"), default="paper",
                   help="the FDI's measurement set: the log's p q r alpha beta, or p q r ay az (accelerometers)")
    s.set_defaults(func=_cmd_log_convert)

    s = sub.add_parser("table", help="fly the paper scenarios over 20 seeds and print the paper-vs-emmae table")
    s.add_argument("--update-readme", default=None, metavar="README", help="replace the table in this file")
    s.add_argument("--jobs", type=_positive_int, default=2, help="worker processes of the paper-seeds campaign")
    s.add_argument("--campaign-dir", default=None, metavar="DIR",
                   help="keep the paper-seeds runs in DIR (resumed if it holds some); default: a temporary directory")
    s.add_argument("--plants", action="store_true",
                   help="fly the plants campaign instead (the paper scenarios on emmae's plant and on JSBSim) and "
                        "print their side-by-side table (its README block: plants)")
    s.add_argument("--envelope", default=None, metavar="DIR",
                   help="instead: the control envelope table from the results of `emmae campaign control --out DIR`")
    s.add_argument("--vtail", action="store_true",
                   help="fly the vtail-seeds campaign (in --campaign-dir) and paper-seeds (in --paper-dir) instead and "
                        "print the V-tail beside the paper aircraft (its README block: vtail)")
    s.add_argument("--paper-dir", default=None, metavar="DIR",
                   help="with --vtail: keep (or resume) the paper-seeds runs in DIR")
    s.set_defaults(func=_cmd_table)

    s = sub.add_parser("settings", help="list every FDI setting: scenario key, default, unit, range, paper reference")
    s.add_argument("--update-readme", default=None, metavar="README", help="replace the settings table in this file")
    s.set_defaults(func=_cmd_settings)

    s = sub.add_parser("golden", help="metrics of a golden scenario (to update tests/golden deliberately)")
    s.add_argument("scenario", nargs="?", default="golden-short", help="built-in name or TOML file")
    s.add_argument("--write", default=None, metavar="JSON", help="write the record to this file (None: print it)")
    s.set_defaults(func=_cmd_golden)

    s = sub.add_parser("campaign", help="fly many runs on Dask and summarize them (emmae campaign summarize DIR rebuilds a summary)")
    s.add_argument("spec", help="built-in campaign (emmae campaigns), a campaign TOML file, or 'summarize'")
    s.add_argument("dir", nargs="?", default=None, help="with 'summarize': the campaign directory")
    s.add_argument("--out", default=None, metavar="DIR", help="output directory (results, summary, figures)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--workers", type=_positive_int, default=None, help="local worker processes (None: the machine's cores)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS", help="a running dask scheduler, tcp://HOST:PORT")
    s.add_argument("--seeds", type=_nonnegative_int, nargs=2, default=None, metavar=("FIRST", "LAST"),
                   help="fly these seeds instead of the campaign file's (the same run ids: a later --resume "
                        "with other seeds adds to them)")
    s.add_argument("--resume", action="store_true", help="keep DIR's results and fly only the missing runs")
    s.add_argument("--keep-logs", action="store_true", help="write each run's time series, FDI outputs and events to DIR/runs/")
    s.add_argument("--dry-run", action="store_true", help="print the number of runs and the first variants")
    s.add_argument("--show", type=_nonnegative_int, default=10, help="variants printed by --dry-run")
    s.add_argument("--no-progress", action="store_true", help="no progress bar (there is none off a terminal)")
    s.add_argument("--engine", choices=_ENGINES, default=None,
                   help="closed-loop engine of every run (default: each scenario's; the same numbers either way)")
    s.set_defaults(func=_cmd_campaign)

    s = sub.add_parser("campaigns", help="list the built-in campaigns")
    s.set_defaults(func=_cmd_campaigns)
    return p


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("emmae")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "unknown"


def main(argv=None) -> int:
    """Run one command; every expected failure is one line on stderr and exit code 2.

    Expected failures: any :class:`~emmae.models.errors.EmmaeError` (malformed
    files, settings out of range, a refused trim, an impossible allocation, a
    compiler failure), OS errors (missing or unwritable files) and files that
    are not UTF-8 text.  Ctrl-C exits with 130, a closed output pipe quietly.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler
        return code
    except (EmmaeError, OSError, UnicodeDecodeError) as exc:
        if isinstance(exc, BrokenPipeError):
            return _broken_pipe()
        text = str(exc).strip().splitlines()
        print(f"emmae: {text[0] if text else type(exc).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("emmae: interrupted", file=sys.stderr)
        return 130


def _broken_pipe() -> int:
    """The reader of our output went away (``emmae scenarios | head``): stop quietly."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except OSError:
        pass
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

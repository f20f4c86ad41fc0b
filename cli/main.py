"""The ``emmae`` command line."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _cmd_codegen(args) -> int:
    from emmae.codegen import Registry, compile_shared, generate_c
    from emmae.codegen.generate import library_suffix
    from emmae.models import load_aircraft

    ac = load_aircraft(args.aircraft)
    reg = Registry(ac)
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="emmae", description="EMMAE actuator fault detection, isolation and reconfiguration")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("codegen", help="generate (and compile) the C code of an aircraft")
    c.add_argument("--aircraft", default=None, help="built-in name or TOML file (default: paper_uav)")
    c.add_argument("--out", default="emmae_generated", help="output directory")
    c.add_argument("--no-compile", action="store_true", help="write the C sources only")
    c.add_argument("--opt", default="-O2", help="optimization flag for the compiler")
    c.set_defaults(func=_cmd_codegen)

    t = sub.add_parser("trim", help="straight-level trim of an aircraft")
    t.add_argument("--aircraft", default=None)
    t.add_argument("--speed", type=float, default=30.0, help="airspeed [m/s]")
    t.add_argument("--altitude", type=float, default=100.0, help="altitude [m]")
    t.set_defaults(func=_cmd_trim)
    return p


def main(argv=None) -> int:
    from emmae.models import AircraftFileError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except AircraftFileError as exc:
        print(f"emmae: aircraft file error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

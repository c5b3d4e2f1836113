"""The `quadstation` command."""

from __future__ import annotations

import argparse
import os
import sys

from sim_bridge.process import PARENT_ENV, die_with_parent


def _reproduce(argv):
    from offboard.reproduce.run import main

    return main(argv)


def _montecarlo(argv):
    from offboard.montecarlo import main

    return main(argv)


def _sim(argv):
    from sim_bridge.cli import main

    return main(argv)


def _monitor(argv):
    from gcs.telemetry.monitor import main

    return main(argv)


def _record(argv):
    from gcs.telemetry.recorder import record_main

    return record_main(argv)


def _replay(argv):
    from gcs.telemetry.replay import replay_main

    return replay_main(argv)


def _report(argv):
    from gcs.telemetry.report import report_main

    return report_main(argv)


def _router(argv):
    from gcs.telemetry.monitor import router_main

    return router_main(argv)


def _offboard(argv):
    from offboard.service_cli import offboard_main

    return offboard_main(argv)


def _trial(argv):
    from offboard.service_cli import trial_main

    return trial_main(argv)


def _up(argv):
    from offboard.up import main

    return main(argv)


def _web(argv):
    from web.server import main

    return main(argv)


def _controllers(argv):
    ap = argparse.ArgumentParser(prog="quadstation controllers", description="List the controller stacks.")
    ap.parse_args(argv)
    from offboard.controllers.registry import available, make_controller

    for name in available():
        c = make_controller(name)
        print(f"{name:16s} {c.description}")
    return 0


def _vehicles(argv):
    ap = argparse.ArgumentParser(prog="quadstation vehicles",
                                 description="List the built-in vehicles, or show one (or a TOML file) in full.")
    ap.add_argument("name", nargs="?", help="a built-in name or a vehicle TOML file")
    args = ap.parse_args(argv)
    from offboard.model.vehicle import VehicleError, builtin_vehicles, load_vehicle

    if not args.name:
        for n in builtin_vehicles():
            v = load_vehicle(n)
            print(f"{n:16s} {v.mass:g} kg, {v.configuration} configuration; {v.source}")
        return 0
    try:
        v = load_vehicle(args.name)
    except VehicleError as exc:
        print(f"quadstation vehicles: {exc}", file=sys.stderr)
        return 2
    print(v.to_toml(), end="")
    print(f"# hover rotor speed {v.hover_omega:.1f} rad/s; thrust-to-weight {v.max_total_thrust / (v.mass * v.g):.2f}")
    print(f"# u_i,max (u1 N, u2..u4 N m): {', '.join(f'{x:.4g}' for x in v.input_limits())}")
    return 0


COMMANDS = {
    "up": (_up, "the main job: simulated vehicle + offboard service + web view, on embedded defaults"),
    "offboard": (_offboard, "fly a mission with a thesis controller over MAVLink (or serve zenoh commands)"),
    "web": (_web, "the browser ground station (viser), a zenoh client of the offboard service"),
    "trial": (_trial, "fly controllers end to end over MAVLink against the simulated vehicle, print RMS tables"),
    "reproduce": (_reproduce, "run the thesis's simulation studies and compare with its tables"),
    "sim": (_sim, "run the built-in simulated vehicle(s), speaking MAVLink 2 like PX4 SITL"),
    "router": (_router, "run a zenoh router so services and monitors on other machines can meet"),
    "monitor": (_monitor, "print a live table of every vehicle publishing telemetry on zenoh"),
    "record": (_record, "record zenoh telemetry to an MCAP file (Foxglove, PlotJuggler)"),
    "replay": (_replay, "republish a recording on zenoh with its original timing"),
    "report": (_report, "RMS tables per axis and flight phase, plots and a summary from a recording"),
    "montecarlo": (_montecarlo, "fly every stack over seeded variations and print RMS distributions"),
    "controllers": (_controllers, "list the controller stacks"),
    "vehicles": (_vehicles, "list or show vehicle descriptions"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parent = os.environ.pop(PARENT_ENV, None)
    if parent is not None and parent.isdigit():     # a child of `quadstation up` or a SimProcess: die with it
        die_with_parent(int(parent))
    top = argparse.ArgumentParser(
        prog="quadstation",
        description="Ground station and offboard control for quadrotors, flying the robust controllers of a "
                    "perturbation-compensation thesis.",
        epilog="Run 'quadstation COMMAND --help' for a command's options.")
    sub = top.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    if not argv or argv[0] in ("-h", "--help"):
        top.print_help()
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        top.print_usage(sys.stderr)
        print(f"quadstation: unknown command {cmd!r}; commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    rc = COMMANDS[cmd][0](rest)
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())

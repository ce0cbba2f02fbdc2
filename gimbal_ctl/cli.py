"""``gimbal-ctl``: the command line. Each command group lives in its own module and registers itself here."""

from __future__ import annotations

import argparse
import sys

from gimbal_ctl import demo
from gimbal_ctl.service import commands as service_commands
from gimbal_ctl.sim import commands as sim_commands
from gimbal_ctl.sim import vehicle_commands

# vehicle_commands registers its simulate/montecarlo targets in sim_commands, so it comes first
COMMAND_MODULES = (vehicle_commands, sim_commands, service_commands, demo)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gimbal-ctl", description=__doc__.split("\n")[0].strip("`: "))
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMAND_MODULES:
        module.add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except ValueError as exc:  # bad option values found by the core (gains, atlas names, ...)
        print(f"gimbal-ctl {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

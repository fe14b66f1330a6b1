"""The command line: ``python -m pinnvs <command> ...``.

Each command lives in the module that does its work and exposes two functions,
``add_arguments(parser)`` and ``run(args) -> int``; this file only lists them, so that
``python -m pinnvs --help`` stays fast (commands are imported when used).
"""
from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__

#: command name -> (module, one-line help). Later work adds rows here.
COMMANDS: dict[str, tuple[str, str]] = {
    "params": ("pinnvs.params_cli", "print the paper's Table I and our assumptions"),
    "simulate": ("pinnvs.sim.cli", "fly the MuJoCo simulator and write a flight log"),
    "diagnose": ("pinnvs.diagnose.cli", "compare a model with a flight log and name what is missing"),
    "autopilot": ("pinnvs.px4.autopilot", "a PX4-like autopilot on MAVLink/UDP 127.0.0.1 flying the simulator"),
    "logs": ("pinnvs.px4.ulog", "flight logs: convert a PX4 .ulg (or .csv/.parquet) to our schema"),
    "reproduce": ("pinnvs.experiments.cli", "run the paper's experiment grids (Section VI) on Dask into the result store"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m pinnvs",
        description="PINN augmented-dynamics visual servoing of multirotors: simulator, models, "
                    "learning, control and diagnosis (a reproduction of Kamath et al.).")
    parser.add_argument("--version", action="version", version=f"pinnvs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_module=module)
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name and module.startswith(exc.name):
                p.set_defaults(_missing=True)
                continue
            raise
        mod.add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 0
    if getattr(args, "_missing", False):
        parser.error(f"command '{args.command}' is not available in this build")
    mod = importlib.import_module(args._module)
    try:
        return int(mod.run(args) or 0)
    except BrokenPipeError:
        # the reader went away (``... | head``): exit quietly, as a Unix tool does; stdout is
        # pointed at /dev/null so that the interpreter's final flush does not raise again
        import os
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The ``pneumaopt`` command line (docs/design.md §10).

Each command is a module defining ``add_arguments(parser)`` and ``run(args) -> int``, named in
:data:`COMMANDS`; only the module of the command being run is imported (the core package never
imports ``identification`` or ``tuning`` otherwise).

Exit status: 0 on success, 2 for bad input (one line on stderr naming the file, field, value and
fix), 1 for a run that failed (e.g. a diverged simulation; what was computed is still written),
130 for a command stopped by Ctrl-C or SIGTERM (one line on stderr saying what was kept).
"""
from __future__ import annotations

import argparse
import sys

from .errors import DataError, PneumaOptError, SolverError
from .registry import load_object

#: command -> (module with add_arguments(parser) and run(args), the one-line help of 'pneumaopt --help')
COMMANDS: dict[str, tuple[str, str]] = {
    "replay": ("pneumaopt.commands.replay", "simulate a command file open loop and write the log"),
    "plot": ("pneumaopt.commands.plot", "plot a log: position and reference, pressures, valve raster"),
    "simulate": ("pneumaopt.commands.simulate", "run a controller closed loop through a scenario"),
    "compare": ("pneumaopt.commands.compare",
                "the papers' comparison tables in simulation, beside the papers' numbers"),
    "gap": ("pneumaopt.commands.gap", "how far DVMPC2's search is from the MINLP optimum (Bonmin)"),
    "import": ("pneumaopt.commands.import_log", "convert a bench export (another CSV layout) into a log"),
    "identify": ("identification.cli", "fit plant parameters from CSV logs"),
    "design": ("identification.design_cli", "propose the next experiment: modes that determine what the fit left open"),
    "tune": ("tuning.cli", "run a constrained controller-tuning job"),
    "export": ("pneumaopt.export.cli", "export a controller as a dependency-free C99 bundle (and FMU)"),
}


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2."""

    def error(self, message):  # noqa: D401 - argparse hook
        raise DataError(f"{self.prog}: {message} (see '{self.prog} --help')")


def build_parser(command: "str | None" = None) -> argparse.ArgumentParser:
    """The parser of every command, or, given ``command``, of that one only (only its module imported)."""
    parser = _Parser(prog="pneumaopt", description="Workbench for pneumatic position servos with on/off valves.")
    from . import __version__
    parser.add_argument("--version", action="version", version=f"pneumaopt {__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    for name, (module, help_line) in COMMANDS.items():
        p = sub.add_parser(name, help=help_line)
        if command is None or command == name:
            mod = load_object(module)
            mod.add_arguments(p)
            p.set_defaults(func=mod.run)
    return parser


def main(argv=None) -> int:
    from . import interrupt
    entry = argv is None                    # the process's own command line: it exits right after
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    command = next((a for a in argv if not a.startswith("-")), None)
    # Ctrl-C and SIGTERM mean the same everywhere (pneumaopt.interrupt): exit status 130
    with interrupt.handling(restore=not entry):
        try:
            args = build_parser(command if command in COMMANDS else "").parse_args(argv)
            if getattr(args, "func", None) is None:
                raise DataError(f"pneumaopt: a command is required: {', '.join(COMMANDS)} (see 'pneumaopt --help')")
            code = args.func(args)
            interrupt.check()               # a signal a library swallowed on the way out
            return code
        except SolverError as exc:
            if interrupt.requested():       # a failure that an interrupt caused is an interrupt
                return _interrupted(interrupt.Interrupted.from_exception(exc), command)
            print(f"error: {_one_line(exc)}", file=sys.stderr)
            return 1
        except (DataError, PneumaOptError) as exc:
            print(f"error: {_one_line(exc)}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as exc:
            return _interrupted(interrupt.Interrupted.from_exception(exc, getattr(exc, "saved", "")), command)


def _interrupted(exc, command) -> int:
    """One line on stderr and exit status 130, for Ctrl-C and SIGTERM alike."""
    sys.stdout.flush()
    print(_one_line(exc.message(f"pneumaopt {command}" if command in COMMANDS else "pneumaopt")), file=sys.stderr)
    return 130


def _one_line(exc) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    sys.exit(main())

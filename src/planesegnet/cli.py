"""The ``planeseg`` command. Each sub-command lives in ``planesegnet/commands/<name>.py`` and defines
``HELP`` (one line), ``EXAMPLES`` (worked examples for --help), ``add_arguments(parser)`` and ``run(args) -> int``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .errors import PlaneSegError

COMMANDS = ["demo", "predict", "label", "train", "eval", "stats", "bench", "synth", "export", "slam"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="planeseg",
        description="PlaneSegNet: plane instance segmentation from one RGB image, and RGB-D plane labelling.",
        epilog="Run 'planeseg COMMAND --help' for a command's options and examples.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"planesegnet.commands.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"planesegnet.commands.{name}":
                continue  # command not built yet
            raise
        p = sub.add_parser(name, help=module.HELP, description=module.HELP,
                           epilog="examples:\n" + module.EXAMPLES,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except PlaneSegError as e:
        print(f"planeseg {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"planeseg {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

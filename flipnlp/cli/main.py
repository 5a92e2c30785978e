"""Command-line interface: ``flipnlp solve`` and friends.

Exit codes: 0 verified success, 1 a solver ran but its result did not verify,
2 bad input (a one-line message naming the field; nothing is written).
Heavy libraries (scipy, matplotlib, torch) are imported inside the commands,
so ``--help`` answers at once.
"""

from __future__ import annotations

import argparse
import sys

from flipnlp import __version__
from flipnlp.cli import closed_loop, solve, studies, tools
from flipnlp.cli.common import EXAMPLES, Parser, as_flags
from flipnlp.errors import InputError


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="flipnlp",
        description="Trajectory optimisation of a Starship-like flip-and-landing: the paper's Adam "
        "method and an Ipopt optimum with hard constraints, side by side, every answer re-simulated.",
        epilog=EXAMPLES,
    )
    parser.add_argument("--version", action="version", version=f"flipnlp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for commands in (solve, tools, studies, closed_loop):  # the order --help lists them in
        commands.add_parsers(sub)
    for command in sub.choices.values():
        command.set_defaults(command_parser=command)  # whose flags name an error's parameters
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:  # the library names parameters; the user typed flags
        print(f"flipnlp: error: {as_flags(str(exc), args.command_parser)}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"flipnlp: error: {exc.strerror or exc}: {exc.filename or ''}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("flipnlp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

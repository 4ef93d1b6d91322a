"""The ``hev-ems`` command line: offline studies, the online demo, bags, replay and tuning.

Every expected failure (bad input, infeasible problem, unreadable file) ends in a one-line
``hev-ems: error: ...`` on stderr and exit status 2; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import NoReturn

from hev_ems import __version__
from hev_ems.errors import HevEmsError

EXIT_ERROR = 2


class UsageError(HevEmsError):
    """The command line does not parse (unknown option, missing or malformed argument)."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``hev-ems: error: ...``), not a usage block.

    Sub-command parsers are of the same class (argparse creates them with ``type(self)``).
    """

    def error(self, message: str) -> NoReturn:
        """Raise the parse error for :func:`main` to print as one line."""
        raise UsageError(f'{message} (see {self.prog} --help)')


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    from hev_ems.cli import bags, fastsim, offline, online, studies, study

    parser = Parser(
        prog='hev-ems',
        description='Fuel-optimal energy management of a parallel HEV with TB-LP.',
    )
    parser.add_argument('--version', action='version', version=f'hev-ems {__version__}')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    for module in (offline, studies, study, online, bags, fastsim):
        module.register(sub)
    _name_programs(parser)
    return parser


def _name_programs(parser: argparse.ArgumentParser) -> None:
    """Give each sub-command's namespace its program (``hev-ems vehicle import-fastsim``).

    Options no sub-command knows are reported by the top parser; the error line then points
    at the sub-command's ``--help``, where they would be listed.
    """
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                child.set_defaults(program=child.prog)
                _name_programs(child)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``hev-ems``; returns the exit status."""
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:
            raise UsageError(f'unrecognized arguments: {" ".join(extra)} (see '
                             f'{getattr(args, "program", parser.prog)} --help)')
        status = args.handler(args)
    except SystemExit as done:  # --help and --version print and exit 0
        return done.code if isinstance(done.code, int) else 0 if done.code is None else 1
    except HevEmsError as err:
        return _error(str(err))
    except OSError as err:  # a file or folder the user named cannot be read or written
        where = f' {err.filename}' if err.filename else ''
        return _error(f'cannot access{where}: {err.strerror or err}')
    except MemoryError:
        return _error('out of memory; a cycle needs about 8.4 kB per step for a TB-LP solve '
                      '(more for the MILP): use a longer time step (--dt) or a shorter cycle')
    except KeyboardInterrupt:
        print('hev-ems: interrupted', file=sys.stderr)
        return 130
    return int(status or 0)


def _error(message: str) -> int:
    """Print one error line (a multi-line message, e.g. from the YAML parser, is joined)."""
    print(f'hev-ems: error: {" ".join(message.split())}', file=sys.stderr)
    return EXIT_ERROR


if __name__ == '__main__':
    sys.exit(main())

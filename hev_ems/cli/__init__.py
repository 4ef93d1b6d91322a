"""The ``hev-ems`` command line: offline studies, the online demo, bags, replay and tuning.

Every expected failure (bad input, infeasible problem, unreadable file) ends in a one-line
``hev-ems: error: ...`` on stderr and exit status 2; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hev_ems import __version__
from hev_ems.errors import HevEmsError

EXIT_ERROR = 2


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    from hev_ems.cli import bags, offline, online, studies, study

    parser = argparse.ArgumentParser(
        prog='hev-ems',
        description='Fuel-optimal energy management of a parallel HEV with TB-LP.',
    )
    parser.add_argument('--version', action='version', version=f'hev-ems {__version__}')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    for module in (offline, studies, study, online, bags):
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``hev-ems``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.handler(args)
    except HevEmsError as err:
        print(f'hev-ems: error: {err}', file=sys.stderr)
        return EXIT_ERROR
    except OSError as err:  # a file or folder the user named cannot be read or written
        where = f' {err.filename}' if err.filename else ''
        print(f'hev-ems: error: cannot access{where}: {err.strerror or err}', file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print('hev-ems: interrupted', file=sys.stderr)
        return 130
    return int(status or 0)


if __name__ == '__main__':
    sys.exit(main())

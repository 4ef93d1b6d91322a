"""The ``hev-ems`` command line: offline studies, the online demo, bags, replay and tuning.

Every expected failure (bad input, infeasible problem, unreadable file) ends in a one-line
``hev-ems: error: ...`` on stderr and exit status 2; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from hev_ems import __version__
from hev_ems.errors import HevEmsError

EXIT_ERROR = 2
EXIT_MISMATCH = 1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    from hev_ems.cli import offline

    parser = argparse.ArgumentParser(
        prog='hev-ems',
        description='Fuel-optimal energy management of a parallel HEV with TB-LP.',
    )
    parser.add_argument('--version', action='version', version=f'hev-ems {__version__}')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    offline.register(sub)
    for name in ('studies', 'online', 'bags'):
        module = _optional_module(name)
        if module is not None:
            module.register(sub)
    return parser


def _optional_module(name: str) -> Any:
    import importlib

    try:
        return importlib.import_module(f'hev_ems.cli.{name}')
    except ModuleNotFoundError as err:
        if err.name == f'hev_ems.cli.{name}':
            return None
        raise


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``hev-ems``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.handler(args)
    except HevEmsError as err:
        print(f'hev-ems: error: {err}', file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print('hev-ems: interrupted', file=sys.stderr)
        return 130
    return int(status or 0)


if __name__ == '__main__':
    sys.exit(main())

"""``python -m hev_ems.cli``: the same as the ``hev-ems`` console script."""

import sys

from hev_ems.cli import main

sys.exit(main())

"""``python -m trunkplan``: the same as the ``trunkplan`` console script."""

import sys

from trunkplan.cli import main

sys.exit(main())

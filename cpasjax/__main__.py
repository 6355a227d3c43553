"""``python -m cpasjax``: same as the ``cpasjax`` console script."""

import sys

from cpasjax.cli import main

sys.exit(main())

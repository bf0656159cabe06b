"""``python -m handsearch.cli``: the same as the ``handsearch`` console script."""

import sys

from handsearch.cli.main import main

sys.exit(main())

"""``python -m limbmodel``: the command-line interface."""

import sys

from limbmodel.cli import main

sys.exit(main())

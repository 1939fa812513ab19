"""``python -m bayescal``: the command line."""

import sys

from bayescal.cli import main

sys.exit(main())

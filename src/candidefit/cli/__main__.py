"""``python -m candidefit.cli.app``."""

import sys

from candidefit.cli.app import main

sys.exit(main())

"""``python -m candidefit.cli.app``."""

import sys

from candidefit.cli.app.app import main

sys.exit(main())

"""``python -m candidefit``."""

import sys

from candidefit.cli.app.app import main

sys.exit(main())

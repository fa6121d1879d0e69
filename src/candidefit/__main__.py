"""``python -m candidefit``."""

import sys

from candidefit.cli.app import main

sys.exit(main())

"""Imported once by the local cluster's fork server (:data:`~candidefit.batch.runner.FORK_SERVER_PRELOAD`):
the client's main script becomes this process's ``__main__.__file__``, so that the workers forked
from it do not run that script again (multiprocessing runs a spawned process's parent's main script
unless ``__main__.__file__`` already names it): a script calling :func:`candidefit.batch.run` needs no
``if __name__ == "__main__":`` guard, and its top level never runs in a worker."""

from __future__ import annotations

import os
import sys

#: The variable through which the client passes its main script's path to the fork server.
CLIENT_MAIN_VAR = "CANDIDEFIT_CLIENT_MAIN"

_client_main = os.environ.pop(CLIENT_MAIN_VAR, None)
if _client_main and not hasattr(sys.modules["__main__"], "__file__"):  # the fork server's -c main
    sys.modules["__main__"].__file__ = _client_main

"""The command line (``candidefit``): commands only, mapping the library's errors to messages and
exit codes. Nothing in the library imports it."""

from candidefit.cli.app import app, main

__all__ = ["app", "main"]

"""``candidefit --version`` through the installed entry point: the version of
:mod:`candidefit._version`, which is also the installed distribution's."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

import candidefit
from candidefit._version import __version__

EXE = Path(sys.executable).parent / "candidefit"


@pytest.mark.skipif(not EXE.is_file(), reason=f"no installed candidefit executable at {EXE}")
@pytest.mark.parametrize("args", [["--version"], ["--version", "fit"]])
def test_version_from_the_installed_executable(args):
    res = subprocess.run([str(EXE), *args], capture_output=True, text=True, timeout=60)
    assert (res.returncode, res.stdout, res.stderr) == (0, f"candidefit {__version__}\n", "")


def test_one_version_everywhere():
    assert candidefit.__version__ == __version__ == version("candidefit")
    assert __version__.count(".") == 2 and all(part.isdigit() for part in __version__.split("."))

"""The standard errors' calibration ``(a_j, b_j)`` per unit short id, by ``scheme/method``
(:mod:`candidefit.fit.uncertainty`), read once from the package data file ``se_calibration.json``
(written by ``docs/scripts/se_coverage.py --calibrate``)."""

import json
from importlib.resources import files

SE_CALIBRATION: dict[str, dict[str, tuple[float, float]]] = {
    key: {unit: (float(a), float(b)) for unit, (a, b) in units.items()}
    for key, units in json.loads(files(__package__).joinpath("se_calibration.json").read_text("utf-8")).items()}

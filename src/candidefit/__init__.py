"""candidefit: fit the CANDIDE-3 face model to facial feature points, photos and videos.

Implements Grasshof, Ackermann and Ostermann, "Estimation of Face Parameters using Correlation
Analysis and a Topology Preserving Prior" (IAPR MVA 2015), and the reference method of Ahlberg
and Forchheimer (2003).
"""

from .errors import CandidefitError, FitError, InputError
from .model import CandideModel, deform, find_model, load_model, read_wfm, write_wfm

__version__ = "0.1.0"

__all__ = [
    "CandidefitError", "FitError", "InputError",
    "CandideModel", "deform", "find_model", "load_model", "read_wfm", "write_wfm",
    "__version__",
]

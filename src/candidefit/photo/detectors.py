"""The face detectors by name (``--detector``): to add one, write its factory and settings check
here and register them in :data:`_DETECTORS`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from candidefit.errors import InputError

__all__ = ["DETECTOR_NAMES", "detector_scheme", "check_detector_settings", "make_detector"]


def _dlib_detector(tracking: bool, upsample: int | None, cnn: bool, detect_scale: str | float):
    from candidefit.photo.detect import DlibDetector

    return DlibDetector(upsample=upsample, cnn=cnn, detect_scale=detect_scale)


def _dlib_settings(upsample: int | None, cnn: bool, detect_scale: str | float) -> None:
    from candidefit.photo.detect import dlib_settings

    dlib_settings(upsample, detect_scale)


def _mediapipe_settings(upsample: int | None, cnn: bool, detect_scale: str | float) -> None:
    if upsample is not None or cnn:
        raise InputError("upsample and cnn are settings of the dlib detector, not of mediapipe", param="upsample")
    if detect_scale != "auto":
        raise InputError("detect_scale is a setting of the dlib detector, not of mediapipe", param="detect_scale")


def _mediapipe_detector(tracking: bool, upsample: int | None, cnn: bool, detect_scale: str | float):
    _mediapipe_settings(upsample, cnn, detect_scale)
    from candidefit.photo.mediapipe import MediaPipeDetector

    return MediaPipeDetector(tracking=tracking)


#: The face detectors by name: (factory, check of its settings without building it, landmark scheme).
_DETECTORS: dict[str, tuple[Callable[[bool, int | None, bool, str | float], Any],
                            Callable[[int | None, bool, str | float], None], str]] = {
    "dlib": (_dlib_detector, _dlib_settings, "ibug68"),
    "mediapipe": (_mediapipe_detector, _mediapipe_settings, "mediapipe478"),
}

#: Names :func:`make_detector` accepts.
DETECTOR_NAMES = tuple(_DETECTORS)


def _detector_entry(name: str) -> tuple:
    key = str(name).strip().lower()
    if key not in _DETECTORS:
        raise InputError(f"detector must be one of {', '.join(DETECTOR_NAMES)}, got {name!r}", param="detector")
    return _DETECTORS[key]


def detector_scheme(name: str) -> str:
    """The landmark scheme of detector ``name``'s detections.

    >>> detector_scheme("mediapipe")
    'mediapipe478'
    """
    return _detector_entry(name)[2]


def check_detector_settings(name: str = "dlib", upsample: int | None = None, cnn: bool = False,
                            detect_scale: str | float = "auto") -> None:
    """Refuse (InputError naming the ``param``) what :func:`make_detector` would, without building the
    detector: for a command given detection options that detects nothing.
    """
    _detector_entry(name)[1](upsample, cnn, detect_scale)


def make_detector(name: str = "dlib", *, tracking: bool = False, upsample: int | None = None, cnn: bool = False,
                  detect_scale: str | float = "auto"):
    """A face and landmark detector by name: ``'dlib'`` (68 iBUG points; ``upsample``, ``cnn``,
    ``detect_scale``) or ``'mediapipe'`` (478 points; ``tracking`` follows the face through a
    video). InputError for an unknown name, dlib settings for mediapipe, or packages not installed.
    """
    return _detector_entry(name)[0](tracking, upsample, cnn, detect_scale)

"""The options that several commands take, declared once: the fitting options (:class:`Fitting`),
the detection options (:class:`Detection`), each expanded by :func:`shared_options` into one option
per field, and the others (``MaxPixelsOpt`` ...)."""

from __future__ import annotations

import functools
import inspect
from dataclasses import dataclass, fields
from typing import Annotated, get_type_hints

import typer

from candidefit.cli.common import SCHEMES, flag_names, warning_line
from candidefit.errors import InputError

__all__ = ["Fitting", "Detection", "shared_options", "MaxPixelsOpt", "AllFacesOpt", "ImageSizeOpt", "SchemeOpt",
           "ProgressOpt", "MaxFramesOpt", "SeedOpt", "LambdaCOpt", "max_pixels_limit", "check_image_size",
           "given_flags", "ignored", "check_gltf", "check_scheme"]


@dataclass(frozen=True)
class Fitting:
    """The fitting options as parsed (:func:`shared_options`)."""

    method: Annotated[str, typer.Option(
        "--method", help="Fitting method: DLT-S-lambda, DLT-S, DLT-lambda, DLT, WP-S, A, A6, A-WP, A6-WP.")] = \
        "DLT-S-lambda"
    lambda_t: Annotated[float | None, typer.Option(
        "--lambda", help="Weight λ_t of the topology prior (default 10).")] = None
    prior: Annotated[str | None, typer.Option(
        "--prior", help="Topology prior: normals (default), normals-hinge, area-normals or turn-hinge.")] = None
    lambda_c: Annotated[float | None, typer.Option(
        "--lambda-c", help="Correlation threshold λ_c of the parameter subsets, in (0, 1] (default 0.3).")] = None
    camera: Annotated[str | None, typer.Option(
        "--camera", help="Camera: projective, pinhole or weak (default: the method's).")] = None
    focal_length: Annotated[float | None, typer.Option(
        "--focal-length",
        help="Pinhole focal length in pixels (default: estimated; by track once, from its first frames).")] = None
    contour: Annotated[str, typer.Option(
        "--contour", help="Jaw-line landmarks: fixed, exclude or dynamic.")] = "dynamic"

    def options(self, scheme=None):
        """The FitOptions of these options (checked; an option not given keeps the method's
        default); one warning line for each group of options the fit ignores: ``--lambda`` or
        ``--prior`` with a method without the topology prior, ``--lambda-c`` with one without
        subsets, ``--contour`` with a ``scheme`` (the landmark scheme, when known) without contour points."""
        from candidefit.fit.options import METHODS, get_method, merge_options

        given = {f.name: getattr(self, f.name) for f in fields(self)}
        options = merge_options(None, {k: v for k, v in given.items() if v is not None})
        method = get_method(options.method)
        for names, has, what in ((("lambda_t", "prior"), "prior", "topology prior"),
                                 (("lambda_c",), "subsets", "parameter subsets")):
            if not getattr(method, has):
                with_it = ", ".join(m.name for m in METHODS.values() if getattr(m, has))
                ignored(given_flags(self, names), f"method {method.name} has no {what} (the methods with "
                        f"{'one' if has == 'prior' else 'them'}: {with_it})")
        if scheme is not None and not scheme.contour.any():
            ignored(given_flags(self, ("contour",)), f"the scheme {scheme.name} has no contour (jaw-line) points")
        return options


@dataclass(frozen=True)
class Detection:
    """The detection options as parsed (:func:`shared_options`), checked once (:meth:`check`)."""

    upsample: Annotated[int | None, typer.Option("--upsample", help="dlib upsampling 0-4 (default: automatic).")] = None
    cnn: Annotated[bool, typer.Option(
        "--cnn", help="dlib's CNN face detector (more turned faces, ~20x slower).")] = False
    detect_scale: Annotated[str, typer.Option(
        "--detect-scale", help="Scale of dlib's face scan: auto or a number in (0, 1].")] = "auto"
    detector_name: Annotated[str, typer.Option(
        "--detector", help="dlib (68 points) or mediapipe (478), which needs pip install 'candidefit\\[mediapipe]'")] \
        = "dlib"
    min_score: Annotated[float | None, typer.Option(
        "--min-score", help="Lowest detector score of a face (default 0.05).", show_default=False)] = None

    def check(self) -> None:
        """The one check of the detection options, whatever the input."""
        import math

        from candidefit.photo.detectors import check_detector_settings

        if self.min_score is not None and not math.isfinite(self.min_score):
            raise InputError(f"--min-score must be a finite number, got {self.min_score}")
        dlib_only = given_flags(self, ("upsample", "cnn", "detect_scale"))
        if dlib_only and self.detector_name.strip().lower() == "mediapipe":  # the flags given, by their names
            settings = "is a setting" if len(dlib_only) == 1 else "are settings"
            raise InputError(f"{_listed(dlib_only)} {settings} of the dlib detector, not of mediapipe")
        check_detector_settings(self.detector_name, self.upsample, self.cnn, self.detect_scale)

    def detector(self, tracking: bool = False):
        """The detector of these options (checked first: :meth:`check`)."""
        from candidefit.photo.detectors import make_detector

        self.check()
        return make_detector(self.detector_name, tracking=tracking, upsample=self.upsample, cnn=self.cnn,
                             detect_scale=self.detect_scale)

    def no_face_hint(self) -> str:
        """What to try when no face is found, of the dlib settings not given yet (MediaPipe has none)."""
        tries = [t for t, given in (("--upsample 2", self.upsample is not None), ("--cnn", self.cnn)) if not given]
        return f" (try {' or '.join(tries)})" if self.detector_name == "dlib" and tries else ""

    def used(self) -> dict:
        """The ``detector`` and ``scheme`` keys of every entry of a detected input."""
        from candidefit.photo.detectors import detector_scheme

        return {"detector": self.detector_name, "scheme": detector_scheme(self.detector_name)}


def given_flags(group: Fitting | Detection, names: tuple[str, ...] | None = None) -> list[str]:
    """The flags of the fields ``names`` (default: all) of ``group`` not at their defaults."""
    flags = flag_names()
    return [flags[f.name] for f in fields(group)
            if (names is None or f.name in names) and getattr(group, f.name) != f.default]


def _listed(flags: list[str]) -> str:
    """``A``, ``A and B``, ``A, B and C``."""
    return flags[0] if len(flags) == 1 else f"{', '.join(flags[:-1])} and {flags[-1]}"


def ignored(flags: list[str], why: str) -> None:
    """One warning line ``FLAGS ignored: WHY`` when ``flags`` is not empty."""
    if flags:
        warning_line(f"{_listed(flags)} {'is' if len(flags) == 1 else 'are'} ignored: {why}")


#: The parameter of a command that :func:`shared_options` expands, and its class.
_GROUPS = {"fitting": Fitting, "detection": Detection}


def shared_options(**only: tuple[str, ...]):
    """Decorator of a command with a ``fitting: Fitting`` and/or a ``detection: Detection``
    parameter: Typer sees, in its place, one option per field of the class (in the order of the
    fields, or of ``only[name]``: the fields the command takes), with the parameter's default's
    values; the command gets them as one object of the class (a field not taken keeps its default)."""

    def decorate(command):
        signature = inspect.signature(command)
        params, groups = [], {}
        for p in signature.parameters.values():
            cls = _GROUPS.get(p.name)
            if cls is None:
                params.append(p)
                continue
            hints = get_type_hints(cls, include_extras=True)
            names = only.get(p.name, tuple(f.name for f in fields(cls)))
            groups[p.name] = (cls, names)
            defaults = {f.name: getattr(p.default, f.name, f.default) for f in fields(cls)}  # the command's default
            params += [inspect.Parameter(n, p.kind, default=defaults[n], annotation=hints[n]) for n in names]

        @functools.wraps(command)
        def run(*args, **kwargs):
            for name, (cls, names) in groups.items():
                kwargs[name] = cls(**{n: kwargs.pop(n) for n in names})
            return command(*args, **kwargs)

        # what Typer reads (inspect.signature)
        run.__signature__ = signature.replace(parameters=params)  # type: ignore[attr-defined]
        return run

    return decorate


# the other options of several commands, declared once
MaxPixelsOpt = typer.Option(None, "--max-pixels", help="Refuse photos of more pixels (default 40000000; 0: no limit).")
AllFacesOpt = typer.Option(False, "--all-faces", help="Fit every face scoring at least --min-score (default: the "
                           "largest).")
ImageSizeOpt = typer.Option(None, "--image-size", show_default=False, help="Width and height in pixels of landmarks "
                            "without a photo.")
SchemeOpt = typer.Option("ibug68", "--scheme", help=f"Scheme of the landmark files: {SCHEMES} or a CSV file.")
ProgressOpt = typer.Option(True, "--progress/--no-progress", help="Progress bar on stderr.")
MaxFramesOpt = typer.Option(None, "--max-frames", min=1, help="Stop after N frames.")
SeedOpt = typer.Option(0, "--seed", min=0, help="Seed of the synthetic faces (>= 0).")
LambdaCOpt = typer.Option(0.3, "--lambda-c", help="Correlation threshold λ_c, in (0, 1].")  # = LAMBDA_C_DEFAULT


def check_scheme(scheme: str, model):
    """The scheme of ``--scheme``, checked before any work (a bad one: an InputError naming the flag)."""
    from candidefit.fit.schemes import get_scheme

    try:
        return get_scheme(scheme, model)
    except InputError as exc:  # a bad name names the flag (its message starts with scheme); a bad file, the file
        named = exc.named("--scheme")
        raise named if named is not exc else InputError(f"--scheme: {exc.message}", exc.path, exc.line) from None


def max_pixels_limit(value: int | None) -> int:
    """The pixel limit of ``--max-pixels`` (None: the library's default; 0: no limit)."""
    from candidefit.util.files import DEFAULT_MAX_PIXELS

    if value is None:
        return DEFAULT_MAX_PIXELS
    if value < 0:
        raise InputError(f"--max-pixels must be 0 (no limit) or positive, got {value}")
    return value


def check_gltf(gltf: bool) -> None:
    """Refuse ``--gltf``, before any work, when pygltflib is not installed."""
    from candidefit.io import gltf as glb

    if gltf:
        try:
            glb._pygltflib()
        except InputError:
            raise InputError(f"--gltf needs pygltflib, which is not installed: {glb.INSTALL_HINT}") from None


def check_image_size(image_size: tuple[int, int] | None) -> None:
    """Refuse an ``--image-size`` that is not two whole numbers in range, before any input is read."""
    from candidefit.fit.options import COORDINATE_MAX_PX

    if image_size is not None and not all(1 <= v <= COORDINATE_MAX_PX for v in image_size):
        raise InputError(f"--image-size must be two whole numbers (width, height) in [1, {COORDINATE_MAX_PX:g}] "
                         f"pixels, got {image_size[0]} {image_size[1]}")

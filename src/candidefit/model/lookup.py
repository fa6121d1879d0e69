"""Where the model file is found and installed (environment, user folder, the shared folder)."""

from __future__ import annotations

import os
from pathlib import Path

from candidefit.errors import InputError
from candidefit.model.candide import CandideModel
from candidefit.model.wfm import parse_wfm, read_wfm
from candidefit.util.atomic import write_file
from candidefit.util.files import MODEL_MAX_BYTES, read_regular_file
from candidefit.util.paths import SHARED_ENV_VAR, checkout_shared_dir, in_source_checkout, shared_dir

__all__ = ["find_model", "load_model", "given_model", "install_model", "user_model_path", "MODEL_ENV_VAR"]

MODEL_ENV_VAR = "CANDIDEFIT_MODEL"
MODEL_FILENAME = "candide3.wfm"

def user_model_path() -> Path:
    """The per-user model location (``platformdirs.user_data_dir('candidefit')/candide3.wfm``)."""
    import platformdirs

    return Path(platformdirs.user_data_dir("candidefit", appauthor=False)) / MODEL_FILENAME


def _repo_shared_path() -> Path:
    return checkout_shared_dir() / "candide3" / MODEL_FILENAME


def model_search_path(path: str | Path | None = None) -> list[tuple[str, Path]]:
    """The places searched for the model, in order, as (how, path) pairs."""
    places = []
    if path is not None and not isinstance(path, (str, os.PathLike)):
        raise InputError(f"path must be a file path, got {path!r}", param="path")
    if path is not None:
        places.append(("explicit path", Path(path)))
    env = os.environ.get(MODEL_ENV_VAR)
    if env:
        places.append((f"${MODEL_ENV_VAR}", Path(env)))
    places.append(("per-user data directory", user_model_path()))
    if os.environ.get(SHARED_ENV_VAR):
        places.append((f"${SHARED_ENV_VAR}", shared_dir() / "candide3" / MODEL_FILENAME))
    if in_source_checkout():  # an installed copy has no repository beside it
        places.append(("../shared beside the repository", _repo_shared_path()))
    return places


def find_model(path: str | Path | None = None) -> Path:
    """Locate the CANDIDE-3 model file: the explicit ``path``, ``$CANDIDEFIT_MODEL``, the per-user
    data directory (:func:`user_model_path`), ``candide3/candide3.wfm`` in ``$CANDIDEFIT_SHARED``,
    then in ``../shared`` beside the repository (run from a source checkout), in that order; an
    explicit path or variable naming a missing file is an error.

    Raises InputError: no model is found; the message lists every place looked at and how to provide one."""
    places = model_search_path(path)
    for how, p in places:
        if p.is_file():
            return p
        if how in ("explicit path", f"${MODEL_ENV_VAR}"):
            if p.exists():  # a directory or special file: let read_wfm say what it is
                return p
            raise InputError(f"model file not found ({how})", p)
    looked = "; ".join(f"{how}: {p}" for how, p in places)
    # 'path' is this function's argument, the message's first word: a front end names it its own way (the
    # command line's --model) through InputError.param; 'PATH' (upper case) is a placeholder
    raise InputError(
        "path not given and no CANDIDE-3 model found (looked at " + looked + "); give the model file's path, "
        f"set {MODEL_ENV_VAR}=PATH, or run 'candidefit model install PATH'.", param="path",
    )


def load_model(path: str | Path | None = None) -> CandideModel:
    """Find (:func:`find_model`) and read (:func:`read_wfm`) the model; every call reads the file
    (about 6 ms, nothing cached): read it once and pass it on to fit many faces.

    Raises InputError: no model found, or the file is not a valid ``.wfm`` (naming the file and line).

    >>> model = load_model()
    >>> model.vertices.shape, model.triangles.shape
    ((113, 3), (184, 3))
    """
    return read_wfm(find_model(path).resolve())


def given_model(model: CandideModel | None) -> CandideModel:
    """``model``, or :func:`load_model`'s for None; InputError naming ``model`` for anything else."""
    if model is None:
        return load_model()
    if not isinstance(model, CandideModel):
        raise InputError(f"model must be a CandideModel, got {type(model).__name__}", param="model")
    return model


def install_model(source: str | Path, dest: str | Path | None = None) -> Path:
    """Validate ``source`` (a ``.wfm``; nothing is written if it is invalid) and copy it atomically
    to ``dest`` (default :func:`user_model_path`); returns where it was installed."""
    source = Path(source)
    data = read_regular_file(source, MODEL_MAX_BYTES, "model")
    parse_wfm(data, source)  # validates; raises InputError naming the file and line
    dest = Path(dest) if dest is not None else user_model_path()
    return write_file(dest, data)

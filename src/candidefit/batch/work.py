"""What runs on a Dask worker: the batch's settings (:class:`BatchConfig`), the worker's state
(:class:`WorkerState`) and the task :func:`run_unit`."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from candidefit.batch.units import (
    FACE_COLUMNS,
    TAIL_COLUMNS,
    WorkUnit,
    error_message,
    face_row,
)
from candidefit.fit.options import FitOptions
from candidefit.io.tables import parquet_bytes
from candidefit.util.paths import shown_path

__all__ = ["DetectorSpec", "BatchConfig", "WorkerState", "run_unit", "partition_warnings", "columns", "arrow_schema",
           "PLUGIN_NAME"]

PLUGIN_NAME = "candidefit-batch"
#: The Parquet metadata key of a unit's warnings (:func:`partition_warnings`).
_WARNINGS_KEY = "candidefit.warnings"
#: Settings of :class:`BatchConfig` added after the first release, with their defaults.
ADDED_SETTINGS: dict[str, Any] = {"video_chunk": 3000, "group": None}


@dataclass(frozen=True)
class DetectorSpec:
    """How a worker makes its face detector (:func:`candidefit.photo.detectors.make_detector`)."""

    name: str = "dlib"
    upsample: int | None = None
    cnn: bool = False

    def make(self):
        """A new detector (:func:`candidefit.photo.detectors.make_detector`)."""
        from candidefit.photo.detectors import make_detector

        return make_detector(self.name, upsample=self.upsample, cnn=self.cnn)

    def validated(self) -> DetectorSpec:
        """The same spec; :class:`InputError` naming the ``param`` for an unknown name or bad settings."""
        from candidefit.photo.detectors import check_detector_settings

        check_detector_settings(self.name, self.upsample, self.cnn)
        return self


@dataclass(frozen=True)
class BatchConfig:
    """The settings of a batch that change its rows (their fingerprint guards a dataset); ``group``
    ``"subject"`` fits a MUCT table's faces of one subject with one shared shape; ``overlays`` and
    ``out`` are not in the fingerprint.

    >>> BatchConfig(every=2).fingerprint() == BatchConfig().fingerprint()
    False
    """

    options: FitOptions = FitOptions()
    detector: DetectorSpec = DetectorSpec()
    all_faces: bool = False
    min_score: float | None = None
    every: int = 1
    image_size: tuple[int, int] | None = None
    scheme: str = "ibug68"
    chunk_size: int = 250
    video_chunk: int = 3000
    max_pixels: int = 40_000_000
    group: str | None = None
    overlays: bool = False
    out: str = "."

    def fingerprint_fields(self) -> dict[str, Any]:
        """The settings that shape the rows, as JSON (:data:`ADDED_SETTINGS` only off their default)."""
        d = dataclasses.asdict(self)
        d.pop("out")
        d.pop("overlays")
        for name, default in ADDED_SETTINGS.items():
            if d[name] == default:
                d.pop(name)
        return json.loads(json.dumps(d, default=list))

    def fingerprint(self) -> str:
        """SHA-256 (hex, 16 digits) of :meth:`fingerprint_fields`."""
        text = json.dumps(self.fingerprint_fields(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


class WorkerState:
    """A worker's model, Fitters (one setup per scheme and options) and detector."""

    def __init__(self, model):
        from candidefit.fit.fitter import Fitters

        self.model = model
        self.fitters = Fitters(model)
        self._detectors: dict[DetectorSpec, Any] = {}
        self._muct: dict[tuple, Any] = {}

    def muct_fitter(self, available, options: FitOptions):
        """The Fitter of the ``muct68`` pairs of the points ``available``, made once per worker."""
        key = (available.tobytes(), options)
        fitter = self._muct.get(key)
        if fitter is None:
            from candidefit.fit.schemes import muct68

            fitter = self._muct[key] = self.fitters.get(muct68().restricted(available), options)
        return fitter

    def detector(self, config: BatchConfig):
        """The detector of ``config`` (made at its first use on this worker: dlib loads its model once)."""
        spec = config.detector
        if spec not in self._detectors:
            self._detectors[spec] = spec.make()
        return self._detectors[spec]

    def write_overlay(self, fit, config: BatchConfig, unit: WorkUnit, name: str) -> str:
        """A photo's overlay, JSON and meshes in ``OUT/_overlays/INPUT/NAME*`` (``name``: the one the
        plan gave it, distinct within the input; ValueError for none); the overlay PNG's path
        relative to ``OUT`` (empty: none drawn)."""
        from candidefit.photo.outputs import write_outputs

        if not name:
            raise ValueError("an overlay set without a planned name")
        folder = Path("_overlays") / unit.input
        written = write_outputs(fit, Path(config.out) / folder, name=name, model=self.model)
        png = written["outputs"]["overlay"]
        return (folder / Path(png).name).as_posix() if png else ""


def _state(model) -> WorkerState:
    """This worker's state (the plugin's), or a new one outside a Dask worker."""
    try:
        from distributed import get_worker

        plugin = get_worker().plugins.get(PLUGIN_NAME)
    except (ImportError, ValueError):  # not on a worker
        plugin = None
    state = getattr(plugin, "state", None)
    return state if state is not None else WorkerState(model)


def columns(model) -> list[str]:
    """The dataset's columns, in order (without the ``input`` partition column)."""
    from candidefit.photo.rows import POSE_SE_COLUMNS, se_columns

    return [*FACE_COLUMNS, *model.shape_unit_ids, *model.animation_unit_ids, *POSE_SE_COLUMNS, *se_columns(model),
            *TAIL_COLUMNS]


def arrow_schema(model, grouped: bool = False):
    """The Arrow schema of every partition (``grouped``: with the ``person`` column)."""
    import pyarrow as pa

    types = {"chunk": pa.int32(), "row": pa.int32(), "source": pa.string(), "item": pa.string(),
             "line": pa.int64(), "frame": pa.int64(), "face": pa.int32(), "n_detected": pa.int32(),
             "e_flip": pa.int32(), "converged": pa.bool_(), "method": pa.string(), "warnings": pa.string(),
             "error": pa.string(), "overlay": pa.string(), "person": pa.string()}
    names = columns(model) + (["person"] if grouped else [])
    return pa.schema([(c, types.get(c, pa.float64())) for c in names])


def run_unit(unit: WorkUnit, config: BatchConfig, model=None) -> bytes:
    """The task of one unit: its rows as Parquet bytes, the fit's warnings in their metadata
    (``model``: outside a Dask worker)."""
    state = _state(model)
    with warnings.catch_warnings(record=True) as caught:  # for the client to report (partition_warnings)
        # every UserWarning (a truncated video), whatever filters a worker forked from the CLI inherited
        warnings.simplefilter("always", UserWarning)
        try:
            rows = unit.rows(state, config)
        except Exception as exc:  # noqa: BLE001 - the unit is recorded as failed
            rows = [face_row(state.model, unit._base(0), error=error_message(exc))]
    schema = arrow_schema(state.model, config.group is not None)
    notes = list(dict.fromkeys(" ".join(str(w.message).split()) for w in caught))
    if notes:
        schema = schema.with_metadata({_WARNINGS_KEY: json.dumps(notes)})
    return _parquet_bytes(rows, schema)


def _parquet_bytes(rows: list[dict[str, Any]], schema) -> bytes:
    """The rows as Parquet bytes of ``schema`` (a text cell that is not UTF-8 with ``\\xff`` escapes:
    Arrow strings are UTF-8); a stage of docs/scripts/batch_stages.py."""
    import pyarrow as pa

    text = {f.name for f in schema if pa.types.is_string(f.type)}
    cells = [{c: shown_path(v) if c in text and isinstance(v := r.get(c), str) else r.get(c) for c in schema.names}
             for r in rows]
    return parquet_bytes(cells, schema.names, schema)


def partition_warnings(data: bytes) -> list[str]:
    """The warnings recorded in a partition's bytes by :func:`run_unit` (one line each)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    meta = pq.read_schema(pa.BufferReader(data)).metadata or {}
    text = meta.get(_WARNINGS_KEY.encode())
    return [str(n) for n in json.loads(text)] if text else []

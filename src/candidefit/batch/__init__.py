"""Collections at scale (docs/batch.md): :func:`run` fits every face of photos, folders, videos,
landmark files and MUCT tables on a Dask cluster into a resumable Parquet dataset, :func:`read`
reads it back. Needs the ``batch`` extra."""

from __future__ import annotations

from candidefit.batch.dataset import read
from candidefit.batch.runner import BatchHooks, BatchSummary, run
from candidefit.batch.work import BatchConfig, DetectorSpec

__all__ = ["run", "read", "BatchConfig", "BatchHooks", "BatchSummary", "DetectorSpec"]

"""Collections at scale: fit every face of photos, folders, videos, landmark files and MUCT
tables on a Dask cluster into a resumable Parquet dataset (docs/batch.md).

- :func:`run` (``candidefit batch``): plan, skip what is on disk, fit the rest, summary;
- :func:`read`: the dataset as a pandas DataFrame;
- :mod:`candidefit.batch.units` the work units, :mod:`candidefit.batch.plan` the inputs,
  :mod:`candidefit.batch.dataset` the partitions and the manifest,
  :mod:`candidefit.batch.work` what runs on a worker.

Needs the ``batch`` extra (``pip install 'candidefit[batch]'``: dask, distributed, pyarrow, pandas).
"""

from __future__ import annotations

from candidefit.batch.dataset import read
from candidefit.batch.runner import BatchHooks, BatchSummary, run
from candidefit.batch.work import BatchConfig, DetectorSpec

__all__ = ["run", "read", "BatchConfig", "BatchHooks", "BatchSummary", "DetectorSpec"]

"""Comparison harness: batch SQTOC vs STPM, locally on a process pool or on a Dask cluster.

:func:`~tscontrol.compare.harness.run_batch` is the entry point (``tscontrol compare`` is
its CLI); :mod:`~tscontrol.compare.evaluate` holds what runs per case inside a worker.
"""

from tscontrol.compare.harness import BatchResult, CompareConfig, run_batch  # noqa: F401

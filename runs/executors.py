"""Where independent tasks run: a local process pool or a Dask cluster, one code path.

A sweep's tasks (:mod:`runs.sweep`) and a run's replicas (:mod:`runs.pipeline`) are
submitted to a :class:`concurrent.futures.Executor`: a ``ProcessPoolExecutor``
(``spawn``: no state shared with the parent) or the executor of a
``dask.distributed.Client``.
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib


def make_executor(workers=2, scheduler=None):
    """A process pool, or the executor of a Dask client connected to ``scheduler``."""
    if scheduler is None:
        import multiprocessing as mp

        return cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")), None
    from dask.distributed import Client

    client = Client(scheduler) if isinstance(scheduler, str) else scheduler
    return client.get_executor(pure=False), client


@contextlib.contextmanager
def open_executor(workers=2, scheduler=None):
    """:func:`make_executor` for a ``with`` block: shut down (and a client it made closed) after."""
    executor, client = make_executor(workers, scheduler)
    try:
        yield executor
    finally:
        executor.shutdown(wait=True)
        if client is not None and isinstance(scheduler, str):
            client.close()

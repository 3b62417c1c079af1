"""Dask clients: an embedded LocalCluster sized to the machine, or an existing cluster."""

from __future__ import annotations

import logging
import os
from contextlib import contextmanager
from typing import Iterator

from pipeline.errors import PipelineError

log = logging.getLogger(__name__)


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator["object"]:
    """Yield a `distributed.Client`.

    With `scheduler` (tcp://HOST:PORT) connect to an existing cluster: its workers need the package
    installed and the same view of the input and output paths. Without, start a LocalCluster of
    `workers` single-threaded worker processes (default: one per core).
    """
    from distributed import Client, LocalCluster

    if not log.isEnabledFor(logging.DEBUG):
        for name in ("distributed", "tornado"):
            logging.getLogger(name).setLevel(logging.WARNING)

    if scheduler:
        try:
            client = Client(scheduler, timeout="30s")
        except OSError as err:
            raise PipelineError(f"cannot reach the dask scheduler at {scheduler}: {err}") from None
        try:
            log.info("connected to %s (%d workers)", scheduler, len(client.scheduler_info()["workers"]))
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.WARNING)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()

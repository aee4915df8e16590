"""The Dask cluster that campaigns and λ sweeps run on (Dask is the optional extra
``arccm[campaign]``)."""

from __future__ import annotations

from .errors import ArccmError

WAIT_FOR_WORKERS = 10.0  # seconds an existing scheduler gets to show one worker


def dask_client(workers: int, scheduler: str | None):
    """(client, local cluster or None): a local cluster of ``workers`` single-threaded
    processes, or the scheduler at ``scheduler`` once it shows a worker."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ArccmError(
            "arccm campaign and --lam-sweep need Dask: pip install 'arccm[campaign]' (dask[distributed])"
        ) from None
    if scheduler:
        try:
            client = _connect(Client, scheduler)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise ArccmError(
                f"the Dask scheduler {scheduler} does not answer ({type(exc).__name__}); start "
                "one with 'dask scheduler' and 'dask worker ADDRESS' or use --workers; the "
                "address looks like tcp://host:8786"
            ) from None
        try:
            client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS)
        except (OSError, TimeoutError) as exc:
            client.close()
            raise ArccmError(
                f"the Dask scheduler {scheduler} has no workers ({type(exc).__name__}); start "
                f"one with 'dask worker {scheduler}'"
            ) from None
        return client, None
    cluster = LocalCluster(  # the scheduler's HTTP server on a free loopback port: it always
        n_workers=workers,  # starts, and on a fixed port it meets other clusters
        threads_per_worker=1,
        processes=True,
        dashboard_address="127.0.0.1:0",
    )
    return Client(cluster), cluster


def _connect(Client, scheduler: str):
    """``Client(scheduler)``, tried twice when Dask's own event-loop thread fails to start
    (it waits 10 s for that thread and then asserts; seen on a loaded machine)."""
    for attempt in (1, 2):
        try:
            return Client(scheduler, timeout="5s")
        except AssertionError:
            if attempt == 2:
                raise ArccmError(
                    "Dask could not start its event loop (the machine may be overloaded); try again"
                ) from None

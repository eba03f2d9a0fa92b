"""Dask worker plugins of ``--workers N`` (imported only where a Dask cluster is asked for)."""

from __future__ import annotations

from distributed import WorkerPlugin


class OneImageThread(WorkerPlugin):
    """OpenImageIO's and OpenEXR's thread pools at one thread in the worker (as Dask's nanny sets
    OpenMP's, MKL's and OpenBLAS's).  Their default, a thread per core each, only contends with
    the other workers: the tasks are the parallelism.  ``--workers N`` registers it on its local
    cluster.  The nanny's environment is not used for it, because the nanny also sets that
    environment in the process that starts it (the client's)."""

    name = "vdbflow-one-image-thread"

    def setup(self, worker=None):
        from ..adapters.oiio import use_one_thread

        use_one_thread()

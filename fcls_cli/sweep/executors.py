"""Where the points run: local processes (default) or a Dask distributed cluster.

Both are ``concurrent.futures`` executors (Dask's through ``Client.get_executor``), so the
driver (:func:`fcls_cli.sweep.run.run_sweep`) is the same for both. A point's result
depends on the point alone (its seed is derived from the study's), never on where or
in which order it ran, so every executor and worker count gives the same table.
"""

from __future__ import annotations

import os
import re
import signal
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from fcls_cli.errors import UsageError

SCHEDULER_RE = re.compile(r"^(tcp|tls|inproc|ucx)://\S+$|^local:(\d+)$")


def _ignore_sigint():
    """Worker processes leave Ctrl-C (and SIGHUP, SIGQUIT) to the sweep, which stops
    them."""
    from fcls_cli.interrupt import SIGNALS

    for sig in SIGNALS:
        if sig != signal.SIGTERM:
            signal.signal(sig, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class LocalExecutor:
    """A pool of ``workers`` processes (restarted if one of them is lost)."""

    kind = "local"
    lost_errors = (BrokenProcessPool,)  # a worker process died: the pool is restarted
    point_errors = ()

    def __init__(self, workers=None):
        self.workers = int(workers or os.cpu_count() or 1)
        self.pool = None
        self.start()

    def start(self):
        self.pool = ProcessPoolExecutor(max_workers=self.workers, initializer=_ignore_sigint)

    def restart(self):
        self.close(wait=False)
        self.start()

    def submit(self, fn, arg):
        return self.pool.submit(fn, arg)

    def close(self, wait=True):
        if self.pool is not None:
            self.pool.shutdown(wait=wait, cancel_futures=True)
            self.pool = None

    def describe(self):
        return f"{self.workers} local worker process{'es' if self.workers != 1 else ''}"


class DaskExecutor:
    """A Dask distributed client: ``tcp://HOST:PORT`` of a running scheduler, or
    ``local:N`` (a LocalCluster of N single-threaded worker processes, started here).

    Workers of a running scheduler are the user's: start them with
    ``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False`` (Dask's profiler otherwise costs
    about 20 % of the rate). A lost worker's points are run again by the scheduler on the
    others (Dask's own rescheduling); a point that kills workers repeatedly ends as
    Dask's ``KilledWorker`` and is recorded as that point's error.
    """

    kind = "dask"

    def __init__(self, address):
        try:
            import dask
            from distributed import Client, LocalCluster
            from distributed.scheduler import KilledWorker
        except ImportError:
            raise UsageError("--scheduler needs Dask's distributed: pip install 'fcls[dask]'") \
                from None
        self.lost_errors = ()  # the scheduler itself reschedules a lost worker's points
        self.point_errors = (KilledWorker,)  # a point that killed workers repeatedly
        self.cluster = None
        self.address = address
        m = SCHEDULER_RE.match(address)
        if not m:
            raise UsageError(f"--scheduler {address!r}: expected tcp://HOST:PORT or local:N")
        try:
            if m.group(2):
                n = int(m.group(2))
                if n < 1:
                    raise UsageError("--scheduler local:N: N must be >= 1")
                # the workers' statistical profiler samples every thread every 10 ms:
                # off, it costs about 20 % of the points' rate (python -m
                # fcls_cli.sweep.bench)
                with dask.config.set({"distributed.worker.profile.enabled": False}):
                    self.cluster = LocalCluster(n_workers=n, threads_per_worker=1,
                                                processes=True, dashboard_address=":0")
                self.client = Client(self.cluster)
            else:
                self.client = Client(address, timeout=20)
        except OSError as exc:
            raise UsageError(f"--scheduler {address}: cannot connect ({exc})") from None
        self.executor = self.client.get_executor(pure=False)
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))

    def submit(self, fn, arg):
        return self.executor.submit(fn, arg)

    def restart(self):
        pass

    def close(self, wait=True):
        try:
            self.executor.shutdown(wait=False)
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

    def describe(self):
        n = len(self.client.scheduler_info().get("workers", {}))
        where = "a local Dask cluster" if self.cluster is not None else f"Dask on {self.address}"
        return f"{where} ({n} worker{'s' if n != 1 else ''})"


def make_executor(workers=None, scheduler=None):
    """The executor of ``--workers N`` / ``--scheduler ADDRESS`` (checked first:
    :func:`fcls_cli.validate.sweep_workers`)."""
    from fcls_cli.validate import sweep_workers

    sweep_workers(workers, scheduler)
    if scheduler:
        return DaskExecutor(scheduler)
    return LocalExecutor(workers)

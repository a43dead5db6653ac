"""Executors of a sweep's chunks: here, in worker processes, or on dask.

Split from :mod:`workbench.sweep` (which plans the chunks and reduces their results): each
executor takes the chunk function (``work``, a picklable top-level function), the chunks and
a progress bar, and returns the chunks' results in order. What they share: one BLAS thread
per worker (:data:`SINGLE_THREADED_BLAS`), Ctrl-C handled by the parent only (the workers
are started with SIGINT blocked), and workers stopped at once when a chunk fails.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable

from .errors import WorkbenchError

__all__ = ["EXECUTORS", "SINGLE_THREADED_BLAS", "run_local", "run_processes", "run_dask", "dask_client", "mp_context",
           "worker_environment"]

EXECUTORS = ("local", "processes", "dask")


def run_local(work: Callable, chunks: list, bar) -> list:
    """``work(chunk, bar)`` for every chunk, here (the bar advances inside ``work``)."""
    return [work(c, bar) for c in chunks]


def mp_context():
    import multiprocessing

    # forkserver where there is one: fork would copy this process's threads' locks (tqdm,
    # BLAS) into the workers; spawn works everywhere but re-imports per worker
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


#: BLAS threads per worker process: the batched products are (N, 2) × (2, 2) up to (N, 7) × (7, 2),
#: too small to gain from threads, and two workers with two BLAS threads each oversubscribe two
#: cores (dask's nanny sets the same for its workers).
SINGLE_THREADED_BLAS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


#: For the processes started inside :func:`worker_environment`, the multiprocessing resource
#: tracker among them: after a Ctrl-C the pool's workers are terminated, the queues' semaphores
#: are left to the tracker, which unlinks them at shutdown but says so in a UserWarning on the
#: terminal; an interrupted sweep says one line, the CLI's (nothing is left behind either way).
QUIET_TRACKER = {"PYTHONWARNINGS": "ignore::UserWarning:multiprocessing.resource_tracker"}


@contextlib.contextmanager
def environment_defaults(env: dict[str, str]):
    """``env`` in ``os.environ`` inside the block where the user has not set it; restored after.

    Parameters
    ----------
    env : dict of str to str
        Variable names and the values they take unless already set.
    """
    old = {k: os.environ.get(k) for k in env}
    for k, v in env.items():
        os.environ.setdefault(k, v)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def worker_environment():
    """:data:`SINGLE_THREADED_BLAS` and :data:`QUIET_TRACKER` for processes started inside (a user's own setting wins)."""
    return environment_defaults({**SINGLE_THREADED_BLAS, **QUIET_TRACKER})


@contextlib.contextmanager
def _sigint_blocked():
    """SIGINT blocked in this thread while worker processes (and threads) are started inside.

    Why: a terminal's Ctrl-C goes to the whole process group; a worker that receives it dies
    with a KeyboardInterrupt traceback of its own. Processes and threads inherit the signal
    mask, so workers started in here never see SIGINT; the parent, unblocked afterwards,
    gets it (a Ctrl-C meanwhile is held and delivered then) and shuts the workers down.
    """
    import signal

    if not hasattr(signal, "pthread_sigmask"):  # not POSIX: the workers' initializer ignores SIGINT instead
        yield
        return
    from multiprocessing import resource_tracker

    # started first: its start unblocks SIGINT in the calling thread, undoing the block below
    resource_tracker.ensure_running()
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the parent's to handle."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _terminate_pool(pool) -> None:
    """Stop a ProcessPoolExecutor's workers now (shutdown alone waits for the running chunks)."""
    stop = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if stop is not None:
        stop()
        return
    for proc in list(getattr(pool, "_processes", {}).values()):
        with contextlib.suppress(OSError, AttributeError):
            proc.terminate()


def run_processes(work: Callable, chunks: list, bar, *, workers: int) -> list:
    """``work(chunk)`` for every chunk in ``workers`` processes; the bar advances by ``chunk.scenario_steps``."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    out: list[dict | None] = [None] * len(chunks)
    with worker_environment(), _sigint_blocked():
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp_context(), initializer=_ignore_sigint)
        try:  # the workers start as the chunks are submitted (one per chunk up to `workers`)
            futures = {pool.submit(work, c): i for i, c in enumerate(chunks)}
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    try:
        for fut in as_completed(futures):
            i = futures[fut]
            out[i] = fut.result()
            bar.update(chunks[i].scenario_steps)
    except BaseException:  # Ctrl-C, or a chunk failed: nothing more to wait for
        _terminate_pool(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return out


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int):
    """A dask client: of the running scheduler at ``scheduler``, else of a LocalCluster of ``workers`` processes."""
    import logging

    try:
        # imported with SIGINT blocked: the import starts dask's loop thread, which later starts
        # the workers, and threads and processes inherit the mask (see _sigint_blocked)
        with _sigint_blocked():
            from dask.distributed import Client, LocalCluster
    except ImportError:
        raise WorkbenchError("the dask executor needs the optional extra: python -m pip install -e '.[dask]'") from None

    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise WorkbenchError(f"cannot reach the dask scheduler at {scheduler} ({type(exc).__name__}: "
                                 f"{exc})") from None
        with client:  # someone else's cluster: on Ctrl-C only our futures go (see run_dask)
            yield client
        return
    saved: dict[str, int] = {}
    try:
        with contextlib.ExitStack() as stack:
            with _sigint_blocked():  # the cluster's loop thread and worker processes never see Ctrl-C
                cluster = stack.enter_context(LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                           dashboard_address=None, silence_logs=logging.ERROR))
                client = stack.enter_context(Client(cluster))
            try:
                yield client
            except KeyboardInterrupt:
                # the workers, busy inside a chunk, lose the scheduler as the cluster closes and log
                # every heartbeat that fails; an interrupted sweep says one line, the CLI's
                with contextlib.suppress(Exception):
                    client.run(_silence_logs)
                saved = _silence_logs()
                raise
    finally:
        for name, level in saved.items():  # this process's loggers as they were
            logging.getLogger(name).setLevel(level)


def _silence_logs() -> dict[str, int]:
    """Mute dask's loggers (and the event loop's) in this process; returns their former levels."""
    import logging

    saved = {}
    for name in ("distributed", "tornado", "asyncio"):
        log = logging.getLogger(name)
        saved[name] = log.level
        log.setLevel(logging.CRITICAL + 1)
    return saved


def run_dask(work: Callable, chunks: list, bar, *, client) -> list:
    """``work(chunk)`` for every chunk on a dask ``client``; the bar advances by ``chunk.scenario_steps``."""
    from dask.distributed import as_completed

    futures = client.map(work, chunks, pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    try:
        for fut in as_completed(futures):
            i = index[fut.key]
            bar.update(chunks[i].scenario_steps)
        return client.gather(futures)
    finally:
        with contextlib.suppress(Exception):
            client.cancel(futures)

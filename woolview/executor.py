"""One executor for woolview's parallel work: batch registration, eval's pairs x methods
and a generation of material candidates.

An :class:`Executor` runs a top-level function over items and streams back
``(item, result)`` as each task finishes, where ``result`` is the exception a task
raised in place of its value: a task that fails is recorded by the caller, never
retried and never fatal. Two implementations:

- :class:`SerialExecutor` runs the tasks one after another in this process (tests,
  ``--workers 0``, the desktop app's dataset export). Tasks see the caller's cancel
  token through :func:`current_cancel`.
- :class:`DaskExecutor` runs them on a Dask cluster (``dask[distributed]``): an
  embedded ``LocalCluster`` of worker processes sized to the machine, or an existing
  cluster given by its scheduler address. Tasks and their items are pickled, so a task
  is a top-level function over paths and plain dicts that reads its images on the
  worker. A worker that dies mid-task (killed, out of memory) has its tasks run again
  on another worker by the scheduler (up to ``distributed.scheduler.allowed-failures``
  deaths, then the task fails with ``KilledWorker``); a task that *raises* is not
  retried. On a machine with GPUs the first workers are bound to one GPU each
  (``CUDA_VISIBLE_DEVICES``) and offer the worker resource ``GPU=1``, so tasks
  submitted with ``resources={"GPU": 1}`` run one per GPU.

Library code takes an executor as an argument rather than building one (the command
line builds it with :func:`make_executor`); the material fit of :mod:`woolview.physics`
runs a generation of candidates as, say::

    gpu = {"GPU": 1} if executor.offers({"GPU": 1}) else None
    for params, loss in executor.map_unordered(candidate_loss, generation, resources=gpu):
        ...  # loss is a float, or the exception that candidate raised

``distributed`` is imported only when a :class:`DaskExecutor` is made; this module
imports nothing of woolview but :mod:`woolview.core`.
"""

from __future__ import annotations

import contextvars
import importlib.util
import logging
import os
import queue
import shutil
import socket
import subprocess
import sys
import traceback
import uuid
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

from .core.errors import Cancelled, WoolviewError
from .core.progress import CancelArg, check_cancel

__all__ = ["DaskExecutor", "Executor", "ExecutorError", "SerialExecutor", "current_cancel",
           "current_worker", "default_worker_count", "failure_message", "make_executor",
           "total_memory", "visible_gpus"]

T = TypeVar("T")

WORKER_BASE_BYTES = 256 << 20
"""Memory of a worker process before its first task (Python, numpy, OpenCV, numba)."""
_POLL_SECONDS = 0.1
"""How often a waiting :meth:`DaskExecutor.map_unordered` looks at its cancel token."""

_task_cancel: contextvars.ContextVar[CancelArg] = contextvars.ContextVar(
    "woolview_task_cancel", default=None)


class ExecutorError(WoolviewError):
    """The executor cannot run the work: a bad worker count, an unreachable scheduler,
    a resource no worker offers."""


def current_cancel() -> CancelArg:
    """The cancel token that applies inside the running task.

    Under :class:`SerialExecutor` this is the ``cancel`` given to
    :meth:`~Executor.map_unordered`, so a long task in this process stops when its
    caller cancels; on a Dask worker it is None (the caller stops waiting, cancels
    the tasks not yet finished, and a running task ends unobserved).
    """
    return _task_cancel.get()


def failure_message(exc: BaseException) -> str:
    """One line for a user about a task's failure: the message of a
    :class:`~woolview.core.errors.WoolviewError` (bad input), else the exception's
    type, message and the line that raised it; a task whose workers kept dying says so."""
    if isinstance(exc, WoolviewError):
        return str(exc)
    name = type(exc).__name__
    if name == "KilledWorker":
        return ("every worker that ran this task died (out of memory, or killed); see the "
                f"worker logs: {exc}")
    frames = traceback.extract_tb(exc.__traceback__) if exc.__traceback__ else []
    where = f" ({frames[-1].filename}:{frames[-1].lineno} in {frames[-1].name})" if frames else ""
    return f"{name}: {exc}{where}"


def current_worker() -> str:
    """Who is running this code: the Dask worker's address inside a Dask task, else
    ``host:pid`` of this process."""
    if "distributed" in sys.modules:
        try:
            from distributed import get_worker

            return str(get_worker().address)
        except (ValueError, ImportError, AttributeError):
            pass
    return f"{socket.gethostname()}:{os.getpid()}"


# ---------------------------------------------------------------------------
# the machine


def _cpu_count() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def total_memory() -> int:
    """Bytes of memory of this machine (its cgroup limit where lower)."""
    try:
        import psutil

        mem = int(psutil.virtual_memory().total)
    except ImportError:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path, encoding="ascii") as fh:
                text = fh.read().strip()
        except OSError:
            continue
        if text.isdigit() and 0 < int(text) < mem:
            mem = int(text)
    return mem


def default_worker_count(threads_per_worker: int = 1, *, task_bytes: int = 0) -> int:
    """Worker processes a ``LocalCluster`` of this machine gets: one per
    ``threads_per_worker`` cores, fewer where memory would not hold a task per thread.

    Parameters
    ----------
    threads_per_worker : tasks each worker runs at a time
    task_bytes : peak memory of one task, bytes (0: memory is no limit)
    """
    n = max(1, _cpu_count() // max(1, threads_per_worker))
    if task_bytes > 0:
        per_worker = WORKER_BASE_BYTES + threads_per_worker * task_bytes
        n = min(n, max(1, int(0.9 * total_memory()) // per_worker))
    return n


def visible_gpus() -> list[str]:
    """The GPUs this process may use, as ``CUDA_VISIBLE_DEVICES`` entries.

    ``CUDA_VISIBLE_DEVICES`` where it is set (empty or ``-1``: none), else the GPUs
    ``nvidia-smi -L`` lists; none where there is no NVIDIA driver.
    """
    env = os.environ.get("CUDA_VISIBLE_DEVICES")
    if env is not None:
        ids = [s.strip() for s in env.split(",") if s.strip()]
        return [] if not ids or ids[0].startswith("-") else ids
    exe = shutil.which("nvidia-smi")
    if exe is None:
        return []
    try:
        out = subprocess.run([exe, "-L"], capture_output=True, text=True, timeout=10,
                             check=False)
    except (OSError, subprocess.SubprocessError):
        return []
    if out.returncode != 0:
        return []
    return [str(k) for k, line in enumerate(out.stdout.splitlines())
            if line.startswith("GPU ")]


# ---------------------------------------------------------------------------
# the interface


class Executor(ABC):
    """Runs a top-level function over items, streaming results as tasks finish.

    Use it as a context manager (or call :meth:`close`): a Dask executor owns a
    client and, for a local cluster, the worker processes.
    """

    in_process: bool = False
    """Tasks run in this process (nothing is pickled; callbacks may travel in items)."""

    @abstractmethod
    def map_unordered(
        self,
        fn: Callable[[T], Any],
        items: Iterable[T],
        *,
        resources: dict[str, float] | None = None,
        cancel: CancelArg = None,
        label: Callable[[T], str] | None = None,
    ) -> Iterator[tuple[T, Any]]:
        """Run ``fn(item)`` for every item; yield ``(item, result)`` as each finishes.

        Parameters
        ----------
        fn : a top-level (picklable) function of one item
        items : the tasks' arguments: paths, numbers, plain dicts (picklable)
        resources : worker resources each task needs, e.g. ``{"GPU": 1}``: it runs
            only on a worker offering them, as many at a time as the worker has
        cancel : CancelToken or callable; checked between results. When it is set,
            the tasks not yet finished are cancelled and :class:`Cancelled` raised.
        label : names a task after its item (Dask keys, the dashboard)

        Yields
        ------
        (item, result)
            ``result`` is ``fn(item)``, or the exception the task raised (or, on a
            cluster, ``KilledWorker`` when its workers kept dying). Order: as tasks
            finish (in the given order for :class:`SerialExecutor`).

        Raises
        ------
        Cancelled
            ``cancel`` was set, or a task raised ``Cancelled``.
        ExecutorError
            ``resources`` that no worker offers.
        """

    @property
    @abstractmethod
    def slots(self) -> int:
        """Tasks the executor runs at a time (the workers' threads)."""

    @property
    def dashboard_link(self) -> str | None:
        """Address of the Dask dashboard, where one is up."""
        return None

    def offers(self, resources: dict[str, float]) -> bool:
        """Whether tasks asking for ``resources`` (e.g. ``{"GPU": 1}``) can run here."""
        return True

    @abstractmethod
    def describe(self) -> str:
        """Where the tasks run, for a user: a noun phrase ("a local Dask cluster of 2
        worker processes x 1 thread (tcp://...)")."""

    def close(self) -> None:
        """Release the workers (a local cluster's processes stop)."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SerialExecutor(Executor):
    """Every task in this process, one after another, in the order given.

    Resources are not checked (the process has what it has). Inside a task,
    :func:`current_cancel` returns the ``cancel`` of the call.
    """

    in_process = True

    def map_unordered(self, fn, items, *, resources=None, cancel=None, label=None):
        for item in items:
            check_cancel(cancel)
            token = _task_cancel.set(cancel)
            try:
                result = fn(item)
            except Cancelled:
                raise
            except Exception as exc:  # recorded by the caller, as on a cluster
                result = exc
            finally:
                _task_cancel.reset(token)
            yield item, result
        check_cancel(cancel)

    @property
    def slots(self) -> int:
        return 1

    def describe(self) -> str:
        return "this process, one task at a time"


class DaskExecutor(Executor):
    """Tasks on a Dask cluster: an embedded ``LocalCluster`` or an existing one.

    Parameters
    ----------
    scheduler : address of a running scheduler (``tcp://host:8786``); None starts a
        ``LocalCluster`` of worker processes on this machine
    n_workers : local worker processes (default :func:`default_worker_count`)
    threads_per_worker : tasks each local worker runs at a time
    memory_limit : bytes (or a Dask size string, ``"4GiB"``) per local worker; the
        worker's nanny restarts a worker that grows past 95 % of it, and its task
        runs again elsewhere. Default: the machine's memory shared by the workers.
    task_bytes : peak memory of one task, for the default worker count
    gpus : ``CUDA_VISIBLE_DEVICES`` entries to bind local workers to, one each
        (default :func:`visible_gpus`); those workers offer the resource ``GPU=1``
        and the others see no GPU. An entry may repeat: ``["0", "0"]`` binds two
        workers to GPU 0, so two GPU tasks share it at a time
    allowed_failures : worker deaths a task may cause before it fails with
        ``KilledWorker`` (local cluster; default Dask's 3)
    worker_saturation : tasks a local worker is handed per thread before one ends
        (``distributed.scheduler.worker-saturation``). 1.0: a task waits at the
        scheduler until a thread is free, so none is stuck behind a long one while
        another worker idles; it costs one scheduler round trip per task, which
        matters only for tasks of milliseconds (Dask's default 1.1 pipelines them).
    connect_timeout : seconds to reach ``scheduler``

    Raises
    ------
    ExecutorError
        A bad count, or the scheduler cannot be reached.
    """

    def __init__(
        self,
        *,
        scheduler: str | None = None,
        n_workers: int | None = None,
        threads_per_worker: int = 1,
        memory_limit: int | str | None = None,
        task_bytes: int = 0,
        gpus: list[str] | int | None = None,
        allowed_failures: int | None = None,
        worker_saturation: float = 1.0,
        connect_timeout: float = 10.0,
    ) -> None:
        import dask
        from distributed import Client

        self._cluster = None
        self._gpus: list[str] = []
        if threads_per_worker < 1:
            raise ExecutorError(f"threads per worker must be at least 1, not {threads_per_worker}")
        if scheduler is not None:
            try:
                self.client = Client(scheduler, timeout=connect_timeout, set_as_default=False)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ExecutorError(f"cannot reach the Dask scheduler at {scheduler}: "
                                    f"{exc}") from None
            self._address = scheduler
            return
        if n_workers is not None and n_workers < 1:
            raise ExecutorError(f"a local cluster needs at least 1 worker, not {n_workers}")
        self._gpus = (visible_gpus() if gpus is None else
                      [str(k) for k in range(gpus)] if isinstance(gpus, int) else list(gpus))
        n = n_workers or max(default_worker_count(threads_per_worker, task_bytes=task_bytes),
                             len(self._gpus))
        self._gpus = self._gpus[:n]
        if isinstance(memory_limit, str):
            from dask.utils import parse_bytes

            try:
                memory_limit = int(parse_bytes(memory_limit))
            except (ValueError, TypeError):
                raise ExecutorError(f"memory limit {memory_limit!r} is no size (give e.g. "
                                    "4GiB or 1500MB)") from None
        if memory_limit is not None and memory_limit < WORKER_BASE_BYTES:
            raise ExecutorError(f"a memory limit of {memory_limit} bytes per worker is below "
                                f"what a worker needs before its first task "
                                f"({WORKER_BASE_BYTES >> 20} MiB)")
        limit = memory_limit if memory_limit is not None else total_memory() // n
        overrides: dict[str, Any] = {
            "distributed.scheduler.worker-saturation": float(worker_saturation)}
        if allowed_failures is not None:
            overrides["distributed.scheduler.allowed-failures"] = int(allowed_failures)
        from distributed import LocalCluster

        with dask.config.set(overrides):
            cluster = LocalCluster(
                n_workers=0, threads_per_worker=threads_per_worker, processes=True,
                memory_limit=limit, silence_logs=logging.ERROR,
                dashboard_address=":8787" if _have_bokeh() else ":0",
            )
        try:
            template = cluster.new_spec
            # the machine's cores shared by the workers: OpenCV's and numba's own pools
            # would take them all in each worker (Dask already sets OMP_NUM_THREADS=1
            # and the like)
            share = str(max(1, _cpu_count() // n))
            for k in range(n):
                options = dict(template["options"])
                env = dict(options.get("env") or {})
                env.setdefault("OPENCV_FOR_THREADS_NUM", share)
                env.setdefault("NUMBA_NUM_THREADS", share)
                if k < len(self._gpus):
                    name = f"gpu{k}"
                    env["CUDA_VISIBLE_DEVICES"] = self._gpus[k]
                    options["resources"] = {"GPU": 1}
                else:
                    name = f"worker{k}"
                    if self._gpus:
                        env["CUDA_VISIBLE_DEVICES"] = ""
                options["env"] = env
                options["preload"] = [*(options.get("preload") or []), __name__]
                cluster.worker_spec[name] = {"cls": template["cls"], "options": options}
            cluster.scale(n)
            self.client = Client(cluster, set_as_default=False)
            try:
                self.client.wait_for_workers(n, timeout=120)
            except TimeoutError:
                raise ExecutorError(f"the {n} local Dask workers did not start within 120 s"
                                    ) from None
        except BaseException:
            cluster.close()
            raise
        self._cluster = cluster
        self._address = cluster.scheduler_address
        self._n_local = n
        self._threads = threads_per_worker

    # -- what it is

    @property
    def scheduler_address(self) -> str:
        return self._address

    @property
    def slots(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    @property
    def dashboard_link(self) -> str | None:
        if self._cluster is not None and not _have_bokeh():
            return None
        try:
            services = self.client.scheduler_info().get("services", {})
        except (OSError, TimeoutError):
            return None
        return self.client.dashboard_link if "dashboard" in services else None

    def _workers(self) -> dict[str, dict[str, Any]]:
        """Every worker's information (some Dask versions return five by default)."""
        try:
            info = self.client.scheduler_info(n_workers=-1)
        except TypeError:  # a Dask from before the argument
            info = self.client.scheduler_info()
        return info.get("workers", {})

    def describe(self) -> str:
        if self._cluster is None:
            workers = self._workers()
            threads = sum(w.get("nthreads", 0) for w in workers.values())
            return (f"the Dask cluster at {self._address}: {len(workers)} workers, "
                    f"{threads} threads")
        gpus = f", {len(self._gpus)} bound to a GPU each" if self._gpus else ""
        return (f"a local Dask cluster of {self._n_local} worker processes x "
                f"{self._threads} thread{'s' if self._threads > 1 else ''}{gpus} "
                f"({self._address})")

    # -- running

    def map_unordered(self, fn, items, *, resources=None, cancel=None, label=None):
        items = list(items)
        if not items:
            return
        check_cancel(cancel)
        if resources:
            self._check_resources(resources)
        stem = getattr(fn, "__name__", "task")
        run = uuid.uuid4().hex[:8]
        # one task group per call (Dask groups keys by the words before the first
        # non-letter one): the scheduler then queues the tasks and hands them out as
        # threads free up; the label after the run id names each task on the dashboard
        keys = [f"{stem}-{run}-{k}" + (f"-{_key_safe(label(it))}" if label else "")
                for k, it in enumerate(items)]
        done: queue.SimpleQueue = queue.SimpleQueue()
        futures = self.client.map(fn, items, key=keys, pure=False, retries=0,
                                  resources=resources)
        index = {f.key: k for k, f in enumerate(futures)}
        for f in futures:
            f.add_done_callback(done.put)
        live: dict[int, Any] = dict(enumerate(futures))
        del futures
        try:
            while live:
                check_cancel(cancel)
                try:
                    batch = [done.get(timeout=_POLL_SECONDS)]
                except queue.Empty:
                    continue
                while True:
                    try:
                        batch.append(done.get_nowait())
                    except queue.Empty:
                        break
                batch = [f for f in batch if index[f.key] in live]
                for f, result in self._collect(batch):
                    check_cancel(cancel)
                    k = index[f.key]
                    del live[k]
                    yield items[k], result
        finally:
            pending = list(live.values())
            if pending:
                try:
                    self.client.cancel(pending)
                except Exception:  # the cluster may be gone already; nothing to release
                    pass

    def _collect(self, batch: list) -> Iterator[tuple[Any, Any]]:
        """``(future, result)`` of finished futures: one round trip fetches every
        value; an error comes back as its exception."""
        ok = [f for f in batch if f.status == "finished"]
        values: list[Any] = []
        if ok:
            try:
                values = self.client.gather(ok, errors="raise")
            except Exception:  # a value that cannot be fetched: ask each on its own
                values = []
                for f in ok:
                    try:
                        values.append(f.result())
                    except Exception as exc:
                        values.append(exc)
        yield from zip(ok, values)
        for f in batch:
            if f.status == "finished":
                continue
            if f.status == "error":
                exc = f.exception()
                if isinstance(exc, Cancelled):
                    raise exc
                yield f, exc
            else:  # cancelled by someone else, or lost with the scheduler
                yield f, ExecutorError(f"the Dask cluster dropped the task ({f.status}): its "
                                       "scheduler went away or another client cancelled it")

    def offers(self, resources: dict[str, float]) -> bool:
        """Whether a worker of the cluster now offers ``resources``."""
        return any(all((w.get("resources") or {}).get(name, 0) >= amount
                       for name, amount in resources.items())
                   for w in self._workers().values())

    def _check_resources(self, resources: dict[str, float]) -> None:
        if self.offers(resources):
            return
        wanted = ", ".join(f"{k}={v}" for k, v in resources.items())
        raise ExecutorError(
            f"no worker of {self.describe()} offers the resources {wanted}; start workers "
            f"with `dask worker ... --resources \"{wanted}\"` (a local cluster offers GPU=1 "
            "on each worker bound to a GPU)")

    def close(self) -> None:
        client, self.client = getattr(self, "client", None), None
        if client is not None:
            try:
                client.close()
            except Exception:  # closing a client of a dead cluster must not mask the error
                pass
        cluster, self._cluster = self._cluster, None
        if cluster is not None:
            cluster.close()


def dask_setup(worker: object) -> None:
    """Dask preload hook of a local cluster's workers, run in each worker process as it
    starts (a restarted one too).

    Ctrl-C at a terminal reaches every process of its group: the process that owns the
    cluster handles it (stops waiting, cancels the tasks, closes the cluster), so its
    workers ignore it instead of dying mid-task with a traceback each. A worker whose
    owner is killed outright still exits with it.
    """
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _have_bokeh() -> bool:
    return importlib.util.find_spec("bokeh") is not None


def _key_safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "._/" else "_" for c in str(text))[:80]


def make_executor(
    workers: int | None = None,
    *,
    threads_per_worker: int = 1,
    scheduler: str | None = None,
    memory_limit: int | str | None = None,
    task_bytes: int = 0,
    max_workers: int | None = None,
    workers_per_gpu: int = 1,
) -> Executor:
    """The executor a command line asks for.

    Parameters
    ----------
    workers : 0: :class:`SerialExecutor`; N: a local cluster of N workers; None: a
        local cluster sized to the machine (at most ``max_workers``)
    threads_per_worker, memory_limit, task_bytes : see :class:`DaskExecutor`
    scheduler : address of an existing cluster (then ``workers`` must be None)
    max_workers : cap of the default size (e.g. the number of tasks)
    workers_per_gpu : local workers bound to each visible GPU (:func:`visible_gpus`);
        above 1, GPU tasks share each GPU that many at a time (a small simulation
        leaves most of a GPU idle). The default size is then one worker per binding.

    Raises
    ------
    ExecutorError
        ``workers`` negative, or given together with ``scheduler``; the scheduler
        cannot be reached.
    """
    if workers is not None and workers < 0:
        raise ExecutorError(f"--workers must be 0 (this process) or more, not {workers}")
    if scheduler:
        if workers is not None:
            raise ExecutorError("give either --workers (a local cluster) or --scheduler "
                                "(an existing one), not both")
        return DaskExecutor(scheduler=scheduler)
    if workers_per_gpu < 1:
        raise ExecutorError(f"--workers-per-gpu must be 1 or more, not {workers_per_gpu}")
    if workers_per_gpu > 1 and (scheduler or workers == 0):
        raise ExecutorError("--workers-per-gpu sets up a local cluster; it goes with neither "
                            "--scheduler nor --workers 0")
    if workers == 0:
        return SerialExecutor()
    gpus = None
    if workers_per_gpu > 1:
        gpus = [g for g in visible_gpus() for _ in range(workers_per_gpu)]
        if not gpus:
            raise ExecutorError("--workers-per-gpu needs a GPU, and this machine shows none")
        if workers is None:
            workers = len(gpus)
    if workers is None:
        workers = default_worker_count(threads_per_worker, task_bytes=task_bytes)
        if max_workers is not None:
            workers = max(1, min(workers, max_workers))
    return DaskExecutor(n_workers=workers, threads_per_worker=threads_per_worker,
                        memory_limit=memory_limit, task_bytes=task_bytes, gpus=gpus)

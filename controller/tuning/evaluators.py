"""Where evaluations run: this process, a pool of worker processes, or a Dask cluster.

Every evaluator takes a list of JSON-able tasks (:mod:`controller.tuning.objective`)
and yields ``(index, result)`` as each one finishes, so the caller can write it to
its history at once. A worker that dies never takes the finished evaluations with
it: its task gets ``ok = False`` and an ``error`` saying so, the rest continue.

* :class:`InlineEvaluator`: in this process, one at a time (no isolation; for tests,
  benchmarks and debugging).
* :class:`PoolEvaluator`: :class:`concurrent.futures.ProcessPoolExecutor` with the
  ``spawn`` start method (the work is CPU-bound numba code, so processes, not threads).
  Its workers die with the process that started them, ``kill -9`` included
  (:func:`controller.lifeline.die_with_parent`).
* :class:`DaskEvaluator`: :class:`dask.distributed.Client` to ``--dask ADDRESS``
  (or a given client, e.g. on a ``LocalCluster``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from ..lifeline import die_with_parent, ignore_stop_signals, stop_signals_held
from ..progress import announce_compilation
from .objective import evaluate

Task = Mapping[str, Any]
#: What an evaluator runs per task: :func:`controller.tuning.objective.evaluate`, or
#: another module-level callable (a pool or Dask worker must be able to import it).
Evaluate = Callable[[dict[str, Any]], dict[str, Any]]


class EvaluatorError(RuntimeError):
    """The evaluation back end itself failed (not one point): cluster gone, etc."""


def reason(exc: BaseException) -> str:
    """An exception's text for a message: an OSError's without its ``[Errno N]``
    prefix (its strerror, and the file it names)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror + (f": {str(exc.filename)!r}" if exc.filename else "")
    return str(exc) or type(exc).__name__


def _died(message: str) -> dict[str, Any]:
    return {"ok": False, "error": message, "worker_died": True, "eval_s": float("nan")}


class InlineEvaluator:
    """Evaluate in the calling process, one task at a time (``evaluate`` per task)."""

    label = "inline"
    n_workers = 1

    def __init__(self, evaluate: Evaluate = evaluate) -> None:
        self._evaluate = evaluate

    def map_unordered(self, tasks: Sequence[Task]) -> Iterator[tuple[int, dict[str, Any]]]:
        """Yield ``(i, evaluate(tasks[i]))`` in order."""
        for i, t in enumerate(tasks):
            yield i, self._evaluate(dict(t))

    def close(self) -> None:
        """Nothing to release."""

    def abort(self) -> None:
        """Nothing to stop."""


class PoolEvaluator:
    """A pool of ``n_workers`` spawned worker processes.

    If a worker dies (segfault, ``os._exit``, OOM kill) the pool breaks; the finished
    results are kept, a fresh pool is started and the unfinished tasks are retried
    one at a time, so the task that kills its worker again is identified and
    reported as failed while every other one is evaluated. ``evaluate`` is what a
    worker runs per task (a module-level callable: it travels to the workers by name).
    """

    def __init__(self, n_workers: int | None = None, evaluate: Evaluate = evaluate) -> None:
        n = n_workers if n_workers is not None else (os.cpu_count() or 1)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n_workers = {n_workers!r}: expected an integer >= 1")
        self.n_workers = n
        self.label = f"pool({n})"
        self._ctx = mp.get_context("spawn")
        self._pool: ProcessPoolExecutor | None = None
        self._evaluate = evaluate

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # started from this thread (submit), so the parent-death signal is tied to it
            self._pool = ProcessPoolExecutor(max_workers=self.n_workers, mp_context=self._ctx,
                                             initializer=_worker_init,
                                             initargs=(os.getpid(),))
        return self._pool

    def _reset(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = None

    def _submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        # workers are spawned (and the pool's threads started) in submit: with the stop
        # signals held, so that they start with them blocked (controller.lifeline)
        with stop_signals_held():
            return self._executor().submit(fn, *args)

    def warm_up(self) -> None:
        """Start every worker and import the project there (numba caches loaded)."""
        pending = {self._submit(_warm, i) for i in range(self.n_workers)}
        done: set[Future] = set()
        while pending:
            finished, pending = _wait(pending)
            done |= finished
        for f in done:
            f.result()

    def map_unordered(self, tasks: Sequence[Task]) -> Iterator[tuple[int, dict[str, Any]]]:
        """Yield ``(i, result)`` as tasks finish (any order)."""
        futures: dict[Future, int] = {self._submit(self._evaluate, dict(t)): i
                                      for i, t in enumerate(tasks)}
        lost: list[int] = []
        pending = set(futures)
        while pending:
            done, pending = _wait(pending)
            finished = []
            with stop_signals_held():
                for f in done:
                    try:
                        finished.append((futures[f], f.result()))
                    except BrokenProcessPool:
                        lost.append(futures[f])
            yield from finished  # outside the held signals: the caller's work is not
        if not lost:
            return
        # The pool broke: every unfinished task failed with it. Retry them one by one.
        self._reset()
        for i in sorted(lost):
            fut = self._submit(self._evaluate, dict(tasks[i]))
            while not _wait({fut})[0]:
                pass
            try:
                with stop_signals_held():
                    res = fut.result()
            except BrokenProcessPool as exc:
                self._reset()
                res = _died(f"worker process died while evaluating this point ({exc}); "
                            "the point is recorded as failed")
            yield i, res

    def close(self) -> None:
        """Shut the pool down (the running tasks finish first)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def abort(self) -> None:
        """Stop now (a signal): the running tasks are lost, the workers killed and
        reaped, so no process and no traceback outlives the run."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        # the executor has no public way to end its workers before 3.14
        # (terminate_workers); its worker table is stable from 3.8 on
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            if proc.is_alive():
                proc.kill()
        for proc in procs:
            proc.join(timeout=5)


#: How long the parent waits for a pool's futures with the stop signals held (s): the
#: latency of a Ctrl-C while it waits.
WAIT_POLL_S = 0.1


def _wait(pending: set[Future]) -> tuple[set[Future], set[Future]]:
    """``concurrent.futures.wait(pending, FIRST_COMPLETED)`` in slices of
    :data:`WAIT_POLL_S` with the stop signals held (:func:`stop_signals_held`).

    ``wait`` takes every future's lock before it waits, not in a ``try``: a signal
    handler's exception raised there (a Ctrl-C) left some held, the pool's own thread
    then blocked on one for good, and so did the interpreter's exit, which joins that
    thread (a hang once in about 15 interrupted sweeps). A signal that arrives
    meanwhile is handled between two slices."""
    with stop_signals_held():
        done, rest = wait(pending, timeout=WAIT_POLL_S, return_when=FIRST_COMPLETED)
    return done, rest


def _worker_init(parent_pid: int) -> None:
    """Pool worker start: die with the parent, leave the stop signals to it; say so
    when numba compiles here."""
    die_with_parent(parent_pid)
    ignore_stop_signals()
    announce_compilation(who=f"worker {os.getpid()}")


def _warm(_: int) -> int:
    import controller.tuning.objective as obj

    # imports, numba's start-up and both compiled loops' caches (one DVMPC loop serves
    # DVMPC1 and DVMPC2): once per worker, not in the first timed evaluations
    for name in ("smc3", "dvmpc2"):
        obj.evaluate({"controller": name, "params": {}, "trajectory": "short"})
    return os.getpid()


class DaskEvaluator:
    """Evaluations as Dask futures on a distributed cluster.

    Parameters
    ----------
    address : str, optional
        Scheduler address (``tcp://host:8786``); ignored if ``client`` is given.
    client : distributed.Client, optional
        An existing client (e.g. on a LocalCluster).
    timeout_s : float
        How long to try to connect to ``address`` (s).
    evaluate : callable
        What a worker runs per task.

    A task whose worker dies is re-run by the scheduler on another worker up to
    ``distributed.scheduler.allowed-failures`` times; after that it is reported as
    failed (``KilledWorker``) and the other tasks continue.
    """

    def __init__(self, address: str | None = None, client: Any = None,
                 timeout_s: float = 10.0, evaluate: Evaluate = evaluate) -> None:
        try:
            from distributed import Client
        except ImportError as exc:
            raise EvaluatorError("--dask needs dask.distributed: pip install "
                                 "'pneumatic-servo[tune]'") from exc
        self._own = client is None
        if client is None:
            if not address:
                raise ValueError("DaskEvaluator: give a scheduler address or a client")
            try:
                client = Client(address, timeout=f"{timeout_s}s")
            except (OSError, TimeoutError) as exc:
                raise EvaluatorError(f"--dask {address!r}: cannot connect to the Dask "
                                     f"scheduler ({reason(exc)})") from None
        self.client = client
        self._evaluate = evaluate
        self.n_workers = max(1, sum(w.get("nthreads", 1)
                                    for w in client.scheduler_info()["workers"].values()))
        self.label = f"dask({client.scheduler.address}, {self.n_workers} threads)"

    def map_unordered(self, tasks: Sequence[Task]) -> Iterator[tuple[int, dict[str, Any]]]:
        """Yield ``(i, result)`` as tasks finish (any order)."""
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        futures = [self.client.submit(self._evaluate, dict(t), pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for f in as_completed(futures):
                i = index[f.key]
                try:
                    yield i, f.result()
                except KilledWorker as exc:
                    yield i, _died(f"Dask worker died while evaluating this point ({exc}); "
                                   "the point is recorded as failed")
        except (OSError, TimeoutError) as exc:
            raise EvaluatorError(f"Dask cluster failed: {reason(exc)}") from exc
        finally:
            for f in futures:
                f.release()

    def close(self) -> None:
        """Close the client if this evaluator opened it."""
        if self._own:
            self.client.close()
            self._own = False

    def abort(self) -> None:
        """Stop now: as :meth:`close` (the scheduler drops the released futures)."""
        self.close()


def make_evaluator(workers: int | None = None, dask: str | None = None,
                   dask_timeout_s: float = 10.0) -> Any:
    """``--dask ADDRESS`` -> Dask; ``workers == 0`` -> inline; else a process pool."""
    if dask:
        return DaskEvaluator(dask, timeout_s=dask_timeout_s)
    if workers == 0:
        return InlineEvaluator()
    return PoolEvaluator(workers)

"""Where the evaluation's jobs run: in this process, in worker processes, or on a Dask or Ray cluster.

The evaluation is split into independent jobs (simulate a dive, run a front end, run and score one
method's back end; see :func:`onboard.harness.eval.runner.evaluate`), each a pure function of its
arguments and the cache folder, so the results do not depend on where or in which order they ran.
:func:`executor` gives a ``map(fn, items) -> list`` over one of:

``process`` (the default)
    ``concurrent.futures.ProcessPoolExecutor`` with ``jobs`` workers on this machine.
``dask``
    a ``distributed.Client`` on the scheduler at ``address`` (or a local cluster of ``jobs``
    single-threaded worker processes); needs the optional ``dask`` extra (``pip install
    'oasis-slam[cluster]'``). The workers must see the same cache folder (a shared file system).
``ray``
    ``ray.remote`` tasks on the cluster at ``address`` (or a local Ray with ``jobs`` CPUs); needs
    the optional ``ray`` package.

Nothing here schedules anything itself: ordering, retries and placement are the engine's.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any

EXECUTORS = ("process", "dask", "ray")

Mapper = Callable[[Callable[[Any], Any], Iterable[Any]], list[Any]]


def default_jobs() -> int:
    """Worker processes by default: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def serial_map(fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
    return [fn(x) for x in items]


@contextmanager
def executor(kind: str = "process", jobs: int | None = None, address: str | None = None) -> Iterator[Mapper]:
    """A ``map(fn, items) -> list`` (results in the order of ``items``) over ``kind`` with ``jobs`` workers.

    ``jobs == 1`` with ``process`` maps in this process (no pickling, progress bars shown)."""
    n = jobs or default_jobs()
    if kind not in EXECUTORS:
        raise ValueError(f"unknown executor {kind!r}; known: {', '.join(EXECUTORS)}")
    if kind == "process":
        if n <= 1:
            yield serial_map
            return
        with ProcessPoolExecutor(max_workers=n) as pool:
            yield lambda fn, items: list(pool.map(fn, list(items)))
        return
    if kind == "dask":
        try:
            from distributed import Client  # optional extra: only when asked for
        except ImportError as exc:
            raise RuntimeError(
                "--executor dask needs the optional dask.distributed package (pip install 'oasis-slam[cluster]')"
            ) from exc
        client = Client(address) if address else Client(n_workers=n, threads_per_worker=1, processes=True)
        try:

            def dask_map(fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
                futures = client.map(fn, list(items), pure=False)
                return client.gather(futures)

            yield dask_map
        finally:
            client.close()
        return
    try:
        import ray  # optional: only when asked for
    except ImportError as exc:
        raise RuntimeError("--executor ray needs the optional ray package (pip install ray)") from exc
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=None if address else n, ignore_reinit_error=True)
    try:

        def ray_map(fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
            remote = ray.remote(fn)
            return ray.get([remote.remote(x) for x in items])

        yield ray_map
    finally:
        if started:
            ray.shutdown()


def seed_values(n: int, base: int | None, scenario_seed: int) -> list[int | None]:
    """The seeds a run is evaluated with: ``n`` consecutive seeds from ``base`` (the scenario's own seed
    when None); for ``n == 1`` just ``base`` (None = the scenario's seed, no override)."""
    if n <= 1:
        return [base]
    first = scenario_seed if base is None else base
    return [first + k for k in range(n)]

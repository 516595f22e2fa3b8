"""Executors: where the scenes of a corpus are built. A registry, so the CLI's choices, its help
text and the error for an unknown name all read one list.

    local   a pool of processes on this machine (the default): one fresh process per scene,
            as many at once as the CPUs allow at --workers CPUs per scene
    ray     each scene a Ray task asking for --workers CPUs (a fresh worker process each), on a
            local Ray or on the cluster --ray-address names ('auto': the one this machine
            belongs to); a scene whose worker is lost is retried (an interrupted scene resumes
            from its staging folder). A local Ray ends with the build, also when the build is
            interrupted or killed (simgen.pipeline.ray_reaper); a cluster it joined is left be

An executor gets ready (Ray: started or joined, its CPUs checked), calls `on_start()`, then runs
`task(job)` for every job and calls `on_done(job, result)` in this process as each one finishes,
in the order they finish; an executor that cannot start raises before `on_start`, so nothing has
been written. `task` must be a module-level function (Ray and the
process pool import it by name on the workers). When a task fails the executor starts no new
ones and raises the first failure: the local pool lets the running ones finish first (their
results still reach `on_done`); Ray cancels them (a cancelled scene keeps its staging folder, for
--resume). Ray is imported only by the `ray` executor, so it stays an optional extra.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from simgen.errors import UserError
from simgen.pipeline.child_processes import SigintBlockedContext, sigint_deferred, stop_pool
from simgen.pipeline.registry_base import add_entry, entry_named

RAY_EXTRA = "pip install -e .[ray]"
RAY_MAX_RETRIES = 3  # a scene whose Ray worker dies is run again up to this many times


@dataclass(frozen=True)
class Executor:
    name: str
    help: str
    run: Callable[..., None]  # run(task, jobs, *, cpus_per_task, on_start, on_done, address, label)


EXECUTORS: dict[str, Executor] = {}


def register_executor(name: str, help: str):  # noqa: A002
    def register(run: Callable[..., None]) -> Callable[..., None]:
        add_entry(EXECUTORS, name, Executor(name, help, run), "executor")
        return run

    return register


def executor_names() -> tuple[str, ...]:
    return tuple(EXECUTORS)


def get_executor(name: str) -> Executor:
    return entry_named(EXECUTORS, name, "executor", UserError, where="--executor: ")


def run_jobs(name: str, task: Callable[[Any], Any], jobs: Sequence[Any], *, cpus_per_task: int,
             on_done: Callable[[Any, Any], None], on_start: Callable[[], None] = lambda: None,
             address: str | None = None, label: Callable[[Any], str] = str) -> None:
    """Run `task` over `jobs` on the executor `name`; `label(job)` names a job in messages."""
    get_executor(name).run(task, list(jobs), cpus_per_task=cpus_per_task, on_start=on_start,
                           on_done=on_done, address=address, label=label)


# ---------------------------------------------------------------------------------------------
# local: a process pool


def local_slots(jobs: int, cpus_per_task: int, cpus: int | None = None) -> int:
    """How many tasks run at once: as many as fit the CPUs at `cpus_per_task` each, at least 1."""
    cpus = cpus or os.cpu_count() or 1
    return max(1, min(jobs, cpus // max(cpus_per_task, 1)))


def _init_local_worker(parent_pid: int) -> None:
    # The build's own pool initializer: die with the parent (a killed corpus build leaves no
    # process writing into a scene that a --resume then finishes) and a thread lock for tqdm.
    from simgen.pipeline.build import _init_worker

    _init_worker(parent_pid)


@register_executor("local", "a pool of processes on this machine, one fresh process per scene "
                            "(default)")
def run_local(task, jobs, *, cpus_per_task, on_start, on_done, address=None, label=str) -> None:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    if address is not None:
        raise UserError("--ray-address: only the ray executor joins a cluster (add --executor ray)")
    on_start()
    if not jobs:
        return
    # spawn, not fork: an EGL context must not be shared with a forked child; one scene per
    # process (max_tasks_per_child=1) so that nothing one scene leaks reaches the next.
    pool = ProcessPoolExecutor(local_slots(len(jobs), cpus_per_task),
                               mp_context=SigintBlockedContext(), max_tasks_per_child=1,
                               initializer=_init_local_worker, initargs=(os.getpid(),))
    pending: dict = {}
    failure: BaseException | None = None
    try:
        # submit starts the pool's processes: a Ctrl-C between a start and the pool recording
        # the process would leave one it neither stops nor knows (its manager thread then
        # fails on the pid); it is raised once every process is recorded
        with sigint_deferred():
            pending.update((pool.submit(task, job), job) for job in jobs)
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                job = pending.pop(future)
                if future.cancelled():
                    continue
                try:
                    result = future.result()
                except BrokenProcessPool:
                    raise UserError(f"{label(job)}: a build process died (killed, or out of "
                                    "memory?); the finished scenes are kept: rerun with --resume"
                                    ) from None
                except Exception as exc:  # noqa: BLE001 - raised once the running ones finish
                    if failure is None:
                        failure = exc
                        for other in pending:
                            other.cancel()
                    continue
                on_done(job, result)
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)
    if failure is not None:
        raise failure


# ---------------------------------------------------------------------------------------------
# ray: one task per scene


def import_ray():
    try:
        import ray
    except ImportError:
        raise UserError(f"--executor ray needs Ray, which is not installed: {RAY_EXTRA}") from None
    return ray


RAY_CONNECT_TIMEOUT_S = 5.0  # an unreachable --ray-address is refused after this long


def check_reachable(address: str, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """UserError when a `HOST:PORT` (or `ray://HOST:PORT`) --ray-address accepts no connection
    within timeout_s: ray.init would otherwise retry for minutes without a word. 'auto' and
    other forms are left to Ray."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise UserError(f"--ray-address {address}: nothing answers there ({reason}); is the "
                        "Ray head running? ('auto' joins this machine's cluster)") from None


def _start_ray(ray, address: str | None):
    """Start a local Ray (address None) or join the cluster `address`. A local one is started
    with a reaper (simgen.pipeline.ray_reaper), returned, that stops whatever of it outlives
    this process; joining a cluster returns None."""
    import logging

    if address is not None:
        check_reachable(address)
    reaper = None
    try:
        if address is None:  # a Ray of this machine's CPUs, for this build only
            from simgen.pipeline.ray_reaper import RayReaper

            reaper = RayReaper()
            with reaper.marking():
                ray.init(include_dashboard=False, log_to_driver=False,
                         logging_level=logging.WARNING)
        else:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = f"--ray-address {address}" if address else "--executor ray"
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise UserError(f"{where}: cannot start or join Ray: {reason}") from None
    finally:
        if reaper is not None and not ray.is_initialized():
            reaper.close()
    return reaper


def largest_node_cpus(nodes: list[dict]) -> float:
    """The most CPUs any live node of a Ray cluster offers (ray.nodes() entries)."""
    return max((n.get("Resources", {}).get("CPU", 0.0) for n in nodes if n.get("Alive")),
               default=0.0)


def _task_failure(ray, exc: BaseException, job_label: str) -> BaseException:
    """What a failed Ray task raises here: the task's own error (a UserError or a disk error
    stays one line), or a one-line error when Ray lost the worker more often than it retries."""
    if isinstance(exc, ray.exceptions.RayTaskError):
        cause = getattr(exc, "cause", None)
        return cause if isinstance(cause, BaseException) else exc
    if isinstance(exc, ray.exceptions.RayError):
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        return UserError(f"{job_label}: Ray lost it {RAY_MAX_RETRIES + 1} times ({reason}); the "
                         "finished scenes are kept: rerun with --resume")
    return exc


@register_executor("ray", "Ray tasks on a local Ray or on the cluster --ray-address names "
                          f"(needs {RAY_EXTRA})")
def run_ray(task, jobs, *, cpus_per_task, on_start, on_done, address=None, label=str) -> None:
    ray = import_ray()
    owned = not ray.is_initialized()
    reaper = _start_ray(ray, address) if owned else None
    try:
        most = largest_node_cpus(ray.nodes())
        if most < cpus_per_task:
            raise UserError(f"--workers {cpus_per_task}: each scene asks Ray for that many CPUs, "
                            f"but its largest node has {most:g}; give fewer --workers")
        on_start()
        # max_calls=1: a fresh worker process per scene, as in the local pool
        remote = ray.remote(num_cpus=cpus_per_task, max_retries=RAY_MAX_RETRIES,
                            retry_exceptions=False, max_calls=1)(task)
        pending = {remote.remote(job): job for job in jobs}
        failure: BaseException | None = None
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    job = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.TaskCancelledError:
                        continue
                    except ray.exceptions.RayError as exc:
                        if failure is None:
                            failure = _task_failure(ray, exc, label(job))
                            for other in pending:
                                ray.cancel(other, force=False)
                        continue
                    on_done(job, result)
        except BaseException:
            for other in pending:
                ray.cancel(other, force=True)
            raise
        if failure is not None:
            raise failure
    finally:
        if owned:
            ray.shutdown()
        if reaper is not None:
            reaper.close()

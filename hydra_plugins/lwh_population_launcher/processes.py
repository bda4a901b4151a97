"""The population launcher's groups in worker processes of this machine, one group each
(:func:`run_in_processes`). A group and its results travel pickled with cloudpickle: the task
function can be run.py's ``main`` or a test's closure, and the configs' schema classes of
these plugin modules are not always the ones their module holds now (Hydra's plugin scan runs
each plugin module again, defining its classes anew), which plain pickle refuses."""

import contextlib
import multiprocessing
import multiprocessing.connection
import os
import signal
from collections.abc import Iterator
from typing import Any

import cloudpickle

from .group_run import Group, run_group
from .jobenv import cap_thread_env
from .sweep_jobs import JobResult

#: How worker processes start. ``forkserver``: forked from a server process that imported
#: the training code once (a worker starts in ~0.1 s, not the ~3 s of importing torch and
#: MLflow); ``spawn``: a fresh interpreter each.
START_METHODS = ("forkserver", "spawn")
#: What the fork server imports before it forks any worker (it imports the training code,
#: and logs a warning instead of failing if that fails).
FORKSERVER_PRELOAD = "hydra_plugins.lwh_population_launcher.preload"


def default_start_method() -> str:
    """``forkserver`` where the platform has it, else ``spawn``."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def check_start_method(start_method: str) -> str:
    """``start_method`` if this platform has it.

    Raises:
        ValueError: naming it and the methods there are.
    """
    available = [m for m in START_METHODS if m in multiprocessing.get_all_start_methods()]
    if start_method not in available:
        raise ValueError(
            f"hydra.launcher.start_method={start_method!r} must be one of {', '.join(available)} "
            "(or null: the first of them)"
        )
    return start_method


def ship(group: Group) -> bytes:
    """A group as it travels to a worker process or a submitit job."""
    return cloudpickle.dumps(group.shipped())


def stopped(group_size: int) -> list[JobResult]:
    """The results of a group whose process was stopped by the launcher."""
    return [JobResult("KILLED", None, RuntimeError("stopped by the launcher"))] * group_size


def _worker_main(payload: bytes, launch_dir: str, conn: Any, env: dict[str, str] | None = None) -> None:
    """A worker process: run one group, send its results, exit. Ctrl-C is the parent's to
    handle (it stops the workers with SIGTERM, which ends their runs KILLED).

    ``env`` is the launcher's environment when it started this worker: a fork server's
    worker would otherwise have the server's, from when the server started (its
    ``sys.path`` and working directory multiprocessing sends itself)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if env is not None:
        os.environ.clear()
        os.environ.update(env)
    group: Group = cloudpickle.loads(payload)
    try:
        conn.send_bytes(cloudpickle.dumps(run_group(group, launch_dir, in_worker=True)))
    except KeyboardInterrupt:  # SIGTERM from the parent: the runs already ended KILLED
        conn.send_bytes(cloudpickle.dumps(stopped(len(group.jobs))))
    finally:
        conn.close()


def worker_env(method: str, gpu: str | None = None) -> dict[str, str] | None:
    """The environment a worker starts with: the launcher's as it is now (a fork server's
    worker would otherwise inherit the server's), with ``CUDA_VISIBLE_DEVICES`` set to its
    GPU where it has one; None: a spawned or forked worker inherits the launcher's as is."""
    if method != "forkserver" and gpu is None:
        return None
    env = dict(os.environ)
    if gpu is not None:
        env["CUDA_VISIBLE_DEVICES"] = gpu
    return env


def run_in_processes(
    payloads: list[bytes],
    launch_dir: str,
    workers: int,
    groups: list[list[int]],
    start_method: str | None = None,
    gpus: list[str] | None = None,
) -> Iterator[tuple[list[int], list[JobResult]]]:
    """Each group (``payloads``: :func:`ship`'s) in a process of its own, at most ``workers``
    at a time; yields (group, results) as they end. A process that dies before it sends its
    results fails its own jobs only (results without a JobReturn). On Ctrl-C the running
    processes are stopped (their runs end KILLED), the waiting groups never start, and
    KeyboardInterrupt is raised again. ``start_method``: see :data:`START_METHODS` (None:
    :func:`default_start_method`). ``gpus``: each worker takes a free one of these
    (``CUDA_VISIBLE_DEVICES``) for as long as it runs; at most ``len(gpus)`` run at once."""
    method = check_start_method(start_method or default_start_method())
    context = multiprocessing.get_context(method)
    cap_thread_env()  # before the fork server starts: its BLAS and OpenMP read it once
    if method == "forkserver":
        context.set_forkserver_preload([FORKSERVER_PRELOAD])  # no effect once the server runs
    pending = list(zip(groups, payloads, strict=True))
    # Each worker's pipe, not its sentinel, tells that it ended: it alone holds the pipe's
    # other end, whereas a fork server that dies would fire every sentinel at once.
    running: dict[Any, tuple[Any, list[int]]] = {}  # pipe -> (process, group)
    free_gpus = list(gpus) if gpus else []
    held: dict[Any, str] = {}  # pipe -> the GPU its worker holds
    if gpus:
        workers = min(workers, len(gpus))
    try:
        while pending or running:
            while pending and len(running) < workers:
                group, payload = pending.pop(0)
                recv, send = context.Pipe(duplex=False)
                gpu = free_gpus.pop(0) if gpus else None
                env = worker_env(method, gpu)
                if gpu is not None:
                    held[recv] = gpu
                proc = context.Process(target=_worker_main, args=(payload, launch_dir, send, env))
                proc.start()
                send.close()
                running[recv] = (proc, group)
            for recv in multiprocessing.connection.wait(list(running)):
                proc, group = running.pop(recv)
                if recv in held:
                    free_gpus.append(held.pop(recv))
                results = None
                with contextlib.suppress(EOFError, OSError):
                    results = cloudpickle.loads(recv.recv_bytes())  # EOF: it died before it sent any
                recv.close()
                proc.join()
                if results is None:
                    error = RuntimeError(f"its worker process exited with code {proc.exitcode}")
                    results = [JobResult("FAILED", None, error)] * len(group)
                yield group, results
    except BaseException:
        for proc, _ in running.values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGTERM)  # the run loop ends its runs KILLED
        for recv, (proc, _) in running.items():
            proc.join(timeout=60)
            if proc.is_alive():
                proc.kill()
            recv.close()
        raise

"""Where a fleet's jobs run: in this process one after another (``local``), or on a Ray cluster
(``ray``: Ray Core actors, one per worker).

A job is a picklable callable ``job(ctx) -> dict`` with a unique ``name`` (a sequence to run, a seed to
simulate, a sequence to score). It runs whole on one worker: a sequence's temporal state never crosses
workers. A worker is a long-lived process (a Ray actor) that runs one job after another; the networks a job
builds are built once per worker (:func:`waterseg._shared.shared_networks`), and its threads are its share
of the node's CPUs.

Faults: a worker that dies during a job (killed, out of memory, its node lost) is replaced, and the job
runs again on another worker, up to ``retries`` more times; a job that only writes what it has not
written yet (a sequence's run resumes from its own frames.jsonl) does no frame twice. An error a job
raises is its own failure (``on_done`` gets it), never the fleet's.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from waterseg.errors import ConfigError, DependencyError

__all__ = ["ENGINES", "EngineOptions", "Job", "WorkerContext", "engine_session", "execute"]

ENGINES = ("local", "ray")


class Job(Protocol):
    @property
    def name(self) -> str: ...

    def __call__(self, ctx: WorkerContext) -> dict[str, Any]: ...


@dataclass(frozen=True)
class EngineOptions:
    """``engine``: local or ray. Ray: ``address`` None starts a Ray cluster on this machine for the run
    (stopped at its end); ``auto`` joins the one ``ray start`` runs here; ``ray://HOST:PORT`` a remote one
    through Ray Client. ``workers``: how many (default: the cluster's CPUs / ``worker_cpus``);
    ``worker_cpus``: each worker's CPUs and threads (default: the CPUs shared out among ``workers``, at
    least 1); ``retries``: how often a job whose worker died runs again."""

    engine: str = "local"
    address: str | None = None
    workers: int | None = None
    worker_cpus: float | None = None
    retries: int = 2

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ConfigError(f"unknown engine {self.engine!r}; choose one of {', '.join(ENGINES)}")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"--workers must be at least 1, got {self.workers}")
        if self.worker_cpus is not None and self.worker_cpus <= 0:
            raise ConfigError(f"--worker-cpus must be positive, got {self.worker_cpus}")
        if self.engine == "local" and (self.address is not None or self.workers not in (None, 1)):
            raise ConfigError("--address and --workers are options of --engine ray")


@dataclass
class WorkerContext:
    """What a job knows of where it runs: the worker's name, which attempt this is (1 first), and
    ``report(**event)``, which sends a progress event to the driver (buffered: at most a few per second)."""

    worker: str
    attempt: int = 1
    host: str = field(default_factory=socket.gethostname)
    pid: int = field(default_factory=os.getpid)
    send: Callable[[list[dict[str, Any]]], None] | None = None
    _buffer: list[dict[str, Any]] = field(default_factory=list)
    _last: float = 0.0

    def report(self, **event: Any) -> None:
        event.setdefault("worker", self.worker)
        self._buffer.append(event)
        now = time.monotonic()
        if now - self._last >= 0.2:
            self.flush()
            self._last = now

    def flush(self) -> None:
        if self._buffer and self.send is not None:
            events, self._buffer = self._buffer, []
            self.send(events)


def _failed(job: Job, error: str) -> dict[str, Any]:
    return {"name": job.name, "status": "failed", "error": error}


def _run_job(job: Job, ctx: WorkerContext) -> dict[str, Any]:
    """The job's record; an exception it raises is its failure (with the error), not the worker's."""
    from waterseg.errors import WatersegError

    try:
        return job(ctx)
    except WatersegError as exc:
        return _failed(job, str(exc))
    except Exception as exc:  # a bug or an unexpected error in one job: that job fails, the fleet goes on
        return _failed(job, f"{type(exc).__name__}: {exc}") | {"traceback": traceback.format_exc(limit=20)}
    finally:
        ctx.flush()


def execute(
    jobs: Sequence[Job],
    options: EngineOptions,
    on_done: Callable[[Job, dict[str, Any]], None],
    on_event: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run every job on the engine; ``on_done(job, record)`` in this process as each ends (in the order
    they end), ``on_event`` for the progress events the jobs report. Returns the engine's facts (engine,
    workers, CPUs per worker, address, worker restarts)."""
    if options.engine == "ray":
        return _execute_ray(jobs, options, on_done, on_event)
    from waterseg._shared import shared_networks

    def send(events: list[dict[str, Any]]) -> None:
        for e in events:
            if on_event is not None:
                on_event(e)

    with shared_networks():
        for job in jobs:
            ctx = WorkerContext("local", send=send)
            if on_event is not None:
                on_event({"kind": "start", "name": job.name, "worker": "local", "attempt": 1})
            on_done(job, _run_job(job, ctx) | {"attempts": 1, "worker": _where(ctx)})
    return {"engine": "local", "workers": 1, "worker_cpus": None, "address": None, "worker_restarts": 0}


@contextlib.contextmanager
def engine_session(options: EngineOptions) -> Iterator[None]:
    """The engine ready before a fleet claims its folder: Ray imported and its cluster reached (or started,
    and stopped at the end), so that a missing extra or an unreachable cluster is a set-up error that leaves
    nothing behind. The local engine needs nothing."""
    if options.engine != "ray":
        yield
        return
    ray = _ray()
    started = _init(ray, options)
    try:
        yield
    finally:
        if started:
            ray.shutdown()


def _where(ctx: WorkerContext) -> dict[str, Any]:
    return {"name": ctx.worker, "host": ctx.host, "pid": ctx.pid}


# -- Ray ------------------------------------------------------------------------------------------------
class _Hub:
    """A Ray actor that holds the workers' progress events until the driver drains them."""

    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []

    def put(self, events: list[dict[str, Any]]) -> None:
        self.events.extend(events)

    def drain(self) -> list[dict[str, Any]]:
        out, self.events = self.events, []
        return out


class _Worker:
    """A Ray actor: one worker process, its threads set once, its networks built once."""

    def __init__(self, hub: Any, name: str, threads: int | None) -> None:
        from waterseg import _shared

        _shared.set_worker_threads(threads)
        _shared.share_for_process()  # this process is the worker's for its life: share its networks
        self.hub, self.name = hub, name

    def run(self, job: Job, attempt: int) -> dict[str, Any]:
        ctx = WorkerContext(self.name, attempt, send=lambda events: self.hub.put.remote(events))
        ctx.report(kind="start", name=job.name, attempt=attempt)
        return _run_job(job, ctx) | {"attempts": attempt, "worker": _where(ctx)}


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise DependencyError("ray", "ray", "--engine ray") from None
    return ray


def _init(ray: Any, options: EngineOptions) -> bool:
    """Connect to (or start) the cluster; True when this run started it (and stops it at the end)."""
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"log_to_driver": False, "include_dashboard": False, "logging_level": "ERROR"}
    address = options.address
    if address in (None, "", "local"):
        need = (options.workers or 0) * (options.worker_cpus or 1)
        kw["num_cpus"] = max(os.cpu_count() or 1, int(need + 0.999))
        address = "local"  # a new cluster for this run, never one that happens to run here already
    try:
        ray.init(address=address, **kw)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise ConfigError(f"cannot reach the Ray cluster at {options.address}: {exc}") from None
    return True


def _workers(ray: Any, options: EngineOptions, jobs: int) -> tuple[int, float]:
    cpus = float(ray.cluster_resources().get("CPU", 1))
    if options.worker_cpus is not None:
        per = options.worker_cpus
        n = options.workers or max(1, int(cpus // per))
    else:
        n = options.workers or max(1, int(cpus))
        per = max(1.0, float(int(cpus // n))) if n <= cpus else cpus / n
    return max(1, min(n, jobs)), per


_DEATHS: tuple[str, ...] = (
    "RayActorError",
    "ActorDiedError",
    "ActorUnavailableError",
    "WorkerCrashedError",
    "OutOfMemoryError",
    "NodeDiedError",
    "LocalRayletDiedError",
    "ObjectLostError",
    "OwnerDiedError",
)


class _RayPool:
    """The driver's side of a Ray fleet: the workers (actors), the queue of (job, attempt), the jobs in
    flight, and the rule for a worker that dies (another in its place, its job queued again)."""

    def __init__(self, ray: Any, options: EngineOptions, jobs: Sequence[Job]) -> None:
        self.ray, self.options = ray, options
        self.deaths = tuple(getattr(ray.exceptions, n) for n in _DEATHS if hasattr(ray.exceptions, n))
        self.n, self.per = _workers(ray, options, len(jobs))
        threads = max(1, int(self.per))
        self.threads = threads
        self.hub = ray.remote(num_cpus=0)(_Hub).remote()
        self.actor_cls = ray.remote(_Worker).options(
            num_cpus=self.per,
            max_restarts=0,
            max_concurrency=1,
            runtime_env={"env_vars": {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}},
        )
        self.actors: list[Any] = []
        self.made = 0
        self.restarts = 0
        self.idle = deque(self.spawn() for _ in range(self.n))
        self.queue: deque[tuple[Job, int]] = deque((job, 1) for job in jobs)
        self.running: dict[Any, tuple[Job, int, Any]] = {}

    def spawn(self) -> Any:
        self.made += 1
        actor = self.actor_cls.remote(self.hub, f"ray-{self.made}", self.threads)
        self.actors.append(actor)
        return actor

    def submit(self) -> None:
        while self.queue and self.idle:
            job, attempt = self.queue.popleft()
            actor = self.idle.popleft()
            self.running[actor.run.remote(job, attempt)] = (job, attempt, actor)

    def events(self) -> list[dict[str, Any]]:
        return list(self.ray.get(self.hub.drain.remote()))

    def collect(
        self,
        on_done: Callable[[Job, dict[str, Any]], None],
        on_event: Callable[[dict[str, Any]], None] | None,
    ) -> None:
        """Wait a moment for a job to end; hand on the progress events and every ended job's record."""
        ready, _ = self.ray.wait(list(self.running), num_returns=1, timeout=0.25)
        for event in self.events() if on_event is not None else []:
            on_event(event)  # type: ignore[misc]
        for ref in ready:
            job, attempt, actor = self.running.pop(ref)
            try:
                record = self.ray.get(ref)
            except self.deaths as exc:
                self.died(job, attempt, actor, exc, on_done, on_event)
                continue
            except self.ray.exceptions.RayTaskError as exc:  # raised outside the job's own guard
                record = _failed(job, str(exc).strip().splitlines()[-1]) | {"attempts": attempt}
            self.idle.append(actor)
            on_done(job, record)

    def died(
        self,
        job: Job,
        attempt: int,
        actor: Any,
        exc: BaseException,
        on_done: Callable[[Job, dict[str, Any]], None],
        on_event: Callable[[dict[str, Any]], None] | None,
    ) -> None:
        self.restarts += 1
        self.actors.remove(actor)
        self.idle.append(self.spawn())  # another worker in its place
        text = str(exc).strip()
        why = text.splitlines()[0] if text else type(exc).__name__
        if attempt <= self.options.retries:
            if on_event is not None:
                on_event({"kind": "retry", "name": job.name, "attempt": attempt, "error": why})
            self.queue.appendleft((job, attempt + 1))
        else:
            on_done(
                job, _failed(job, f"its worker died {attempt} times (last: {why})") | {"attempts": attempt}
            )

    def close(self) -> None:
        for actor in [*self.actors, self.hub]:
            with contextlib.suppress(Exception):  # already gone
                self.ray.kill(actor)


def _execute_ray(
    jobs: Sequence[Job],
    options: EngineOptions,
    on_done: Callable[[Job, dict[str, Any]], None],
    on_event: Callable[[dict[str, Any]], None] | None,
) -> dict[str, Any]:
    ray = _ray()
    started = _init(ray, options)
    pool: _RayPool | None = None
    try:
        pool = _RayPool(ray, options, jobs)
        while pool.queue or pool.running:
            pool.submit()
            pool.collect(on_done, on_event)
        if on_event is not None:
            for event in pool.events():
                on_event(event)
        return {
            "engine": "ray",
            "workers": pool.n,
            "worker_cpus": pool.per,
            "address": options.address or "local",
            "worker_restarts": pool.restarts,
        }
    finally:
        if pool is not None:
            pool.close()
        if started:
            ray.shutdown()

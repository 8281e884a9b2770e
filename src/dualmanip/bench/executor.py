"""Running benchmark episodes: in this process, in a local process pool, or on a Ray cluster.

Every executor calls the same function, :func:`run_spec`, and yields its :class:`EpisodeRow` as each
episode finishes (in completion order), so the caller stores it at once. An episode that raises is
returned as a failed row whose reason names the exception (``crashed: …``): it is recorded, not lost,
and it does not stop the run.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import socket
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import cast

from dualmanip.bench.grid import EpisodeSpec
from dualmanip.bench.store import EpisodeRow, git_revision, now_iso
from dualmanip.errors import ConfigError


def run_spec(spec: EpisodeSpec, git_rev: str = "unknown") -> EpisodeRow:
    """One episode from its spec, in a fresh environment and a fresh method; never raises on a method's or
    task's failure (the row says what went wrong)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dataclasses import replace

    from dualmanip.config import RunConfig, digest, to_dict
    from dualmanip.methods.registry import get_method
    from dualmanip.runtime.episode import run_episode
    from dualmanip.sim.env import TaskEnv

    env = None
    cfg = spec.config or RunConfig()
    try:
        env_cfg = cfg.env if spec.max_episode_s is None else replace(cfg.env, max_episode_s=spec.max_episode_s)
        env = TaskEnv(spec.task, spec.setting, env_cfg)
        method = get_method(spec.method, interaction=spec.interaction, config=cfg)
        r = run_episode(env, method, spec.seed, latency=spec.latency, backends=cfg.backends)
        return _row(
            spec,
            git_rev,
            success=r.success,
            reason=r.reason,
            method_status=r.method_status,
            crashed=False,
            sim_time_s=r.sim_time_s,
            wall_time_s=r.wall_time_s,
            geometric_updates=r.geometric_updates,
            replans=r.replans,
            rejected_grasps=r.rejected_grasps,
            adaptation_latency_s=r.adaptation_latency_s,
            perturbation_events=r.perturbation_events,
            notes=r.notes[-20:],
            adaptations=r.adaptations,
            timeline=r.timeline,
            latency=r.latency,
            scoring=r.scoring,
            failure=r.failure,
            grasp_refusals=r.grasp_refusals,
            config=to_dict(cfg),
            config_hash=digest(cfg),
        )
    except Exception as exc:  # recorded as a failure with its reason; the run goes on
        return crashed_row(spec, f"{type(exc).__name__}: {exc}", git_rev)
    finally:
        if env is not None:
            env.close()


def _row(spec: EpisodeSpec, git_rev: str, **fields: object) -> EpisodeRow:
    return EpisodeRow(
        task=spec.task,
        setting=spec.setting,
        method=spec.method,
        seed=spec.seed,
        git_rev=git_rev,
        finished_at=now_iso(),
        **fields,  # type: ignore[arg-type]
    )


def crashed_row(spec: EpisodeSpec, why: str, git_rev: str) -> EpisodeRow:
    return _row(
        spec,
        git_rev,
        success=False,
        reason=f"crashed: {why}",
        failure="crashed",
        method_status="crashed",
        crashed=True,
        sim_time_s=None,
        wall_time_s=None,
        geometric_updates=0,
        replans=0,
        rejected_grasps=0,
        adaptation_latency_s=[],
        perturbation_events=[],
        notes=[],
        adaptations=[],
        timeline={},
        latency=spec.latency.describe(),
        config={},
        config_hash="",
    )


def run_local(specs: Sequence[EpisodeSpec], workers: int = 1) -> Iterator[EpisodeRow]:
    """``workers`` 1: one after another in this process; more: a pool of fresh (spawned) processes, at most
    ``workers`` episodes at a time. When a worker process dies (out of memory, a segfault) the first episode
    reported lost is recorded as crashed, the others it took down are run again in a rebuilt pool."""
    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    rev = git_revision()
    if workers == 1:
        for s in specs:
            yield run_spec(s, rev)
        return
    todo = list(specs)
    ctx = multiprocessing.get_context("spawn")  # no forked MuJoCo/GL/torch state in the children
    # The cores shared out among the workers: N processes × 2 torch threads each on fewer cores made every
    # geometric update ~20× slower (measured: DualManip 37 ms alone, ~800 ms with 2 workers × 2 threads on
    # 2 cores), and that latency is charged in the loop.
    threads = max(1, (os.cpu_count() or 1) // workers)
    while todo:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(threads,))
        running: dict[Future[EpisodeRow], EpisodeSpec] = {}
        broken = False
        try:
            while (todo or running) and not broken:
                while todo and len(running) < workers:
                    s = todo.pop(0)
                    running[pool.submit(run_spec, s, rev)] = s
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for f in done:
                    s = running.pop(f)
                    try:
                        row = f.result()
                    except Exception as exc:  # a process died (BrokenProcessPool): every running future fails
                        if broken:
                            todo.append(s)  # taken down with the first one: run it again
                            continue
                        row, broken = crashed_row(s, f"worker process died ({type(exc).__name__}: {exc})", rev), True
                    yield row
            todo = [*running.values(), *todo]  # a broken pool took its other episodes down too: run them again
        finally:
            pool.shutdown(wait=not broken, cancel_futures=True)


def _check_reachable(address: str, timeout_s: float = 3.0) -> None:
    """A HOST:PORT that accepts no TCP connection within ``timeout_s`` is refused at once (Ray itself would
    retry for a minute or more)."""
    host, sep, port = address.rpartition(":")
    if address == "auto" or not sep or not port.isdigit():
        return
    host = host.removeprefix("ray://")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConfigError(f"cannot reach a Ray cluster at {address!r}: {exc.strerror or exc}") from exc


def connect_ray(address: str) -> None:
    """Connect to the Ray cluster at ``address`` ("auto" or HOST:PORT) unless Ray is already initialised in
    this process (then that instance is used as it is); a clear :class:`ConfigError` when it cannot."""
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("the Ray executor needs Ray: pip install 'dualmanip[ray]'") from exc
    if ray.is_initialized():
        return
    _check_reachable(address)
    try:
        ray.init(address=address, log_to_driver=False, include_dashboard=False, logging_level=logging.ERROR)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        why = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f"cannot reach a Ray cluster at {address!r}: {why[:200]}") from exc


def _init_worker(torch_threads: int) -> None:
    os.environ["DUALMANIP_TORCH_THREADS"] = str(torch_threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(torch_threads))


def run_ray(specs: Sequence[EpisodeSpec], address: str) -> Iterator[EpisodeRow]:
    """The same :func:`run_spec` as Ray tasks on the cluster at ``address`` (connected at once, before the
    first result is asked for). One CPU per episode."""
    connect_ray(address)
    return _ray_results(specs)


def _ray_results(specs: Sequence[EpisodeSpec]) -> Iterator[EpisodeRow]:
    import ray

    rev = git_revision()
    # Typed with both parameters: ray's overloads would take the defaulted git_rev as absent.
    remote = ray.remote(num_cpus=1)(cast(Callable[[EpisodeSpec, str], EpisodeRow], run_spec))
    refs = {remote.remote(s, rev): s for s in specs}
    while refs:
        done, _ = ray.wait(list(refs), num_returns=1)
        for ref in done:
            s = refs.pop(ref)
            try:
                yield ray.get(ref)
            except Exception as exc:  # the task's worker died (RayTaskError / WorkerCrashedError)
                yield crashed_row(s, f"Ray task failed ({type(exc).__name__}: {str(exc).splitlines()[0]})", rev)

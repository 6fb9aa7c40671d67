"""Executors: run one pipeline over many frames in parallel, each frame with a time limit.

- :class:`LocalExecutor` keeps N worker processes (:class:`posekit.worker.IsolatedPipeline`),
  fed by N dispatcher threads of this process.
- :class:`RayExecutor` keeps N Ray actors, on a Ray cluster at ``address`` or on a local Ray it
  starts. A frame past its limit gets its actor killed and replaced.

Both yield each :class:`FrameResult` as soon as it is done (completion order, not frame order) and
call the observer hooks of this process for it, so progress bars and timers work the same.
"""

from __future__ import annotations

import os
import pickle
import queue
import threading
import time
from collections.abc import Iterable, Iterator
from typing import Any

from posekit.errors import ConfigError, DatasetError, InputError
from posekit.registry import get_registry
from posekit.runner import FrameResult, Pipeline
from posekit.stages import Models
from posekit.types import Frame, FrameId
from posekit.worker import (
    TIMED_OUT,
    FrameSource,
    IsolatedPipeline,
    failed_result,
    limit_memory,
    replay_hooks,
    tune_worker_process,
)

__all__ = ["FrameSource", "LocalExecutor", "RayExecutor", "failed_result", "make_executor"]


class LocalExecutor:
    """Frames of one pipeline over ``workers`` isolated worker processes.

    ``memory_bytes`` caps each worker's address space; ``recycle_every`` replaces a worker by a
    fresh one after that many frames (see :class:`posekit.worker.IsolatedPipeline`).
    """

    def __init__(
        self,
        pipeline: Pipeline,
        models: Models,
        *,
        workers: int = 1,
        timeout_s: float | None = None,
        memory_bytes: int | None = None,
        recycle_every: int | None = None,
    ) -> None:
        self.pipeline = pipeline
        self.models = models
        self.workers = max(1, int(workers))
        self.timeout_s = timeout_s
        self.memory_bytes = memory_bytes
        self.recycle_every = recycle_every

    def run(self, keys: Iterable[FrameId], read_frame: FrameSource) -> Iterator[FrameResult]:
        todo: queue.Queue[FrameId | None] = queue.Queue()
        done: queue.Queue[FrameResult | BaseException] = queue.Queue()
        keys = list(keys)
        for key in keys:
            todo.put(key)
        read_lock = threading.Lock()
        hook = self.pipeline.registry.hook
        name = self.pipeline.name
        in_workers = _picklable(read_frame)  # then each worker reads its own frames

        def work() -> None:
            iso = IsolatedPipeline.from_pipeline(
                self.pipeline, self.models, timeout_s=self.timeout_s, hook=None,
                memory_bytes=self.memory_bytes, recycle_every=self.recycle_every,
                frame_source=read_frame if in_workers else None,
            )  # fmt: skip
            try:
                while True:
                    try:
                        key = todo.get_nowait()
                    except queue.Empty:
                        return
                    if in_workers:
                        done.put(iso(key))
                        continue
                    try:
                        with read_lock:
                            frame = read_frame(key)
                    except (DatasetError, InputError) as err:
                        done.put(failed_result(name, key, "dataset", str(err)))
                        continue
                    done.put(iso(frame))
            except BaseException as err:  # a worker that cannot start: report, don't hang
                done.put(err)
            finally:
                iso.close()

        threads = [threading.Thread(target=work, daemon=True) for _ in range(min(self.workers, len(keys)))]
        for thread in threads:
            thread.start()
        for _ in range(len(keys)):
            item = done.get()
            if isinstance(item, BaseException):
                raise item
            replay_hooks(hook, item)
            yield item
        for thread in threads:
            thread.join()


def _picklable(obj: object) -> bool:
    """Whether ``obj`` can be sent to a worker process (a bound ``BopDataset.frame`` can, a lambda not)."""
    try:
        pickle.dumps(obj)
    except Exception:  # pickling raises many types (PicklingError, TypeError, AttributeError)
        return False
    return True


class _RayPipelineActor:
    """Ray actor body: builds the pipeline once, then runs frames."""

    def __init__(self, config: dict[str, Any], models: Models, memory_bytes: int | None = None) -> None:
        from posekit.runner import load_pipeline

        self.pipe = load_pipeline(config, registry=get_registry())
        self.models = models
        self.pipe.warm_up(models)
        tune_worker_process()
        limit_memory(memory_bytes)

    def run(self, frame: Frame) -> FrameResult:
        result = self.pipe(frame, self.models)
        result.node_outputs = {}
        return result


class RayExecutor:
    """Frames of one pipeline over ``workers`` Ray actors (``address``: an existing cluster)."""

    def __init__(
        self,
        pipeline: Pipeline,
        models: Models,
        *,
        workers: int = 1,
        timeout_s: float | None = None,
        address: str | None = None,
        memory_bytes: int | None = None,
    ) -> None:
        try:
            import ray
        except ImportError as err:
            raise ConfigError(
                "the ray executor needs the 'ray' extra: pip install 'posekit[ray]'", field="--executor"
            ) from err
        self.ray = ray
        #: How this process got its Ray cluster, for the progress output.
        self.cluster = "reusing this process's Ray connection"
        #: Seconds ``ray.init`` took here (0 when this process was already connected).
        self.setup_s = 0.0
        if not ray.is_initialized():
            started = time.monotonic()
            address = address or os.environ.get("RAY_ADDRESS") or None
            # without an address, a new local Ray even when one runs here: ray.init() would join it and refuse num_cpus
            kwargs: dict[str, Any] = (
                {"address": address} if address else {"address": "local", "num_cpus": max(1, int(workers))}
            )
            ray.init(ignore_reinit_error=True, include_dashboard=False, log_to_driver=False, **kwargs)
            took = self.setup_s = time.monotonic() - started
            self.cluster = (
                f"connected to the running Ray cluster at {address} ({took:.1f} s)"
                if address
                else f"started a local Ray cluster ({took:.1f} s); to reuse one across runs: "
                "`ray start --head` once, then --ray-address auto"
            )
        self.pipeline = pipeline
        self.models = models
        self.workers = max(1, int(workers))
        self.timeout_s = timeout_s
        self.memory_bytes = memory_bytes
        self._actor_cls = ray.remote(num_cpus=1)(_RayPipelineActor)
        self._config = pipeline.spec.config.model_dump(mode="json")
        self._models_ref = ray.put(dict(models))

    def _new_actor(self) -> Any:
        return self._actor_cls.remote(self._config, self._models_ref, self.memory_bytes)

    def run(self, keys: Iterable[FrameId], read_frame: FrameSource) -> Iterator[FrameResult]:
        ray = self.ray
        name = self.pipeline.name
        hook = self.pipeline.registry.hook
        pending_keys = list(keys)
        idle = [self._new_actor() for _ in range(min(self.workers, len(pending_keys)))]
        running: dict[Any, tuple[Any, FrameId, float]] = {}  # ref -> (actor, key, start)
        while pending_keys or running:
            while idle and pending_keys:
                key = pending_keys.pop(0)
                try:
                    frame = read_frame(key)
                except (DatasetError, InputError) as err:
                    result = failed_result(name, key, "dataset", str(err))
                    replay_hooks(hook, result)
                    yield result
                    continue
                actor = idle.pop()
                running[actor.run.remote(frame)] = (actor, key, time.monotonic())
            if not running:
                continue
            now = time.monotonic()
            wait = None
            if self.timeout_s is not None:
                wait = max(0.0, min(start + self.timeout_s for _, _, start in running.values()) - now)
            ready, _ = ray.wait(list(running), num_returns=1, timeout=wait)
            for ref in ready:
                actor, key, start = running.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as err:  # the actor died (crash in native code)
                    result = failed_result(name, key, "frame", f"worker died: {err}")
                    actor = self._new_actor()
                idle.append(actor)
                replay_hooks(hook, result)
                yield result
            if self.timeout_s is not None:
                now = time.monotonic()
                for ref, (actor, key, start) in list(running.items()):
                    if now - start >= self.timeout_s:
                        running.pop(ref)
                        ray.kill(actor)
                        idle.append(self._new_actor())
                        result = failed_result(name, key, "frame", f"{TIMED_OUT} {self.timeout_s:g} s (frame limit)")
                        result.seconds = now - start
                        replay_hooks(hook, result)
                        yield result
        for actor in idle:
            ray.kill(actor)


def make_executor(
    kind: str,
    pipeline: Pipeline,
    models: Models,
    *,
    workers: int,
    timeout_s: float | None,
    ray_address: str | None = None,
    memory_bytes: int | None = None,
    recycle_every: int | None = None,
) -> LocalExecutor | RayExecutor:
    """The executor named ``kind`` ("local" or "ray"); Ray actors take the memory cap but are not recycled."""
    if kind == "local":
        return LocalExecutor(
            pipeline, models, workers=workers, timeout_s=timeout_s, memory_bytes=memory_bytes,
            recycle_every=recycle_every,
        )  # fmt: skip
    if kind == "ray":
        return RayExecutor(
            pipeline, models, workers=workers, timeout_s=timeout_s, address=ray_address, memory_bytes=memory_bytes
        )
    raise ConfigError(f"unknown executor {kind!r} (expected local or ray)", field="--executor")

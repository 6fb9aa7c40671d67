"""Run a pipeline in a worker process, with a per-frame time limit.

:class:`IsolatedPipeline` keeps one child process that builds the pipeline once and then runs
the frames it is sent. A frame that runs past ``timeout_s`` (a hung plugin, a livelock) or that
kills the child (a segfault in native code) costs at most the limit: the child is killed, the
frame's result records the error on the node that was running, and a fresh child takes the next
frame. The harness runs several of these side by side.
"""

from __future__ import annotations

import multiprocessing as mp
import re
import signal
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from multiprocessing.connection import Connection
from typing import Any

from posekit.errors import DatasetError, InputError
from posekit.hookspecs import hookimpl
from posekit.process import keep_freed_memory
from posekit.registry import Registry, get_registry
from posekit.runner import FrameResult, Pipeline, load_pipeline
from posekit.stages import Models
from posekit.types import Frame, FrameId

__all__ = [
    "FrameSource",
    "IsolatedPipeline",
    "death_message",
    "failed_result",
    "is_infrastructure_error",
    "limit_memory",
    "parse_memory",
    "tune_worker_process",
]

RegistryFactory = Callable[[], Registry]
#: Reads a frame by key; raises DatasetError/InputError for a broken frame.
FrameSource = Callable[[FrameId], Frame]


def failed_result(pipeline: str, key: FrameId, where: str, message: str) -> FrameResult:
    """The result of a frame that could not even start (unreadable frame, lost worker)."""
    return FrameResult(frame_id=key, pipeline=pipeline, errors={where: message})


#: Messages of frames lost to the machinery, not the plugin (a dead or timed-out worker): retried on resume.
WORKER_DIED = "worker process"
TIMED_OUT = "timed out after"
_INFRA_PREFIXES = (WORKER_DIED, TIMED_OUT, "worker died")

_MEMORY_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def is_infrastructure_error(message: object) -> bool:
    """Whether a frame error means the worker was lost (killed, crashed, timed out) rather than the plugin failed."""
    return isinstance(message, str) and message.startswith(_INFRA_PREFIXES)


def parse_memory(text: str | int | None) -> int | None:
    """Bytes of a memory size such as ``"2G"``, ``"512M"`` or ``1073741824`` (None: no limit)."""
    from posekit.errors import ConfigError

    if text is None or (isinstance(text, int) and not isinstance(text, bool) and text > 0):
        return text
    match = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([KMGT]?)i?B?\s*", str(text), flags=re.IGNORECASE)
    size = int(float(match.group(1)) * _MEMORY_UNITS[match.group(2).upper()]) if match else 0
    if size < 2**20:
        raise ConfigError(
            f"expected a memory size of at least 1M such as 2G or 512M, got {str(text)[:40]!r}",
            field="--worker-memory",
        )
    return size


def death_message(exitcode: int | None) -> str:
    """How a worker process ended: the signal that killed it, or its exit code."""
    if exitcode is not None and exitcode < 0:
        try:
            return f"{WORKER_DIED} killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"{WORKER_DIED} killed by signal {-exitcode}"
    if exitcode is None:
        return f"{WORKER_DIED} died (exit status unknown)"
    return f"{WORKER_DIED} died (exit code {exitcode})"


class _NodeReporter:
    """Child-side observer telling the parent which node is running."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn

    @hookimpl
    def posekit_stage_started(self, pipeline: str, node: str, frame_id: Any) -> None:
        self.conn.send(("node", node))


def limit_memory(memory_bytes: int | None) -> None:
    """Cap this process's address space, so a leaking or greedy plugin gets a MemoryError, not the machine."""
    if memory_bytes is None:
        return
    import resource

    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = memory_bytes if hard == resource.RLIM_INFINITY else min(memory_bytes, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def tune_worker_process() -> None:
    """One BLAS and one OpenCV thread in this process, and an allocator that keeps freed arrays.

    The workers are the parallelism: on this code's small matrices and images a second BLAS
    thread doubled the CPU of a frame without making it faster, and OpenCV's pool added 8 ms of CPU
    to a 36 ms ``depth_clusters`` frame. Call it after the warm-up, so that it covers every BLAS
    loaded (numpy's, scipy's, ...). See :func:`keep_freed_memory` for the allocator.
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
    keep_freed_memory()
    try:
        import cv2
    except ImportError:  # a pipeline without OpenCV has no pool to pin
        return
    cv2.setNumThreads(1)


def _child_main(
    conn: Connection, config: dict[str, Any], registry_factory: RegistryFactory, memory_bytes: int | None = None
) -> None:
    # the models and the frame source (a dataset) come over the pipe, not in the spawn arguments: the
    # parent writes those before it can see a child die, and a large write to a child that died while
    # starting (a script re-imported without its main guard) would block for ever
    models: Models
    frame_source: FrameSource | None
    models, frame_source = conn.recv()
    registry = registry_factory()
    pipe = load_pipeline(config, registry=registry)
    pipe.warm_up(models)  # libraries and per-model caches: not the first frame's time
    tune_worker_process()
    registry.pm.register(_NodeReporter(conn), name="posekit-worker-reporter")
    limit_memory(memory_bytes)  # after the imports: the cap is for the frames
    conn.send(("ready", None))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        if isinstance(msg, FrameId):  # read here, not in the parent: no pickled images, no lock
            try:
                msg = frame_source(msg)  # type: ignore[misc]
            except (DatasetError, InputError) as err:
                conn.send(("result", failed_result(pipe.name, msg, "dataset", str(err))))
                continue
            except Exception as err:  # an unexpected reader error is this frame's, not the worker's
                conn.send(("result", failed_result(pipe.name, msg, "dataset", f"{type(err).__name__}: {err}")))
                continue
        result = pipe(msg, models)
        result.node_outputs = {}  # not needed by the parent; keeps the pipe light
        conn.send(("result", result))


class IsolatedPipeline:
    """A pipeline running in a child process with a per-frame time limit.

    Args:
        config: the pipeline as a mapping (the parsed YAML); it is validated and built in the
            child. :meth:`from_pipeline` takes a loaded :class:`Pipeline` instead.
        models: obj_id -> ObjectModel, sent once to each child.
        timeout_s: per-frame limit in seconds (None: no limit).
        registry_factory: a picklable, module-level function building the registry in the
            child (default: built-ins and installed plugin packages).
        start_method: multiprocessing start method ("spawn" is the safe default with open3d).
        order: the nodes in topological order (to name the nodes a timed-out frame never ran).
        hook: a pluggy hook relay (``registry.hook``) on which this process's observers hear the
            child's node and frame events, replayed when each frame's result arrives.
        memory_bytes: cap on the child's address space (``RLIMIT_AS``; None: no cap).
        recycle_every: replace the child by a fresh one after this many frames (None: never),
            so memory a plugin leaks is given back.
        frame_source: a picklable reader (``BopDataset.frame``) sent to the child, which then
            accepts a :class:`FrameId` in place of a frame and reads it itself.
    """

    def __init__(
        self,
        config: Mapping[str, Any],
        models: Models,
        *,
        timeout_s: float | None = None,
        registry_factory: RegistryFactory = get_registry,
        start_method: str = "spawn",
        startup_timeout_s: float = 120.0,
        order: Iterable[str] | None = None,
        hook: Any = None,
        memory_bytes: int | None = None,
        recycle_every: int | None = None,
        frame_source: FrameSource | None = None,
    ) -> None:
        self.config = dict(config)
        self.memory_bytes = memory_bytes
        self.frame_source = frame_source
        self.recycle_every = recycle_every if recycle_every is None or recycle_every > 0 else None
        self.starts = 0  # children started
        self._frames_in_child = 0
        self.order = list(order) if order is not None else list(self.config.get("nodes", {}))
        self.models = dict(models)
        self.timeout_s = timeout_s
        self.registry_factory = registry_factory
        self.startup_timeout_s = startup_timeout_s
        self._ctx = mp.get_context(start_method)
        self._proc: Any = None
        self._conn: Connection | None = None
        self.restarts = 0
        self.hook = hook

    @classmethod
    def from_pipeline(cls, pipeline: Pipeline, models: Models, **kwargs: Any) -> IsolatedPipeline:
        """Isolate an already validated pipeline (its time limit is the YAML's unless given)."""
        kwargs.setdefault("timeout_s", pipeline.spec.config.frame_timeout_s)
        kwargs.setdefault("hook", pipeline.registry.hook)
        return cls(pipeline.spec.config.model_dump(mode="json"), models, order=pipeline.spec.order, **kwargs)

    @property
    def name(self) -> str:
        return str(self.config.get("name", "pipeline"))

    def _start(self) -> Connection:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(
            target=_child_main,
            args=(child, self.config, self.registry_factory, self.memory_bytes),
            daemon=True,
            name=f"posekit-{self.name}",
        )
        proc.start()
        child.close()
        try:
            parent.send((self.models, self.frame_source))
        except (BrokenPipeError, ConnectionError):
            proc.join(5)
            raise RuntimeError(
                f"worker for pipeline {self.name!r} did not start: {death_message(proc.exitcode)}"
            ) from None
        deadline = time.monotonic() + self.startup_timeout_s
        while not parent.poll(0.2):  # a child that dies while spawning leaves its pipe end open here
            if not proc.is_alive():
                proc.join(1)
                raise RuntimeError(f"worker for pipeline {self.name!r} did not start: {death_message(proc.exitcode)}")
            if time.monotonic() > deadline:
                proc.kill()
                raise RuntimeError(f"worker for pipeline {self.name!r} did not start in {self.startup_timeout_s} s")
        try:
            kind, _ = parent.recv()
        except EOFError:
            proc.join(5)
            raise RuntimeError(
                f"worker for pipeline {self.name!r} did not start: {death_message(proc.exitcode)}"
            ) from None
        assert kind == "ready", kind
        self._proc, self._conn = proc, parent
        self.starts += 1
        self._frames_in_child = 0
        return parent

    def _kill(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.join(5)
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    def __call__(self, frame: Frame | FrameId) -> FrameResult:
        """Run one frame (or, with a ``frame_source``, the frame of a key, read in the child); a timeout
        or a crash is recorded in the result, never raised."""
        if isinstance(frame, FrameId) and self.frame_source is None:
            raise TypeError("IsolatedPipeline got a FrameId but has no frame_source to read it with")
        conn = self._conn or self._start()
        conn.send(frame)
        deadline = None if self.timeout_s is None else time.monotonic() + self.timeout_s
        node = None
        start = time.perf_counter()
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not conn.poll(wait):
                self._kill()
                self.restarts += 1
                return self._failed(frame, node, f"{TIMED_OUT} {self.timeout_s:g} s (frame limit)", start)
            try:
                kind, payload = conn.recv()
            except (EOFError, ConnectionError):
                code = None
                if self._proc is not None:
                    self._proc.join(5)  # reap it: its exit code (or signal) is known only then
                    code = self._proc.exitcode
                self._kill()
                self.restarts += 1
                return self._failed(frame, node, death_message(code), start)
            if kind == "node":
                node = payload
            elif kind == "result":
                self._frames_in_child += 1
                if self.recycle_every is not None and self._frames_in_child >= self.recycle_every:
                    self.close()  # a fresh child takes the next frame
                if self.hook is not None:
                    replay_hooks(self.hook, payload)
                return payload

    def _failed(self, frame: Frame | FrameId, node: str | None, message: str, start: float) -> FrameResult:
        result = self._failed_result(frame, node, message, start)
        if self.hook is not None:
            replay_hooks(self.hook, result)
        return result

    def _failed_result(self, frame: Frame | FrameId, node: str | None, message: str, start: float) -> FrameResult:
        if isinstance(frame, FrameId):
            result = FrameResult(frame_id=frame, pipeline=self.name)
        else:
            result = FrameResult(frame_id=frame.frame_id, pipeline=self.name, base_from_cam=frame.base_from_cam)
        order = self.order
        running = node or (order[0] if order else "pipeline")
        result.errors[running] = message
        if running in order:
            for later in order[order.index(running) + 1 :]:
                result.errors[later] = f"not run: the frame stopped at node {running!r}"
        result.seconds = time.perf_counter() - start
        return result

    def run(self, frames: Iterable[Frame]) -> Iterator[FrameResult]:
        for frame in frames:
            yield self(frame)

    def close(self) -> None:
        if self._conn is not None:
            try:
                self._conn.send(None)
            except (OSError, ValueError):
                pass
            if self._proc is not None:
                self._proc.join(2)
        self._kill()

    def __enter__(self) -> IsolatedPipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def replay_hooks(hook: Any, result: FrameResult) -> None:
    """Call the observer hooks in this process for a result computed in a child."""
    for node, seconds in result.node_seconds.items():
        hook.posekit_stage_finished(
            pipeline=result.pipeline,
            node=node,
            frame_id=result.frame_id,
            seconds=seconds,
            error=result.errors.get(node),
        )
    for node, error in result.errors.items():
        if node not in result.node_seconds and not error.startswith(("skipped", "not run")):
            hook.posekit_stage_finished(
                pipeline=result.pipeline,
                node=node,
                frame_id=result.frame_id,
                seconds=result.seconds,
                error=error,
            )
    hook.posekit_frame_finished(pipeline=result.pipeline, frame_id=result.frame_id, result=result)

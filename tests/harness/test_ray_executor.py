"""The Ray executor's cluster choice: a new local Ray without an address, the given or RAY_ADDRESS one otherwise.

Ray's own ``ray.init()`` joins the latest cluster started on the machine and then refuses
``num_cpus``; a fake ``ray`` module records what the executor asks for.
"""

from __future__ import annotations

import sys
import types

import pytest
from toy import make_registry

from posekit.harness.executors import RayExecutor
from posekit.runner import load_pipeline

PIPELINE = {"name": "toy", "nodes": {"detect": {"uses": "detectors.blob"}}}


@pytest.fixture
def fake_ray(monkeypatch):
    calls: list[dict] = []
    ray = types.ModuleType("ray")
    ray.is_initialized = lambda: bool(calls)
    ray.init = lambda **kwargs: calls.append(kwargs)
    ray.remote = lambda **_: lambda cls: cls
    ray.put = lambda value: value
    monkeypatch.setitem(sys.modules, "ray", ray)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    return calls


def _executor(address=None) -> RayExecutor:
    return RayExecutor(load_pipeline(PIPELINE, registry=make_registry()), {}, workers=2, address=address)


def test_without_an_address_a_new_local_ray_starts_even_beside_a_running_one(fake_ray) -> None:
    ex = _executor()
    assert fake_ray[0]["address"] == "local" and fake_ray[0]["num_cpus"] == 2
    assert ex.cluster.startswith("started a local Ray cluster") and "--ray-address auto" in ex.cluster
    assert ex.setup_s >= 0.0 and f"({ex.setup_s:.1f} s)" in ex.cluster


def test_an_address_or_ray_address_connects_and_the_progress_line_says_so(fake_ray, monkeypatch) -> None:
    ex = _executor("auto")
    assert fake_ray[-1] == {"ignore_reinit_error": True, "include_dashboard": False, "log_to_driver": False,
                            "address": "auto"}  # fmt: skip
    assert ex.cluster.startswith("connected to the running Ray cluster at auto")
    fake_ray.clear()
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6379")
    _executor()
    assert fake_ray[-1]["address"] == "127.0.0.1:6379" and "num_cpus" not in fake_ray[-1]

"""Start-up stays light: what ``posekit --help``, ``plugins`` and ``validate`` import (speed is in bench_cli.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from posekit.lazy import lazy_module

#: Libraries that cost a second of start-up between them; bound with posekit.lazy.lazy_module.
HEAVY = ("cv2", "trimesh", "scipy.spatial", "scipy.ndimage", "scipy.optimize", "open3d", "matplotlib", "onnxruntime")

_PROBE = """
import importlib, json, sys
{setup}
loaded = [n for n in {heavy!r} if n in sys.modules and type(sys.modules[n]).__name__ != "_LazyModule"]
print(json.dumps({{"loaded": loaded, "numpy": "numpy" in sys.modules, "pydantic": "pydantic" in sys.modules}}))
"""


def _probe(setup: str) -> dict:
    code = _PROBE.format(setup=setup, heavy=HEAVY)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_help_imports_neither_numpy_nor_pydantic():
    found = _probe(
        "from posekit.cli import app\n"
        "import typer.testing\n"
        "result = typer.testing.CliRunner().invoke(app, ['--help'])\n"
        "assert result.exit_code == 0, result.output"
    )
    assert found == {"loaded": [], "numpy": False, "pydantic": False}


def test_listing_and_validating_every_method_loads_no_heavy_library():
    found = _probe(
        "from posekit.registry import get_registry\n"
        "from posekit.config import check_pipeline, read_yaml\n"
        "from pathlib import Path\n"
        "registry = get_registry()\n"
        "methods = registry.describe()\n"
        "assert len(methods) == len(registry.names()) > 20\n"
        "for path in sorted(Path('pipelines').glob('*.yaml')):\n"
        "    spec, problems = check_pipeline(read_yaml(path), registry, file=str(path))\n"
        "    assert not problems, problems"
    )
    assert found["loaded"] == [], f"imported at start-up: {found['loaded']} (bind them with posekit.lazy.lazy_module)"


def test_lazy_module_runs_on_first_use_and_is_the_real_module():
    code = (
        "import sys\n"
        "from posekit.lazy import lazy_module\n"
        "m = lazy_module('colorsys')\n"
        "assert type(m).__name__ == '_LazyModule'\n"
        "assert abs(m.rgb_to_hsv(1.0, 0.0, 0.0)[2] - 1.0) < 1e-12\n"
        "import colorsys\n"
        "assert colorsys is m and type(m).__name__ == 'module'\n"
        "print('ok')"
    )
    _assert_prints_ok(code)


def test_lazy_module_reports_a_missing_library_at_binding_time():
    with pytest.raises(ModuleNotFoundError, match="no_such_library_xyz"):
        lazy_module("no_such_library_xyz")


def test_warm_runs_every_deferred_module():
    code = (
        "import sys\n"
        "import posekit.geometry.render\n"
        "from posekit.lazy import warm\n"
        "assert type(sys.modules['cv2']).__name__ == '_LazyModule'\n"
        "names = warm()\n"
        "assert 'cv2' in names, names\n"
        "assert all(type(sys.modules[n]).__name__ == 'module' for n in names)\n"
        "print('ok')"
    )
    _assert_prints_ok(code)


def _assert_prints_ok(code: str) -> None:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "ok", out.stderr


def test_a_pipeline_call_runs_the_deferred_imports_first():
    code = (
        "import sys\n"
        "sys.path.insert(0, 'tests')\n"
        "import posekit.geometry.render  # binds cv2 lazily\n"
        "from toy import box_frame, make_registry\n"
        "from posekit.runner import load_pipeline\n"
        "assert type(sys.modules['cv2']).__name__ == '_LazyModule'\n"
        "config = {'name': 'toy', 'nodes': {'detect': {'uses': 'detectors.blob'}}}\n"
        "load_pipeline(config, registry=make_registry())(box_frame(), {})\n"
        "assert type(sys.modules['cv2']).__name__ == 'module', 'a frame ran before the deferred imports'\n"
        "print('ok')"
    )
    _assert_prints_ok(code)


def test_the_methods_table_imports_no_plugin_module():
    code = (
        "import contextlib, io, sys\n"
        "from posekit.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()) as table:\n"
        "    assert main(['plugins']) == 0\n"
        "assert 'detectors.depth_clusters' in table.getvalue()\n"
        "plugins = sorted(n for n in sys.modules if n.startswith('posekit.plugins.'))\n"
        "assert not plugins, plugins\n"
        "print('ok')"
    )
    _assert_prints_ok(code)

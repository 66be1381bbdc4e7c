"""Shared test helpers: where ../shared lives, and skips that say why."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# same tests, same examples: property tests draw from a fixed seed (set HYPOTHESIS_PROFILE=explore to search)
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("STL2GCODE_SHARED", REPO.parent / "shared"))
MODELS = SHARED / "models"


def shared_models() -> list[Path]:
    """The real printer parts in ../shared/models (empty when ../shared is absent)."""
    return sorted(MODELS.glob("*.stl")) if MODELS.is_dir() else []


def model_params(exclude: tuple[str, ...] = ()):
    """pytest params over ../shared/models (less the stems in `exclude`), or one skipped param saying why."""
    models = shared_models()
    if not models:
        return [pytest.param(None, marks=pytest.mark.skip(reason=f"{MODELS} not found: ../shared is absent"))]
    return [pytest.param(p, id=p.stem) for p in models if p.stem not in exclude]


def require_program(name: str) -> str:
    """Path of a program on PATH, or skip the test naming the Debian package to install."""
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} not on PATH (CI installs it with scripts/system-deps.sh)")
    return path


def read_xwd(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an XWD file of 32-bit pixels (what Xvfb -fbdir keeps its screen in)."""
    data = path.read_bytes()
    header = np.frombuffer(data[:100], dtype=">u4")
    header_size, width, height, byte_order, bytes_per_line, colours = (int(header[i]) for i in (0, 4, 5, 7, 12, 19))
    start = header_size + 12 * colours
    pixels = np.frombuffer(data[start : start + bytes_per_line * height], dtype=np.uint8).reshape(height, bytes_per_line)
    pixels = pixels[:, : 4 * width].reshape(height, width, 4)
    return pixels[..., [2, 1, 0]] if byte_order == 0 else pixels[..., [1, 2, 3]]


#: test modules whose tests share costly module-scoped fixtures (a slice, a PrusaSlicer or Cura run):
#: under pytest-xdist each goes whole to one worker, so each fixture is built once
ONE_WORKER_MODULES = frozenset({
    "test_cli.py",  # quick_slice
    "test_cura_plugin.py",  # cura_run: real Cura under Xvfb
    "test_estimate.py",  # rendered: five slices
    "test_hole_fidelity.py",  # prusaslicer_block
    "test_hosts.py",  # prusa, voron
    "test_report.py",  # report_dir, analysis
})


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """`pytest -n N` (pyproject's addopts: -n auto): each test to any free worker, except that the tests
    of a module in ONE_WORKER_MODULES go together (largest such modules first)."""
    if config.getvalue("dist") != "load":
        return None
    from xdist.scheduler import LoadScopeScheduling

    class ModuleOrTestScheduling(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            module = nodeid.split("::", 1)[0]
            return module if module.rsplit("/", 1)[-1] in ONE_WORKER_MODULES else nodeid

    return ModuleOrTestScheduling(config, log)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """With STL2GCODE_NO_SKIPS set (CI, where every program and ../shared are present), a skipped
    test is a failure: an integration test must not pass CI by not running."""
    outcome = yield
    report = outcome.get_result()
    if report.skipped and os.environ.get("STL2GCODE_NO_SKIPS") and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped, but STL2GCODE_NO_SKIPS is set: {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    """The same for a whole module skipped while it is collected (a module-level importorskip):
    with STL2GCODE_NO_SKIPS set it is a collection error, which fails the run."""
    outcome = yield
    report = outcome.get_result()
    if report.skipped and os.environ.get("STL2GCODE_NO_SKIPS"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"{collector.nodeid} skipped while collected, but STL2GCODE_NO_SKIPS is set: {reason}"

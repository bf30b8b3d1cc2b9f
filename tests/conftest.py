"""Shared fixtures: one OpenCL renderer per test session (kernels are built once)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

FAILURES = Path(__file__).parent / "_failures"


@pytest.fixture(scope="session")
def renderer():
    import tbuffer
    return tbuffer.Renderer()


@pytest.fixture
def save_on_failure(request):
    """Call with (name, image) to keep a rendered Image when the test fails."""
    kept = []
    yield kept.append
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed:
        FAILURES.mkdir(exist_ok=True)
        for name, img in kept:
            img.save(FAILURES / f"{request.node.name}_{name}.exr")
            img.save(FAILURES / f"{request.node.name}_{name}.png")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)


def scene_from_toml(text: str, tmp_path: Path, name: str = "scene.toml"):
    import tbuffer
    path = tmp_path / name
    path.write_text(text)
    return tbuffer.load_scene(path)


def run_main(*args) -> int:
    """Run `tbuffer ...` in-process; return the exit code (0 when it returns)."""
    from tbuffer.tools.cli import main
    try:
        main([str(a) for a in args])
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else 1
    return 0


def boundary_mask(covered: np.ndarray) -> np.ndarray:
    """Covered pixels with at least one uncovered 4-neighbour (image edge excluded)."""
    c = covered
    inner = np.zeros_like(c)
    inner[1:-1, 1:-1] = (c[1:-1, 1:-1] & c[:-2, 1:-1] & c[2:, 1:-1] & c[1:-1, :-2] & c[1:-1, 2:])
    edge = c & ~inner
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = False
    return edge

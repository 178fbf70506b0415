"""The first run after an install: it says it is compiling, once, and its real-time factor leaves the compile out.

A fresh copy of the package (its source, models and formulations, no ``__pycache__``) in a temporary
folder, with ``NUMBA_CACHE_DIR`` on an empty folder: the first ``lwhr-qp run`` compiles numba's
kernels (about 20 s), the second loads them from that cache.  Each is its own process, as a user's
two commands are.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lwhr_qp.jit_clock import COMPILING_MESSAGE

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def fresh_copy(tmp_path_factory):
    root = tmp_path_factory.mktemp("fresh")
    shutil.copytree(REPO / "lwhr_qp", root / "lwhr_qp", ignore=shutil.ignore_patterns("__pycache__", "_data"))
    for folder in ("models", "formulations"):
        shutil.copytree(REPO / folder, root / folder)
    (root / "cache").mkdir()
    return root


def _run(root: Path, out: str):
    env = {**os.environ, "PYTHONPATH": str(root), "NUMBA_CACHE_DIR": str(root / "cache"), "MUJOCO_GL": "egl"}
    argv = ["run", "--course", "flat", "--duration", "0.05", "--quiet", "--out", str(root / out)]
    code = f"import sys, lwhr_qp; print(lwhr_qp.__file__); from lwhr_qp.cli import main; sys.exit(main({argv!r}))"
    p = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert Path(p.stdout.splitlines()[0]).is_relative_to(root)  # the copy, not the checkout
    return p.stderr, json.loads((root / out / "metrics.json").read_text())


@pytest.mark.slow
def test_first_run_says_it_compiles_and_its_real_time_factor_leaves_the_compile_out(fresh_copy):
    err1, m1 = _run(fresh_copy, "first")
    err2, m2 = _run(fresh_copy, "second")
    assert err1.count(COMPILING_MESSAGE) == 1, err1  # once, though a dozen kernels compile
    assert COMPILING_MESSAGE not in err2, err2  # the second process loads them from the cache
    assert any(fresh_copy.joinpath("cache").rglob("*.nbi"))  # ... which the first one filled
    assert m1["compile_s"] > 0.0 and m1["startup_s"] >= m1["compile_s"]
    assert m2["compile_s"] == 0.0 and m2["startup_s"] > 0.0  # a cache load is numba's work too
    # the loop's own wall time, sim_time / real_time_factor, excludes the compile: with it included
    # it could not be shorter than the compile alone
    for m in (m1, m2):
        assert m["sim_time_s"] == pytest.approx(0.05, abs=2e-3)
    assert m1["sim_time_s"] / m1["real_time_factor"] < m1["compile_s"]


def test_the_clock_times_a_compile_in_the_thread_that_compiles():
    """A fresh numba function compiled in a worker thread: that thread's totals grow by a compile, the
    main thread's do not (runs in threads, as on a Dask worker, time their own loops)."""
    import threading

    numba = pytest.importorskip("numba")
    from lwhr_qp import jit_clock

    jit_clock.watch()
    before, seen = jit_clock.totals(), {}

    def work():
        t0 = jit_clock.totals()
        numba.njit(lambda x: x * 2.0 + 1.0)(3.0)  # compiles here (no cache for a lambda)
        seen["delta"] = [b - a for a, b in zip(t0, jit_clock.totals())]

    th = threading.Thread(target=work)
    th.start()
    th.join()
    startup, compile_ = seen["delta"]
    assert compile_ > 0.0 and startup >= compile_
    assert jit_clock.totals() == before

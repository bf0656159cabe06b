"""The Ray backend on a local two-CPU Ray: the same numbers as the local backend.

One Ray for the module (``ray.init(num_cpus=2)``, quiet), shut down at its end. The
grids are tiny (a few frames, N=3, M=6) so that the module stays within seconds.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from handsearch.cli import main  # noqa: E402
from handsearch.regressors.zoo import default_model_path  # noqa: E402
from handsearch.report.grid import write_grid_report  # noqa: E402
from handsearch.scale import LocalBackend, RayBackend  # noqa: E402
from handsearch.search.grid import Cell, run_grid  # noqa: E402

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip

DATA = "synthetic:third:test"
CELLS = [Cell("HierForest", chains=1, samples=6), Cell("HS_FO_P", chains=3, samples=6)]


@pytest.fixture(scope="module", autouse=True)
def local_ray(tmp_path_factory):
    before = os.environ.get("HANDSEARCH_CACHE")
    os.environ["HANDSEARCH_CACHE"] = str(tmp_path_factory.mktemp("cache"))  # workers inherit it
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    yield
    ray.shutdown()
    if before is None:
        os.environ.pop("HANDSEARCH_CACHE", None)
    else:
        os.environ["HANDSEARCH_CACHE"] = before


def _csv_without_timing(directory: Path) -> list[dict]:
    rows = list(csv.DictReader((directory / "grid.csv").open()))
    for row in rows:
        row.pop("ms_per_frame")
    return rows


def test_ray_grid_has_the_local_grid_numbers(tmp_path):
    local = run_grid(CELLS, DATA, 6, tmp_path / "local", backend=LocalBackend(1))
    with RayBackend() as backend:  # the module's Ray, left running
        assert backend.workers == 2
        far = run_grid(CELLS, DATA, 6, tmp_path / "ray", backend=backend)
    assert ray.is_initialized()
    for a, b in zip(local, far):
        np.testing.assert_allclose(b.errors, a.errors, atol=1e-9)
        assert b.metrics["backend"] == "ray" and b.metrics["jobs"] == 2
        assert a.metrics["backend"] == "local" and a.metrics["jobs"] == 1
    write_grid_report(local, tmp_path / "local", DATA)
    write_grid_report(far, tmp_path / "ray", DATA)
    assert _csv_without_timing(tmp_path / "ray") == _csv_without_timing(tmp_path / "local")


def test_cli_grid_on_ray_resumes_a_local_grid(tmp_path, capsys):
    out = tmp_path / "grid"
    argv = ["grid", "--variants", "HierForest,HS_FO_N", "--frames", "4", "--N", "2", "--M", "4",
            "--no-sweep", "--out", str(out), "--quiet"]  # fmt: skip
    assert main([*argv[:2], "HierForest", *argv[3:]]) == 0  # one cell, locally
    capsys.readouterr()
    assert main([*argv, "--backend", "ray"]) == 0
    err = capsys.readouterr().err
    assert "kept HierForest" in err and "ran  HS_FO_N" in err  # the local cell is kept


def _running_task_pids() -> list[int]:
    """Ray worker processes that are running a task now (their title names it)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                title = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if title.startswith(b"ray::_run_task"):
                pids.append(int(entry.name))
    return pids


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs /proc")
def test_a_task_whose_worker_dies_is_retried_with_the_same_result(tmp_path):
    cell = [Cell("HS_FO_P", chains=3, samples=6)]
    expected = run_grid(cell, DATA, 8, tmp_path / "local", backend=LocalBackend(1))[0]
    killed: list[int] = []
    results: list = []

    def grid():
        with RayBackend() as backend:
            results.extend(run_grid(cell, DATA, 8, tmp_path / "ray", backend=backend))

    thread = threading.Thread(target=grid)
    thread.start()
    deadline = time.monotonic() + 60
    while not killed and thread.is_alive() and time.monotonic() < deadline:
        pids = _running_task_pids()
        if pids:
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])
        time.sleep(0.01)
    thread.join(timeout=120)
    assert killed, "no worker was caught running a task"
    assert not thread.is_alive() and results
    np.testing.assert_allclose(results[0].errors, expected.errors, atol=1e-9)


def test_ray_synthesis_writes_the_local_shards_byte_for_byte(tmp_path, capsys):
    argv = ["data", "synth", "--frames", "5", "--shard-size", "2", "--realistic", "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "local")]) == 0
    assert main([*argv, "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    names = sorted(p.name for p in (tmp_path / "local").iterdir())
    assert names == ["dataset.json", "shard-00000.npz", "shard-00001.npz", "shard-00002.npz",
                     "synth.json"]  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "ray").iterdir()) == names
    for name in names:
        local = (tmp_path / "local" / name).read_bytes()
        assert (tmp_path / "ray" / name).read_bytes() == local, name


def test_cli_run_on_ray_gives_the_local_predictions(tmp_path, capsys):
    argv = ["run", "--variant", "HS_FO_P", "--frames", "6", "--N", "3", "--M", "6",
            "--batch", "2", "--quiet"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "local")]) == 0
    assert main([*argv, "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    capsys.readouterr()
    local = (tmp_path / "local" / "predictions_uvd.txt").read_text()
    assert (tmp_path / "ray" / "predictions_uvd.txt").read_text() == local
    metrics = json.loads((tmp_path / "ray" / "metrics.json").read_text())
    assert metrics["backend"] == "ray" and metrics["jobs"] == 2 and metrics["frames"] == 6


@pytest.mark.skipif(not default_model_path("sgn").is_file(), reason="no shipped SGN model")
def test_cli_eval_dist_on_ray_draws_the_local_samples(tmp_path, capsys):
    argv = ["eval-dist", "--regressor", "sgn", "--frames", "40", "--samples", "1,5"]
    assert main([*argv, "--out", str(tmp_path / "local")]) == 0  # two chunks of frames
    assert main([*argv, "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    capsys.readouterr()
    local = json.loads((tmp_path / "local" / "metrics.json").read_text())
    far = json.loads((tmp_path / "ray" / "metrics.json").read_text())
    assert far.pop("config") == local.pop("config")
    # equal up to float rounding (a Ray task runs torch on one thread, which sums in
    # another order)
    assert _numbers(far).keys() == _numbers(local).keys()
    for key, value in _numbers(local).items():
        assert _numbers(far)[key] == pytest.approx(value, rel=1e-6, abs=1e-9), key


def _numbers(tree, prefix: str = "") -> dict:
    """Every number of a JSON tree by its path."""
    if isinstance(tree, dict):
        return {
            k: v for key, sub in tree.items() for k, v in _numbers(sub, f"{prefix}/{key}").items()
        }
    if isinstance(tree, list):
        return {
            k: v for i, sub in enumerate(tree) for k, v in _numbers(sub, f"{prefix}/{i}").items()
        }
    return {prefix: tree} if isinstance(tree, (int, float)) and not isinstance(tree, bool) else {}

"""The backend layer without Ray: the local backend, names, and the errors of a bad choice."""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from handsearch.cli import main
from handsearch.names import BACKENDS
from handsearch.scale import BACKENDS as REGISTRY
from handsearch.scale import BackendError, LocalBackend, make_backend


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def _square_plus(shared, x):
    return shared.get() + x * x


def test_the_parser_names_are_the_registry():
    assert tuple(REGISTRY) == BACKENDS


@pytest.mark.parametrize("jobs", [1, 2])
def test_local_backend_hands_back_every_task_by_index(jobs):
    with LocalBackend(jobs) as backend:
        shared = backend.share(10, "ten", int)  # workers get int() == 0; in-process: 10
        results = dict(backend.map(_square_plus, [(shared, x) for x in range(7)]))
    base = 10 if jobs == 1 else 0
    assert results == {i: base + i * i for i in range(7)}


def test_bad_backends_are_named():
    with pytest.raises(BackendError, match="unknown backend 'spark'; known backends: local, ray"):
        make_backend("spark")
    with pytest.raises(BackendError, match="--address is for --backend ray"):
        make_backend("local", address="auto")
    with pytest.raises(BackendError, match="--jobs must be >= 1, got 0"):
        make_backend("local", jobs=0)


def test_backend_ray_without_ray_says_how_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    code = main(["grid", "--backend", "ray", "--variants", "HierForest", "--frames", "2",
                 "--no-sweep", "--out", str(tmp_path / "g"), "--quiet"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert err[-1] == "handsearch: error: --backend ray needs Ray: pip install 'handsearch[ray]'"
    assert not any("Traceback" in line for line in err)


def test_unknown_backend_is_a_usage_error(capsys):
    assert main(["grid", "--backend", "spark"]) == 2
    assert "invalid choice: 'spark'" in capsys.readouterr().err


def test_unreachable_address_fails_fast_with_one_line(tmp_path, capsys):
    pytest.importorskip("ray")
    argv = ["grid", "--backend", "ray", "--address", "127.0.0.1:1", "--variants", "HierForest",
            "--frames", "2", "--no-sweep", "--out", str(tmp_path / "g")]  # fmt: skip
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert err[-1].startswith("handsearch: error: --address 127.0.0.1:1: no Ray cluster reachable")
    with pytest.raises(BackendError, match="expected HOST:PORT"):
        make_backend("ray", address="nonsense")


def test_a_shard_depends_on_its_frames_only(third_frames, tmp_path):
    from handsearch.data.shards import read_shard, shard_bytes, write_shard

    first = shard_bytes(third_frames[:3])
    time.sleep(2.1)  # a zip's clock stamp has 2 s steps: a stamp would differ now
    assert shard_bytes(third_frames[:3]) == first
    write_shard(tmp_path / "a.npz", third_frames[:3])
    assert (tmp_path / "a.npz").read_bytes() == first
    back = read_shard(tmp_path / "a.npz")
    np.testing.assert_array_equal(back[2].depth, third_frames[2].depth.astype(np.float32))
    with pytest.raises(ValueError, match="where-it-goes: cannot write a shard with no frames"):
        shard_bytes([], "where-it-goes")

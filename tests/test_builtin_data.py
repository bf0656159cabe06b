"""One spec, one data set: the built-in synthetic splits and frame counts honoured or refused."""

import dataclasses
import json

import numpy as np
import pytest

from handsearch.data.builtin import CACHE_BLOCK, SPLITS, synthetic_set
from handsearch.data.sources import frame_count, load_frames, open_source, parse_spec
from handsearch.data.synthetic import SyntheticConfig, generate_frames, synthesis_recipe


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.mark.parametrize("split", ["test", "train"])
@pytest.mark.parametrize("recipe", ["", ":plain"])
def test_a_split_is_one_fixed_sequence(split, recipe):
    seed, size = SPLITS[split]
    source = open_source(f"synthetic:ego:{split}{recipe}")
    assert len(source) == size and source.name == f"synthetic:ego:{split}{recipe}"
    config = SyntheticConfig(view="ego") if recipe else SyntheticConfig.realistic("ego")
    expected = next(generate_frames(1, config, seed, start=3))
    np.testing.assert_array_equal(source[3].depth, expected.depth)
    np.testing.assert_array_equal(source[3].joints, expected.joints)


def test_the_default_recipe_is_realistic_and_plain_is_kept_by_name():
    realistic = open_source("synthetic:third:test")
    plain = open_source("synthetic:third:test:plain")
    assert realistic.config == SyntheticConfig.realistic("third")
    assert plain.config == SyntheticConfig(view="third")
    assert not np.array_equal(realistic[0].depth, plain[0].depth)
    assert str(parse_spec("synthetic:third:test")) == "synthetic:third:test"
    assert str(parse_spec("synthetic:ego:train:plain")) == "synthetic:ego:train:plain"
    with pytest.raises(ValueError, match="unknown recipe 'noisy'"):
        parse_spec("synthetic:third:test:noisy")
    with pytest.raises(ValueError, match="unknown recipe 'realistic'"):
        parse_spec("synthetic:third:test:realistic")  # one name per set: the default is unwritten


def test_free_arm_is_the_realistic_recipe_without_the_arm_limit():
    free, realistic = open_source("synthetic:ego:test:free-arm"), open_source("synthetic:ego:test")
    assert free.config.arm.max_hidden == 1.0 and realistic.config.arm.max_hidden == 0.5
    assert free.config == dataclasses.replace(
        realistic.config, arm=dataclasses.replace(realistic.config.arm, max_hidden=1.0)
    )
    # the recipe written before the limit existed: old directories resume under free-arm
    assert "max_hidden" not in synthesis_recipe(free.config, 1)["arm"]
    assert synthesis_recipe(realistic.config, 1)["arm"]["max_hidden"] == 0.5
    # test frame 85: the unlimited arm hides the whole hand; the limited one is turned
    assert free[85].visible.sum() == 0 and free[85].meta["arm"]["turns"] == 0
    assert realistic[85].visible.sum() > 0 and realistic[85].meta["arm"]["turns"] > 0
    np.testing.assert_array_equal(free[3].depth, realistic[3].depth)  # frame 3 was never turned
    assert str(parse_spec("synthetic:ego:train:free-arm")) == "synthetic:ego:train:free-arm"


def test_a_conversion_records_the_generator_and_refuses_another(tmp_path):
    from handsearch.data.builtin import source_digest
    from handsearch.data.convert import RECIPE_FILE, convert
    from handsearch.data.shards import ShardError

    out = tmp_path / "c"
    convert("synthetic:ego:train", out, shard_size=2, limit=2)
    recipe = json.loads((out / RECIPE_FILE).read_text())
    assert recipe["generator"] == source_digest(open_source("synthetic:ego:train"))
    assert recipe["generator"] != source_digest(open_source("synthetic:ego:train:free-arm"))
    (out / "shard-00000.npz").unlink()
    (out / "dataset.json").unlink()
    # an older directory whose generator differs (the same spec name) is not resumed
    (out / RECIPE_FILE).write_text(json.dumps({**recipe, "generator": "0123456789"}))
    with pytest.raises(ShardError, match="other settings"):
        convert("synthetic:ego:train", out, shard_size=2, limit=2)


def test_train_and_test_frames_differ():
    test, train = synthetic_set("third", "test"), synthetic_set("third", "train")
    assert SPLITS["test"][0] != SPLITS["train"][0]
    assert not np.allclose(test[0].joints, train[0].joints)


def test_cached_test_frames_equal_the_lazy_ones_and_grow_in_blocks(cache):
    lazy = open_source("synthetic:third:test")
    first = load_frames("synthetic:third:test", 3)
    assert len(first) == 3
    for i in range(3):
        np.testing.assert_array_equal(first[i].depth, lazy[i].depth)
    (directory,) = cache.iterdir()
    shard = directory / "shard-00000.npz"
    assert shard.is_file() and len(load_frames("synthetic:third:test", CACHE_BLOCK)) == CACHE_BLOCK
    stamp = shard.stat().st_mtime_ns
    more = load_frames("synthetic:third:test", CACHE_BLOCK + 1)  # one more block, the first kept
    assert shard.stat().st_mtime_ns == stamp and len(list(directory.glob("shard-*.npz"))) == 2
    np.testing.assert_array_equal(more[CACHE_BLOCK].depth, lazy[CACHE_BLOCK].depth)
    with pytest.raises(IndexError, match="out of range"):
        more[CACHE_BLOCK + 1]


def test_training_frames_are_not_cached(cache):
    frames = load_frames("synthetic:third:train", 50_000)  # lazy: nothing rendered yet
    assert len(frames) == 50_000 and frames[7].meta["view"] == "third"
    assert not cache.exists()


@pytest.mark.parametrize(
    ("spec", "count", "message"),
    [
        (
            "synthetic:third:test",
            1001,
            "--frames 1001 is more than the 1000 frames of synthetic:third:test",
        ),
        ("synthetic:third:train", 0, "--frames must be >= 1"),
        ("synthetic:third", 5, "say which built-in set"),
    ],
)
def test_counts_are_honoured_or_refused(spec, count, message):
    with pytest.raises(ValueError, match=message):
        load_frames(spec, count)


def test_a_default_adapts_an_explicit_count_does_not():
    assert frame_count(None, 50, default=100) == 50
    assert frame_count(None, 500, default=100) == 100
    assert frame_count(None, 500) == 500
    assert frame_count(80, 500, default=100) == 80
    with pytest.raises(ValueError, match="--limit 600 is more than the 500 frames of x"):
        frame_count(600, 500, default=100, flag="--limit", data="x")
    with pytest.raises(ValueError, match="whole number"):
        frame_count(2.5, 500)


def test_converting_the_training_split_needs_a_limit(tmp_path, capsys):
    from handsearch.cli import main

    out = tmp_path / "train"
    assert main(["data", "convert", "synthetic:third:train", "--out", str(out)]) == 2
    assert "1,000,000 frames; say how many with --limit N" in capsys.readouterr().err
    assert not out.exists()
    assert main(["data", "convert", "synthetic:third:train", "--limit", "3", "--out", str(out),
                 "--quiet"]) == 0  # fmt: skip
    assert "3 frames" in capsys.readouterr().out


def test_a_skipped_conversion_holds_the_next_frames_in_the_same_bytes(tmp_path, capsys):
    """--skip K --limit N writes source frames K..K+N-1; --jobs 2 writes the same bytes."""
    from handsearch.cli import main
    from handsearch.data.shards import ShardDataset

    spec = "synthetic:third:train"
    common = ["--shard-size", "2", "--quiet"]
    assert main(["data", "convert", spec, "--limit", "6", "--out", str(tmp_path / "all"),
                 *common]) == 0  # fmt: skip
    assert main(["data", "convert", spec, "--skip", "2", "--limit", "4", "--out",
                 str(tmp_path / "late"), *common]) == 0  # fmt: skip
    assert "(from frame 2)" in capsys.readouterr().out
    assert main(["data", "convert", spec, "--skip", "2", "--limit", "4", "--jobs", "2",
                 "--out", str(tmp_path / "jobs"), *common]) == 0  # fmt: skip
    for k in (1, 2):
        first = (tmp_path / "all" / f"shard-{k:05d}.npz").read_bytes()
        assert (tmp_path / "late" / f"shard-{k - 1:05d}.npz").read_bytes() == first
        assert (tmp_path / "jobs" / f"shard-{k - 1:05d}.npz").read_bytes() == first
    late = ShardDataset(tmp_path / "late")
    np.testing.assert_array_equal(late[0].depth, open_source(spec)[2].depth)
    assert late.info["first_source_frame"] == 2
    assert main(["data", "convert", "synthetic:third:test", "--skip", "999999", "--out",
                 str(tmp_path / "none")]) == 2  # fmt: skip
    assert "--skip" in capsys.readouterr().err

import json
import subprocess
import sys

import pytest

from handsearch import __version__
from handsearch.cli import main


def run(*argv):
    return main(list(argv))


def test_synth_info_show(tmp_path, capsys):
    out = tmp_path / "set"
    assert (
        run(
            "data",
            "synth",
            "--frames",
            "6",
            "--view",
            "ego",
            "--seed",
            "3",
            "--out",
            str(out),
            "--quiet",
        )
        == 0
    )
    assert "wrote 6 ego-view frames" in capsys.readouterr().out
    assert run("data", "info", str(out), "--json") == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 6 and info["image"] == [320, 240] and info["view"] == "ego"
    assert 0 <= info["occluded_finger_joint_rate"] <= 1
    assert run("data", "info", str(out)) == 0
    assert "occluded finger-joint rate" in capsys.readouterr().out
    png = tmp_path / "f.png"
    assert run("show", str(out), "--index", "-1", "--out", str(png)) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_usage_errors_exit_2_with_one_line(tmp_path, capsys):
    assert run("data", "synth", "--frames", "0", "--out", str(tmp_path)) == 2
    err = capsys.readouterr().err.strip()
    assert "--frames" in err and "positive integer" in err and len(err.splitlines()) == 1
    assert run("data", "synth", "--view", "side", "--out", str(tmp_path)) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert run("frobnicate") == 2


def test_failures_exit_1_with_one_line_and_no_traceback(tmp_path, capsys):
    assert run("data", "info", str(tmp_path / "missing")) == 1
    err = capsys.readouterr().err
    assert err.startswith("handsearch: error:") and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "dataset.json").write_text(
        '{"format": "handsearch-shards", "version": 1, '
        '"shards": [{"file": "s.npz", "frames": 1}], '
        '"camera": [240, 240, 160, 120], "width": 320, "height": 240}'
    )
    (bad / "s.npz").write_bytes(b"\x00" * 10)
    assert run("show", str(bad), "--out", str(tmp_path / "x.png")) == 1
    err = capsys.readouterr().err
    assert "s.npz" in err and "not a readable" in err
    assert not (tmp_path / "x.png").exists()


def test_show_index_out_of_range(tmp_path, capsys):
    run("data", "synth", "--frames", "2", "--out", str(tmp_path / "d"), "--quiet")
    assert run("show", str(tmp_path / "d"), "--index", "9", "--out", str(tmp_path / "y.png")) == 2
    assert "has 2 frames" in capsys.readouterr().err


def test_debug_shows_the_traceback(tmp_path):
    with pytest.raises(Exception, match="not a directory"):
        run("--debug", "data", "info", str(tmp_path / "missing"))


def test_console_script_version_and_help():
    done = subprocess.run(
        [sys.executable, "-m", "handsearch.cli", "--version"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert done.stdout.strip() == f"handsearch {__version__}"
    for argv in (["--help"], ["data", "--help"], ["data", "synth", "--help"], ["show", "--help"]):
        done = subprocess.run(
            [sys.executable, "-m", "handsearch.cli", *argv], capture_output=True, text=True
        )
        assert done.returncode == 0 and "usage:" in done.stdout
    synth_help = subprocess.run(
        [sys.executable, "-m", "handsearch.cli", "data", "synth", "--help"],
        capture_output=True,
        text=True,
    ).stdout
    assert "(default: third)" in synth_help and "--seed" in synth_help


HEAVY = ("torch", "numba", "sklearn", "scipy", "matplotlib")


@pytest.mark.parametrize(
    "argv",
    [["--help"], ["run", "--help"], ["grid", "--help"], ["train", "--help"],
     ["eval-dist", "--help"], ["data", "synth", "--help"], ["show", "--help"]],
)  # fmt: skip
def test_help_imports_none_of_the_numerical_stack(argv):
    code = (
        "import sys\n"
        "from handsearch.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit as exc:\n"
        "    assert exc.code == 0, exc.code\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_the_parsers_choices_are_the_registries_names():
    from handsearch.data.predictions import FORMATS
    from handsearch.names import (
        EVAL_DATASETS,
        REGRESSOR_NAMES,
        RL_ACTIONS,
        RL_ALGOS,
        RL_ENVS,
        RL_REFINE_ACTIONS,
        VARIANT_NAMES,
    )
    from handsearch.regressors.zoo import REGRESSORS
    from handsearch.rl.actions import ACTIONS, REFINE_ACTIONS
    from handsearch.rl.train import ALGOS, ENVS
    from handsearch.search.variants import VARIANTS

    assert tuple(FORMATS) == EVAL_DATASETS
    assert tuple(REGRESSORS) == REGRESSOR_NAMES
    assert tuple(VARIANTS) == VARIANT_NAMES
    assert tuple(ENVS) == RL_ENVS
    assert tuple(ALGOS) == RL_ALGOS
    assert tuple(ACTIONS) == RL_ACTIONS
    assert tuple(REFINE_ACTIONS) == RL_REFINE_ACTIONS


def test_egocentric_regressors_train_on_egocentric_frames_by_default():
    from handsearch.cli.train import _default_data
    from handsearch.names import EGO_REGRESSORS, REGRESSOR_NAMES, training_view
    from handsearch.regressors.train_job import DENSITY

    assert set(DENSITY) < set(EGO_REGRESSORS) <= set(REGRESSOR_NAMES)
    assert _default_data("cnn-ego") == "synthetic:ego:train"
    assert _default_data("cnn") == "synthetic:third:train"
    assert [training_view(n) for n in ("hmdn", "cnn-ego", "forest")] == ["ego", "ego", "third"]


def test_a_reader_that_leaves_early_is_not_an_error():
    # `handsearch ... | head -1`: the pipe closes before the output is written
    import subprocess
    import sys

    script = ("import sys; from handsearch.cli import main; "
              "sys.exit(main(['optimizers']))")  # fmt: skip
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE)  # fmt: skip
    child.stdout.close()  # before the child prints anything
    err = child.stderr.read().decode()
    assert child.wait(timeout=120) == 141
    assert err == ""  # no "error", no traceback


def test_the_handler_import_pauses_the_collector_and_freezes_what_it_made():
    # A fresh interpreter: the handler's module is imported for the first time there.
    code = (
        "import gc, sys\n"
        "from handsearch.cli.main import _handler\n"
        "before = gc.get_freeze_count()\n"
        "fn = _handler('handsearch.cli.run:run_command')\n"
        "assert callable(fn) and gc.isenabled()\n"
        "frozen = gc.get_freeze_count()\n"
        "assert frozen > before + 100_000, (before, frozen)  # torch's objects among them\n"
        "gc.disable()\n"
        "assert _handler('handsearch.cli.run:run_command') is fn and not gc.isenabled()\n"
        "assert gc.get_freeze_count() == frozen  # a module imported before: left alone\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)

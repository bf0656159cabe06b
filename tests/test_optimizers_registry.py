"""The optimizer registry: names, options, runtime registration, entry points and the CLI."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from handsearch.cli import main
from handsearch.optimizers import (
    PSO,
    Optimizer,
    available,
    describe,
    make,
    minimize,
    refresh,
    register,
    unregister,
)
from handsearch.optimizers.testfunctions import SPHERE

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def clean_registry():
    """Forget entry-point registrations and the plugin module, before and after.

    Request it before ``monkeypatch`` so that its teardown runs after sys.path is restored.
    """
    refresh()
    yield
    sys.modules.pop("demo_opt", None)
    refresh()


def test_builtins_are_registered_on_import():
    names = available()
    for name in ["naive", "pso", "pso-pyswarms", "cma", "cma-ref", "random", "random-fixed"]:
        assert name in names
        assert {i.name: i.origin for i in describe()}[name] == "built-in"
    assert "nevergrad:<Name>" in [i.name for i in describe()]


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(
        ValueError,
        match=r"unknown optimizer 'psoo' \(did you mean 'pso'\?\); known: cma, cma-ref, naive, pso",
    ):
        make("psoo")
    with pytest.raises(ValueError, match="nevergrad:<Name>"):
        make("frobnicate")
    with pytest.raises(ValueError, match="unknown optimizer 'nope:X'"):
        make("nope:X")
    with pytest.raises(ValueError, match="unknown optimizer"):
        minimize("frobnicate", SPHERE.problem(2, np.random.default_rng(0)), 10, rng=0)


def test_unknown_option_names_it_and_the_accepted_ones():
    with pytest.raises(
        ValueError,
        match=r"'pso' has no option 'bogus'; its options are: swarm_size, w, c1, c2, vmax",
    ):
        make("pso", bogus=1)
    with pytest.raises(ValueError, match=r"'naive' has no option 'w'; its options are: \(none\)"):
        make("naive", w=1)


@pytest.mark.parametrize(
    ("name", "options", "match"),
    [
        ("pso", {"swarm_size": 0}, "swarm_size must be an integer >= 1"),
        ("pso", {"w": -0.1}, "option w must be finite and >= 0"),
        ("pso", {"c1": float("nan")}, "option c1 must be a real number"),
        ("pso", {"vmax": 0}, "option vmax must be > 0"),
        ("random", {"shrink": 1.5}, r"option shrink must be in \(0, 1\]"),
        ("random", {"popsize": 2.5}, "popsize must be an integer"),
        ("cma", {"sigma": -1}, "option sigma must be finite and > 0"),
        ("cma", {"diagonal": "yes"}, "diagonal must be True or False"),
        ("cma", {"popsize": 1}, "option popsize must be None or an integer >= 2"),
        ("cma-ref", {"sigma": -1}, "option sigma must be finite and > 0"),
        ("cma-ref", {"popsize": 0}, "option popsize must be an integer >= 1"),
    ],
)
def test_bad_option_values_fail_at_make(name, options, match):
    with pytest.raises(ValueError, match=match):
        make(name, **options)


def test_variants_are_one_class_with_other_defaults():
    a, b = make("random"), make("random-fixed")
    assert type(a) is type(b) and (a.shrink, b.shrink) == (0.85, 1.0)
    assert make("random-fixed", shrink=0.5).shrink == 0.5  # options override defaults


def test_register_at_runtime_and_its_errors():
    @register("pso-tight", vmax=0.1, description="PSO with a tight clamp")
    class Tight(PSO):
        pass

    try:
        info = {i.name: i for i in describe()}["pso-tight"]
        assert info.origin == f"registered at runtime ({__name__})" and info.cls is Tight
        opt = make("pso-tight")
        assert opt.vmax == 0.1 and opt.name == "pso-tight"
        register("pso-tight", vmax=0.1)(Tight)  # the same class again is fine
        with pytest.raises(ValueError, match="already registered"):
            register("pso-tight")(PSO)
        with pytest.raises(ValueError, match="already registered"):
            register("pso")(Tight)
    finally:
        unregister("pso-tight")
    assert "pso-tight" not in available()
    with pytest.raises(ValueError, match="has no option 'bogus'"):
        register("x", bogus=1)(PSO)
    with pytest.raises(ValueError, match="without ':'"):
        register("a:b")
    with pytest.raises(TypeError, match="decorates Optimizer subclasses"):
        register("x")(dict)


# --- entry points ---------------------------------------------------------------------
def _fake_distribution(root: Path, entry_points: str, module: str) -> None:
    """A minimal installed distribution: a module plus ``*.dist-info`` with entry points."""
    (root / "demo_opt.py").write_text(textwrap.dedent(module))
    info = root / "demo_opt-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: demo-opt\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))


PLUGIN = """
    import numpy as np
    from handsearch.optimizers import Optimizer

    class Centroid(Optimizer):
        '''Evaluates the proposal samples, then their mean, then stops.'''

        def __init__(self, shrink: float = 1.0):
            self.shrink = shrink

        def _setup(self, problem, rng, budget):
            self.round = 0

        def _ask(self):
            self.round += 1
            if self.round == 1:
                return self.problem_.initial
            return self.shrink * self.problem_.initial.mean(axis=0, keepdims=True)

        def _tell(self, X, f):
            pass

        def _is_stopped(self):
            return self.round >= 2

    class NotAnOptimizer:
        pass
"""


def test_entry_point_discovery(clean_registry, tmp_path, monkeypatch):
    _fake_distribution(
        tmp_path,
        """
        [handsearch.optimizers]
        centroid = demo_opt:Centroid
        broken = demo_opt_missing:Nope
        wrong = demo_opt:NotAnOptimizer
        pso = demo_opt:Centroid
        """,
        PLUGIN,
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    refresh()
    with pytest.warns(RuntimeWarning) as caught:
        names = available()
    messages = [str(w.message) for w in caught]
    assert "centroid" in names and "broken" not in names and "wrong" not in names
    assert any("'broken'" in m and "'demo-opt'" in m and "failed to load" in m for m in messages)
    assert any("'wrong'" in m and "not an Optimizer subclass" in m for m in messages)
    assert any("'pso'" in m and "already registered (built-in)" in m for m in messages)
    info = {i.name: i for i in describe()}["centroid"]
    assert info.origin == "entry point (demo-opt)"
    assert info.description == "Evaluates the proposal samples, then their mean, then stops."
    assert make("pso").__class__ is PSO  # a plugin cannot shadow a built-in

    opt = make("centroid", shrink=0.0)
    assert isinstance(opt, Optimizer) and opt.name == "centroid"
    problem = SPHERE.problem(3, np.random.default_rng(0), m=8)
    result = minimize("centroid", problem, 100, rng=0, shrink=0.0)
    assert result.evaluations == 9 and result.f == 0.0

    assert main(["optimizers"]) == 0  # the CLI sees it too


def test_refresh_forgets_entry_points(clean_registry, tmp_path, monkeypatch):
    _fake_distribution(tmp_path, "[handsearch.optimizers]\ncentroid = demo_opt:Centroid\n", PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    refresh()
    assert "centroid" in available()
    monkeypatch.undo()
    refresh()
    assert "centroid" not in available()


# --- the CLI --------------------------------------------------------------------------
def test_cli_optimizers_lists_name_origin_and_description(capsys):
    assert main(["optimizers"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line for line in lines}
    assert set(available()) <= set(rows) and "nevergrad:<Name>" in rows
    assert "built-in" in rows["pso"] and "Inertia-weight PSO" in rows["pso"]
    assert main(["optimizers", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    by_name = {row["name"]: row for row in listed}
    assert {"name": "naive", "origin": "built-in"}.items() <= by_name["naive"].items()
    assert all(set(row) == {"name", "origin", "description"} for row in listed)
    assert main(["optimizers", "--bogus"]) == 2


@pytest.mark.skipif(os.environ.get("HANDSEARCH_SKIP_PIP") == "1", reason="HANDSEARCH_SKIP_PIP=1")
def test_example_plugin_installs_and_is_listed_by_the_cli(tmp_path):
    """`pip install examples/sa_plugin` alone makes `sa` visible: no change to this repository."""
    source, target = tmp_path / "sa_plugin", tmp_path / "site"
    shutil.copytree(REPO / "examples" / "sa_plugin", source)  # the build writes beside it
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation"]
    build = subprocess.run(
        [*pip, "--target", str(target), str(source)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    if build.returncode != 0:
        pytest.skip(f"pip could not build the example plugin: {build.stderr[-300:]}")
    env = {**os.environ, "PYTHONPATH": str(target)}
    code = "import sys; from handsearch.cli import main; sys.exit(main(['optimizers']))"
    listed = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60
    )
    assert listed.returncode == 0, listed.stderr
    [row] = [line for line in listed.stdout.splitlines() if line.startswith("sa ")]
    assert "entry point (handsearch-sa)" in row and "Simulated annealing" in row

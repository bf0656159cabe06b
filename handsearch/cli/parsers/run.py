"""Parsers of ``handsearch run`` and ``handsearch grid``."""

from __future__ import annotations

import argparse

from handsearch.cli.common import (
    MAX_FRAMES,
    MAX_SEED,
    add_backend,
    add_center,
    add_int,
    int_list,
    name_list,
)
from handsearch.names import REGRESSOR_NAMES, VARIANT_NAMES

__all__ = ["MAX_BATCH", "MAX_CHAINS", "MAX_SAMPLES", "RUN_FRAMES", "add_parsers"]

#: Frames run and grid estimate without --frames: all of the data, up to this many.
RUN_FRAMES = 100
#: N and M at most on their own (their product is bounded by the memory limit).
MAX_CHAINS = MAX_SAMPLES = 1_000_000
#: --silver-occlusion's choices (energy.silver.OCCLUSION_MODES, kept light to import).
SILVER_OCCLUSION = ("cap", "aware")
#: --select's choices (search.recombine.SELECTIONS, kept light to import).
SELECTIONS = ("golden", "recombine", "verifier", "verifier+golden")
#: --recombine-average's default (search.recombine.RECOMBINE_AVERAGE, kept light to import).
RECOMBINE_AVERAGE = 10
#: The selection of a --regressor/--optimizer run without --select.
DEFAULT_PAIR_SELECT = "recombine"
#: --rotations of a --regressor/--optimizer run with a hierarchical CNN, without
#: --rotations (the palm's crop turned three ways; README, *Test-time rotations*).
DEFAULT_PAIR_ROTATIONS = 3
#: --golden-arm's choices (energy.golden.ARM_MODES, kept light to import).
GOLDEN_ARM = ("count", "ignore")
#: --golden-tau, --golden-background and --golden-thickness's defaults, and the last
#: one's choices (search.hso.SELECTION_GOLDEN and THICKNESS_MODES, kept light to import).
GOLDEN_TAU_MM, GOLDEN_BACKGROUND_MM, GOLDEN_THICKNESS = 25.0, 15.0, "fit"
THICKNESS_MODES = ("fit", "default")
#: --silver-behind-cap's default (search.hso.SEARCH_SILVER, kept light to import).
SEARCH_BEHIND_CAP_MM = 5.0
#: --crop-scale's choices, the default first (localize.hand_size.CROP_SCALES, kept light).
CROP_SCALES = ("palm", "fixed")
#: --near's choices (energy.observation.NEAR_MODES, kept light to import).
NEAR_MODES = ("occluder", "background")
#: Frames per pipeline call at most.
MAX_BATCH = 1024

_HANDLERS = "handsearch.cli.run"
_SKIPS = (
    "Frames in which no hand can be found (no valid depth pixel, too few valid pixels "
    "inside the crop cube around the nearest surface, or a surface such as a wall that "
    "fills the whole crop) are skipped with a warning naming the frame: they get a NaN "
    "line in OUT/predictions_uvd.txt and are left out of the metrics (metrics.json: "
    "skipped_frames); if every frame is skipped the run fails."
)


def _cap_mm(text: str) -> float:
    """An argparse type: a number of mm >= 0 (``--silver-behind-cap``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected mm >= 0, got {text!r}") from None
    if not value >= 0:  # NaN fails too
        raise argparse.ArgumentTypeError(f"expected mm >= 0, got {text}")
    return value


def _mm_up_to_1000(text: str, *, positive: bool) -> float:
    """A finite number of mm at most 1000, ``> 0`` or ``>= 0``; argparse's error otherwise."""
    expected = f"expected mm in {'(0' if positive else '[0'}, 1000]"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{expected}, got {text!r}") from None
    if not (0 < value <= 1000 if positive else 0 <= value <= 1000):  # NaN and inf fail too
        raise argparse.ArgumentTypeError(f"{expected}, got {text!r}")
    return value


def _golden_mm(text: str) -> float:
    """An argparse type: mm in [0, 1000] (``--golden-background``)."""
    return _mm_up_to_1000(text, positive=False)


def _tau_mm(text: str) -> float:
    """An argparse type: mm in (0, 1000] (``--golden-tau``)."""
    return _mm_up_to_1000(text, positive=True)


def _spread(text: str) -> float:
    """An argparse type: a finite number > 0, at most 10 (``--spread``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not 0 < value <= 10:  # NaN and inf fail too
        raise argparse.ArgumentTypeError(f"expected a number in (0, 10], got {text}")
    return value


def _model_pair(text: str) -> tuple[str, str]:
    """An argparse type: ``REGRESSOR=FILE`` or ``REGRESSOR=NAME`` (``--model`` of grid)."""
    name, sep, value = text.partition("=")
    if not sep or not value:
        raise argparse.ArgumentTypeError(f"expected REGRESSOR=FILE, got {text!r}")
    if name not in REGRESSOR_NAMES:
        raise argparse.ArgumentTypeError(
            f"unknown regressor {name!r}; known regressors: {', '.join(REGRESSOR_NAMES)}"
        )
    return name, value


_model_pair.__name__ = "REGRESSOR=FILE"


def add_parsers(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    """Add ``run`` and ``grid``."""
    _add_run(jobs, fmt)
    _add_grid(jobs, fmt)


def _add_run(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    run = jobs.add_parser(
        "run", help="estimate hand poses by HSO and measure them", formatter_class=fmt,
        description="Estimate hand poses with Hierarchical Sampling Optimization: a named "
                    "variant of Table 5.1, or any regressor with any registered optimizer "
                    "(--optimizer none: the regressor's deterministic chained estimate). "
                    "Prints a summary and writes OUT/metrics.json, OUT/predictions_uvd.txt "
                    "and OUT/success.png; an OUT holding an earlier run is refused without "
                    "--force. The speed is the steady state, after the first batch (whose "
                    f"time, with Numba's compilation, is reported apart). {_SKIPS}",
    )  # fmt: skip
    run.add_argument(
        "--variant",
        choices=list(VARIANT_NAMES),
        default=None,
        help="a named variant (instead of --regressor/--optimizer)",
    )
    run.add_argument(
        "--regressor",
        choices=sorted(REGRESSOR_NAMES),
        default=None,
        help="regressor (default cnn when no variant is given)",
    )
    run.add_argument(
        "--optimizer", default=None, help="registered optimizer name, or none (default pso)"
    )
    run.add_argument(
        "--data",
        default="synthetic:third:test",
        help="data spec (synthetic:VIEW:test is a built-in test set: seed 7, 1,000 frames)",
    )
    add_int(run, "--frames", default=None, high=MAX_FRAMES,
            help=f"frames K to estimate (default: all of --data, up to {RUN_FRAMES})")  # fmt: skip
    add_int(run, "--N", default=100, high=MAX_CHAINS, help="chains")
    add_int(run, "--M", default=150, high=MAX_SAMPLES,
            help="samples per layer and chain (also the silver budget)")  # fmt: skip
    run.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="optimizer option, repeatable (e.g. swarm_size=30)",
    )
    run.add_argument(
        "--model",
        metavar="FILE",
        default=None,
        help="load the regressor from FILE instead of the shipped model",
    )
    run.add_argument(
        "--space",
        choices=["joints", "bones"],
        default="joints",
        help="search space of a layer: joint positions, or bone rotations with the "
        "kinematic-constraint energy of Chapter 4.6",
    )
    add_center(run)
    run.add_argument(
        "--no-silver",
        action="store_true",
        help="pass samples straight to golden selection (Chapter 5.5)",
    )
    run.add_argument(
        "--silver-occlusion", choices=list(SILVER_OCCLUSION), default="cap",
        help="silver depth term for a joint behind the observed surface: cap (the default, "
             "Table 5.1) charges up to --silver-behind-cap mm; aware charges nothing where "
             "the joint's pixel is inside the hand silhouette (it may be hidden there)",
    )  # fmt: skip
    run.add_argument("--silver-behind-cap", type=_cap_mm, default=SEARCH_BEHIND_CAP_MM,
                     metavar="MM", help="most mm the silver depth term charges a joint behind "
                                        "the observed surface")  # fmt: skip
    run.add_argument("--spread", type=_spread, default=None, metavar="S",
                     help="scale each draw's distance from its proposal's mean by S (a "
                          "Gaussian's standard deviation times S); default: the variant's "
                          "own, 1 for --regressor/--optimizer")  # fmt: skip
    add_int(run, "--rotations", default=None, low=1, high=9, metavar="K",
            help="hierarchical CNNs (cnn, cnn-ego, cnn-pg): average K estimates, the crop "
                 "turned in-plane over +-10 degrees for the palm and, for the CNN alone, the "
                 "finger patches too (a search's N chains would make those cost K times; "
                 "not in the thesis); default: 1 for a --variant and for other regressors, "
                 f"{DEFAULT_PAIR_ROTATIONS} for --regressor cnn|cnn-ego|cnn-pg")  # fmt: skip
    run.add_argument(
        "--crop-scale", choices=list(CROP_SCALES), default=CROP_SCALES[0],
        help="the crop cube's size: palm (the default) grows or shrinks it for a hand whose "
             "palm, as the regressor first sees it, is outside the trained sizes; fixed "
             "keeps 250 mm for every hand",
    )  # fmt: skip
    run.add_argument(
        "--select", choices=list(SELECTIONS), default=None,
        help="how the answer is chosen among the N chains: golden (the chain of lowest golden "
             "energy, the thesis), recombine (finger by finger from the chains, scored by "
             "the golden energy of the whole pose; see --recombine-average), verifier (the "
             "chain the learned verifier ranks first; --verifier) or verifier+golden (the "
             "lowest sum of both rankings); default: the "
             f"variant's own, {DEFAULT_PAIR_SELECT} for --regressor/--optimizer",
    )  # fmt: skip
    run.add_argument("--verifier", default=None, metavar="FILE",
                     help="with --select verifier or verifier+golden: the verifier model "
                          "(default: the shipped one; handsearch train verifier)")  # fmt: skip
    add_int(run, "--recombine-average", default=RECOMBINE_AVERAGE, low=1, high=MAX_CHAINS,
            metavar="K",
            help="recombine: start from the mean of the K chains of lowest golden energy and "
                 "set each finger to the mean of its K best candidates; 1: the greedy form "
                 "(from the golden pick, each finger from the single best chain)")  # fmt: skip
    run.add_argument(
        "--golden-arm", choices=list(GOLDEN_ARM), default="count",
        help="golden energy and the forearm: count (the default, the thesis' energy) charges "
             "observed depth the hand does not explain everywhere; ignore does not charge it "
             "beyond the hypothesis' wrist, on the forearm's side",
    )  # fmt: skip
    run.add_argument("--golden-tau", type=_tau_mm, default=GOLDEN_TAU_MM, metavar="MM",
                     help="golden energy: depth differences truncated at MM, also the cost "
                          "a pixel of observed hand the hypothesis leaves unexplained "
                          "(wave 1: 50)")  # fmt: skip
    run.add_argument("--golden-background", type=_golden_mm, default=GOLDEN_BACKGROUND_MM,
                     metavar="MM",
                     help="golden energy: the cost of a pixel of hypothesis hand on observed "
                          "background (wave 1: 50)")  # fmt: skip
    run.add_argument(
        "--golden-thickness", choices=list(THICKNESS_MODES), default=GOLDEN_THICKNESS,
        help="the sphere model's thickness in the golden energy: fit picks, per frame, the "
             "scale of the default hand's under which the best chains explain the depth best; "
             "default keeps the default hand's (wave 1)",
    )  # fmt: skip
    run.add_argument(
        "--near", choices=list(NEAR_MODES), default="occluder",
        help="both energies and depth measured nearer than the crop cube (an egocentric "
             "view's forearm): occluder (the default) may hide the hand, so a joint or a "
             "rendered hand behind it is neither confirmed nor contradicted; background "
             "scores it as empty space",
    )  # fmt: skip
    add_int(run, "--batch", default=4, high=MAX_BATCH,
            help="frames per pipeline call (a backend's task; each batch is seeded from its "
                 "first frame's index)")  # fmt: skip
    add_int(run, "--jobs", default=1, high=256,
            help="worker processes (local), or CPUs of a local Ray; the batches are split "
                 "between them")  # fmt: skip
    add_backend(run, "batches of frames")
    add_int(run, "--seed", default=0, low=0, high=MAX_SEED, help="random seed")
    run.add_argument("--out", default="runs/run", metavar="DIR", help="output directory")
    run.add_argument("--force", action="store_true",
                     help="replace an earlier run in --out")  # fmt: skip
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(handler=f"{_HANDLERS}:run_command")


def _add_grid(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    grid = jobs.add_parser(
        "grid", help="run the Chapter 5 grid of variants, resumably", formatter_class=fmt,
        description="Run every variant of Table 5.1 (and the extensions) on the same frames, "
                    "plus a sweep over M and N for naive HSO with each regressor (Figs. "
                    "5.9/5.10). Finished cells are kept in OUT/cells and skipped when the "
                    "grid is run again with the same data, frames and seed: a grid into "
                    "an earlier grid's OUT resumes it. Writes OUT/grid.csv, OUT/report.md "
                    "and the figures.",
    )  # fmt: skip
    grid.add_argument("--variants", type=name_list(VARIANT_NAMES, "variant"), default="all",
                      metavar="V1,V2,...",
                      help="comma-separated variants to run, or all")  # fmt: skip
    grid.add_argument("--data", default="synthetic:third:test",
                      help="data spec (synthetic:VIEW:test: a built-in test set)")  # fmt: skip
    add_int(grid, "--frames", default=None, high=MAX_FRAMES,
            help=f"frames K per cell (default: all of --data, up to {RUN_FRAMES})")  # fmt: skip
    add_int(grid, "--N", default=100, high=MAX_CHAINS, help="chains of the table's cells")
    add_int(grid, "--M", default=150, high=MAX_SAMPLES,
            help="samples per layer and chain of the table's cells")  # fmt: skip
    add_center(grid)
    grid.add_argument("--model", type=_model_pair, action="append", default=None,
                      metavar="REGRESSOR=FILE",
                      help="load REGRESSOR from FILE (or from the shipped model of another "
                           "registered name, e.g. cnn=cnn-ego) in every variant that uses "
                           "it; repeatable")  # fmt: skip
    grid.add_argument("--no-sweep", action="store_true", help="skip the M x N sweep")
    grid.add_argument("--sweep-M", type=int_list(MAX_SAMPLES), default=[1, 30, 150],
                      metavar="M1,M2,...", help="M values of the sweep")  # fmt: skip
    grid.add_argument("--sweep-N", type=int_list(MAX_CHAINS), default=[1, 3, 10, 30, 100],
                      metavar="N1,N2,...", help="N values of the sweep")  # fmt: skip
    add_int(grid, "--jobs", default=1, high=256,
            help="worker processes (local), or CPUs of a local Ray; batches of 4 frames "
                 "are split between them")  # fmt: skip
    add_backend(grid, "cells' batches of frames")
    add_int(grid, "--seed", default=0, low=0, high=MAX_SEED, help="random seed")
    grid.add_argument("--out", default="runs/grid", metavar="DIR", help="output directory")
    grid.add_argument("--quiet", action="store_true", help="no progress bars")
    grid.set_defaults(handler=f"{_HANDLERS}:grid_command")

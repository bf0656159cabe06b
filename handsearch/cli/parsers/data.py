"""Parsers of ``handsearch data synth|info|convert|fit-poses`` and ``handsearch show``."""

from __future__ import annotations

import argparse

from handsearch.camera import CAMERA_PRESETS
from handsearch.cli.common import (
    MAX_FRAMES,
    MAX_SEED,
    CliParser,
    add_backend,
    add_int,
    fraction,
    mm_range,
)
from handsearch.names import SENSOR_PRESETS, SPEC_HELP, VIEWS

__all__ = ["MAX_ALTERNATIVES", "MAX_SHARD_SIZE", "add_parsers"]

#: Frames per shard at most: a shard is held in memory while it is written
#: (2000 NYU-size frames of depth and part labels are about 3 GB).
MAX_SHARD_SIZE = 2000
#: Alternative labels per occluded finger at most (each costs up to 20 renderings).
MAX_ALTERNATIVES = 100
#: Energy evaluations per pose-bank refinement at most.
MAX_BUDGET = 1_000_000

_HANDLERS = "handsearch.cli.data"


def add_parsers(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    """Add ``data`` (with synth, info, convert, fit-poses) and ``show``."""
    data = jobs.add_parser(
        "data",
        help="make and inspect data sets",
        formatter_class=fmt,
        description="Make and inspect data sets.",
    )
    data_jobs = data.add_subparsers(
        dest="data_command", metavar="SUBCOMMAND", parser_class=CliParser
    )
    data_jobs.required = True
    _add_synth(data_jobs, fmt)
    _add_info(data_jobs, fmt)
    _add_convert(data_jobs, fmt)
    _add_fit_poses(data_jobs, fmt)
    _add_show(jobs, fmt)


def _add_synth(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    synth = jobs.add_parser(
        "synth",
        help="render a synthetic data set to shards",
        formatter_class=fmt,
        description="Render a synthetic data set (articulation, hand shape, viewpoint and "
        "distance sampled per frame; sensor noise and holes) to shards in DIR. "
        "Resumable: finished shards are kept.",
    )
    add_int(synth, "--frames", default=1000, high=MAX_FRAMES, help="number of frames")
    synth.add_argument(
        "--view",
        choices=VIEWS,
        default="third",
        help="third: palm to camera; ego: from behind and above; full: any",
    )
    add_int(synth, "--seed", default=0, low=0, high=MAX_SEED, help="random seed")
    synth.add_argument(
        "--camera",
        choices=sorted(CAMERA_PRESETS),
        default="icvl",
        help="sensor intrinsics and image size",
    )
    synth.add_argument("--forearm", action="store_true", help="render a short forearm too")
    synth.add_argument(
        "--poses",
        metavar="BANK.npz",
        default=None,
        help="draw real articulations from a pose bank ('bundled': the ICVL+NYU test bank) "
        "instead of the sampler",
    )
    synth.add_argument(
        "--poses-fraction",
        type=fraction,
        default=1.0,
        metavar="F",
        help="with --poses: the fraction of frames that take a bank articulation (the rest "
        "the sampler's), 0 to 1",
    )
    add_int(
        synth,
        "--alternatives",
        default=0,
        low=0,
        high=MAX_ALTERNATIVES,
        metavar="K",
        help="for each occluded finger, up to K alternative labels: re-sampled finger poses "
        "whose rendering is unchanged (stored as alt_joints; at most 20K tries per finger; "
        "0 = none)",
    )
    synth.add_argument(
        "--arm-length", type=mm_range, default=None, metavar="MIN,MAX",
        help="draw a forearm per frame with a visible length in MIN..MAX mm (e.g. 0,300), "
        "flexion ±70°, deviation -20..+35°; default: no forearm",
    )  # fmt: skip
    synth.add_argument(
        "--arm-max-hidden", type=fraction, default=None, metavar="F",
        help="the largest fraction of the hand's pixels the forearm may hide; an arm that "
        "hides more is turned (default 0.5; 1: no limit); needs a forearm",
    )  # fmt: skip
    synth.add_argument(
        "--sensor", choices=(*SENSOR_PRESETS, "random"), default=None,
        help="sensor model preset (random: one of structured-light, time-of-flight, "
        "coded-light per frame); default: legacy",
    )  # fmt: skip
    synth.add_argument(
        "--background", type=fraction, default=None, metavar="P",
        help="a background plane 50-400 mm behind the hand in a fraction P of the frames; "
        "default: 0 (none)",
    )  # fmt: skip
    synth.add_argument(
        "--shape", choices=("per-bone", "legacy"), default=None,
        help="hand shapes: per-bone (palm length, width, fingers, thickness drawn separately) "
        "or legacy (one global scale); default: legacy",
    )  # fmt: skip
    synth.add_argument(
        "--realistic", action="store_true",
        help="all of the above on (SyntheticConfig.realistic): --arm-length 0,300 --shape "
        "per-bone --sensor random --background 0.3; the other options override",
    )  # fmt: skip
    add_int(synth, "--shard-size", default=250, high=MAX_SHARD_SIZE, help="frames per shard")
    add_int(synth, "--jobs", default=1, high=256,
            help="worker processes (local) or CPUs of a local Ray, a shard per task")  # fmt: skip
    add_backend(synth, "shards")
    synth.add_argument("--out", required=True, metavar="DIR", help="output directory")
    synth.add_argument("--quiet", action="store_true", help="no progress bar")
    synth.set_defaults(handler=f"{_HANDLERS}:synth_command")


def _add_info(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    info = jobs.add_parser(
        "info",
        help="summarise a data set",
        formatter_class=fmt,
        description="Frames, image size, camera, view and the occluded finger-joint rate "
        "(the figure of the thesis' Table 3.3) of a shard directory.",
    )
    info.add_argument("dir", metavar="SPEC", help=f"shard directory or data spec: {SPEC_HELP}")
    add_int(
        info,
        "--sample",
        default=None,
        high=MAX_FRAMES,
        help="image statistics over N evenly spaced frames (default: all of a shard "
        "directory, 200 of another source)",
    )
    info.add_argument("--json", action="store_true", help="print JSON instead of a table")
    info.set_defaults(handler=f"{_HANDLERS}:info_command")


def _add_convert(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    convert = jobs.add_parser(
        "convert",
        help="convert any data source to shards",
        formatter_class=fmt,
        description="Write the frames of a data spec as shards in DIR: depth, our 21 joints "
        "(joints a data set does not label completed by a fit of the hand model), part "
        "labels and visibility estimated from the skeleton. Resumable: finished shards "
        "are kept; every file is written atomically.",
    )
    convert.add_argument("spec", metavar="SPEC", help=SPEC_HELP)
    convert.add_argument("--out", required=True, metavar="DIR", help="output directory")
    add_int(convert, "--limit", default=None, high=MAX_FRAMES,
            help="convert the first N frames only")  # fmt: skip
    add_int(convert, "--skip", default=0, low=0, high=MAX_FRAMES,
            help="leave out the source's first N frames (a second set that holds frames "
                 "the first did not: --skip 72000 --limit 72000)")  # fmt: skip
    add_int(convert, "--shard-size", default=250, high=MAX_SHARD_SIZE, help="frames per shard")
    add_int(convert, "--jobs", default=1, high=256,
            help="worker processes, a shard per task (each opens SPEC itself)")  # fmt: skip
    convert.add_argument("--quiet", action="store_true", help="no progress bar")
    convert.set_defaults(handler=f"{_HANDLERS}:convert_command")


def _add_fit_poses(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    fit = jobs.add_parser(
        "fit-poses",
        help="fit the hand model to real labels and write a pose bank",
        formatter_class=fmt,
        description="Fit the 26-DoF hand model (with the data set's calibrated skeleton and "
        "a uniform scale) to joint labels by bounded least squares, and write the finger "
        "articulations as a pose bank for 'data synth --poses'. Prints the mean fitting "
        "residual per data set.",
    )
    fit.add_argument(
        "--labels",
        action="append",
        required=True,
        metavar="SPEC",
        help="labels to fit (repeatable), e.g. icvl:FILE, nyu:FILE, msra:DIR, bighand:DIR",
    )
    fit.add_argument("--out", required=True, metavar="BANK.npz", help="pose bank to write")
    add_int(fit, "--every", default=1, high=MAX_FRAMES, help="fit every N-th frame")
    add_int(fit, "--max-frames", default=None, high=MAX_FRAMES,
            help="subsample each source evenly to at most N frames")  # fmt: skip
    fit.add_argument(
        "--optimizer",
        default=None,
        metavar="NAME",
        help="also refine each fit with a registered optimizer (see 'handsearch optimizers'); "
        "default: least squares alone",
    )
    add_int(fit, "--budget", default=300, high=MAX_BUDGET, help="energy evaluations per refinement")
    add_int(fit, "--seed", default=0, low=0, high=MAX_SEED, help="seed of the refinement")
    fit.add_argument("--json", action="store_true", help="print the report as JSON")
    fit.add_argument("--quiet", action="store_true", help="no progress bar")
    fit.set_defaults(handler=f"{_HANDLERS}:fit_poses_command")


def _add_show(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    show = jobs.add_parser(
        "show",
        help="draw a frame with its skeleton",
        formatter_class=fmt,
        description="Draw the depth image of one frame with its skeleton: bones coloured by "
        "finger, visible joints as yellow dots, occluded joints as cyan crosses.",
    )
    show.add_argument("dir", metavar="SPEC", help=f"shard directory or data spec: {SPEC_HELP}")
    show.add_argument("--index", type=int, default=0, help="frame index (negative from the end)")
    show.add_argument("--out", required=True, metavar="FILE.png", help="PNG to write")
    show.add_argument("--full", action="store_true", help="whole image, not zoomed to the hand")
    show.set_defaults(handler=f"{_HANDLERS}:show_command")

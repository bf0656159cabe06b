"""The ``handsearch`` command: subcommands grouped by job.

Usage errors exit with code 2, failures with code 1, each with one line on stderr;
``--debug`` shows the traceback instead. Each job lives in a ``_cmd_*`` function
that gets the parsed arguments; later jobs (run, eval, grid, train, optimizers)
add their parser in :func:`build_parser`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import numpy as np

from handsearch import __version__

__all__ = ["build_parser", "main"]


class UsageError(Exception):
    """A command line that cannot be carried out as written (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line and exit with code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message} (see --help)")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


# --- data ---------------------------------------------------------------------------
def _cmd_data_synth(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from handsearch.camera import Camera
    from handsearch.data.synthetic import SyntheticConfig, synthesize

    config = SyntheticConfig(
        view=args.view, camera=Camera.preset(args.camera), forearm=args.forearm
    )
    with tqdm(
        total=args.frames,
        desc=f"synth {args.view}",
        unit="frame",
        disable=args.quiet,
        file=sys.stderr,
    ) as bar:
        dataset = synthesize(
            args.out,
            args.frames,
            config,
            args.seed,
            shard_size=args.shard_size,
            progress=bar.update,
        )
    print(
        f"wrote {len(dataset)} {args.view}-view frames ({args.camera} camera, seed {args.seed}) "
        f"to {args.out}"
    )
    return 0


def dataset_summary(directory: str) -> dict:
    """Frames, image size, camera, view and the occluded finger-joint rate of a shard directory."""
    from handsearch.data.shards import ShardDataset
    from handsearch.hand.skeleton import LAYERS

    dataset = ShardDataset(directory)
    finger_joints = np.array([j for layer in LAYERS[1:] for j in layer])
    occluded = visible_px = 0
    depths = []
    for frame in dataset:
        occluded += int((~frame.visible[finger_joints]).sum())
        fg = frame.depth > 0
        visible_px += int(fg.sum())
        depths.append(float(frame.depth[fg].mean()) if fg.any() else 0.0)
    n = len(dataset)
    cam = dataset.camera
    return {
        "directory": str(directory),
        "frames": n,
        "image": [cam.width, cam.height],
        "camera": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy},
        "view": dataset.info.get("view"),
        "seed": dataset.info.get("seed"),
        "occluded_finger_joint_rate": occluded / (n * len(finger_joints)) if n else 0.0,
        "mean_hand_pixels": visible_px / n if n else 0.0,
        "mean_hand_depth_mm": float(np.mean(depths)) if n else 0.0,
    }


def _cmd_data_info(args: argparse.Namespace) -> int:
    summary = dataset_summary(args.dir)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    cam = summary["camera"]
    rows = [
        ("directory", summary["directory"]),
        ("frames", summary["frames"]),
        ("image", "{}x{}".format(*summary["image"])),
        ("camera", f"fx {cam['fx']:.2f} fy {cam['fy']:.2f} cx {cam['cx']:.2f} cy {cam['cy']:.2f}"),
        ("view", summary["view"] or "-"),
        (
            "occluded finger-joint rate",
            f"{summary['occluded_finger_joint_rate']:.3f}  (PIP, DIP and TIP joints, Table 3.3)",
        ),
        ("mean hand pixels", f"{summary['mean_hand_pixels']:.0f}"),
        ("mean hand depth", f"{summary['mean_hand_depth_mm']:.0f} mm"),
    ]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:<{width}}  {value}")
    return 0


# --- show ---------------------------------------------------------------------------
def _cmd_show(args: argparse.Namespace) -> int:
    from handsearch.data.shards import ShardDataset
    from handsearch.report.frames import plot_frame, save_figure

    dataset = ShardDataset(args.dir)
    if not -len(dataset) <= args.index < len(dataset):
        raise UsageError(
            f"handsearch show: --index {args.index} is out of range: {args.dir} has "
            f"{len(dataset)} frames"
        )
    frame = dataset[args.index]
    occluded = int((~frame.visible).sum()) if frame.visible is not None else 0
    title = f"{args.dir} #{args.index % len(dataset)}  ({occluded} occluded joints)"
    save_figure(plot_frame(frame, title=title, full=args.full), args.out)
    print(f"wrote {args.out}")
    return 0


# --- train --------------------------------------------------------------------------
def _cmd_train(args: argparse.Namespace) -> int:
    from handsearch.regressors.train_job import run_training

    if args.data is None and args.frames < 10:
        raise UsageError("handsearch train: --frames must be >= 10 for synthetic training data")
    command = "handsearch " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["train"] else ""
    card = run_training(
        args.regressor,
        args.out,
        data=args.data,
        frames=args.frames,
        epochs=args.epochs,
        seed=args.seed,
        command=command,
        quiet=args.quiet,
    )
    layers = ", ".join(f"{x:.1f}" for x in card["validation_mm_per_layer"])
    print(
        f"wrote {args.out} ({card['size_bytes'] / 1e6:.1f} MB); validation error per layer "
        f"{layers} mm (mean {card['validation_mm_mean']:.1f}); card {args.out}.card.json"
    )
    return 0


# --- optimizers ---------------------------------------------------------------------
def _cmd_optimizers(args: argparse.Namespace) -> int:
    from handsearch.optimizers import describe

    infos = describe()
    if args.json:
        rows = [{"name": i.name, "origin": i.origin, "description": i.description} for i in infos]
        print(json.dumps(rows, indent=2))
        return 0
    name_w = max(len(i.name) for i in infos)
    origin_w = max(len(i.origin) for i in infos)
    for info in infos:
        print(f"{info.name:<{name_w}}  {info.origin:<{origin_w}}  {info.description}")
    return 0


# --- parser -------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The full argument parser of the ``handsearch`` command."""
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = _Parser(
        prog="handsearch",
        description="3D hand pose estimation from depth images, framed as search.",
        formatter_class=fmt,
    )
    parser.add_argument("--version", action="version", version=f"handsearch {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    jobs = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    jobs.required = True

    data = jobs.add_parser(
        "data",
        help="make and inspect data sets",
        formatter_class=fmt,
        description="Make and inspect data sets.",
    )
    data_jobs = data.add_subparsers(dest="data_command", metavar="SUBCOMMAND", parser_class=_Parser)
    data_jobs.required = True

    from handsearch.camera import CAMERA_PRESETS
    from handsearch.data.synthetic import VIEWS

    synth = data_jobs.add_parser(
        "synth",
        help="render a synthetic data set to shards",
        formatter_class=fmt,
        description="Render a synthetic data set (articulation, hand shape, viewpoint and "
        "distance sampled per frame; sensor noise and holes) to shards in DIR. "
        "Resumable: finished shards are kept.",
    )
    synth.add_argument("--frames", type=_positive_int, default=1000, help="number of frames")
    synth.add_argument(
        "--view",
        choices=VIEWS,
        default="third",
        help="third: palm to camera; ego: from behind and above; full: any",
    )
    synth.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed")
    synth.add_argument(
        "--camera",
        choices=sorted(CAMERA_PRESETS),
        default="icvl",
        help="sensor intrinsics and image size",
    )
    synth.add_argument("--forearm", action="store_true", help="render a short forearm too")
    synth.add_argument("--shard-size", type=_positive_int, default=250, help="frames per shard")
    synth.add_argument("--out", required=True, metavar="DIR", help="output directory")
    synth.add_argument("--quiet", action="store_true", help="no progress bar")
    synth.set_defaults(func=_cmd_data_synth)

    info = data_jobs.add_parser(
        "info",
        help="summarise a data set",
        formatter_class=fmt,
        description="Frames, image size, camera, view and the occluded finger-joint rate "
        "(the figure of the thesis' Table 3.3) of a shard directory.",
    )
    info.add_argument("dir", metavar="DIR", help="shard directory")
    info.add_argument("--json", action="store_true", help="print JSON instead of a table")
    info.set_defaults(func=_cmd_data_info)

    show = jobs.add_parser(
        "show",
        help="draw a frame with its skeleton",
        formatter_class=fmt,
        description="Draw the depth image of one frame with its skeleton: bones coloured by "
        "finger, visible joints as yellow dots, occluded joints as cyan crosses.",
    )
    show.add_argument("dir", metavar="DIR", help="shard directory")
    show.add_argument("--index", type=int, default=0, help="frame index (negative from the end)")
    show.add_argument("--out", required=True, metavar="FILE.png", help="PNG to write")
    show.add_argument("--full", action="store_true", help="whole image, not zoomed to the hand")
    show.set_defaults(func=_cmd_show)

    optimizers = jobs.add_parser(
        "optimizers",
        help="list the registered optimizers",
        formatter_class=fmt,
        description="Every registered optimizer with a one-line description and where it "
        "comes from: built-in, an installed distribution's entry point (group "
        "handsearch.optimizers) or registered at runtime.",
    )
    optimizers.add_argument("--json", action="store_true", help="print JSON instead of a table")
    optimizers.set_defaults(func=_cmd_optimizers)

    from handsearch.regressors.zoo import REGRESSORS

    train = jobs.add_parser(
        "train", help="train a regressor", formatter_class=fmt,
        description="Train a regressor on labelled frames (a shard directory, or synthetic "
                    "third-person frames generated on the fly) and write the model file with "
                    "FILE.val.png (validation error per epoch) and FILE.card.json (model card). "
                    "CNNs are checkpointed atomically after every improvement and stop early.",
    )  # fmt: skip
    train.add_argument("regressor", choices=sorted(REGRESSORS), help="which regressor")
    train.add_argument(
        "--data",
        metavar="DIR",
        default=None,
        help="shard directory (default: synthetic third-person frames)",
    )
    train.add_argument(
        "--frames",
        type=_nonnegative_int,
        default=10000,
        help="frames to use (synthetic: to generate; 0 = all of --data)",
    )
    train.add_argument("--epochs", type=_positive_int, default=30, help="CNN epochs at most")
    train.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed")
    train.add_argument("--out", required=True, metavar="FILE", help="model file to write")
    train.add_argument("--quiet", action="store_true", help="no progress bars")
    train.set_defaults(func=_cmd_train)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (2 usage error, 1 failure)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except UsageError as exc:
        if debug:
            raise
        print(exc, file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("handsearch: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError, IndexError, KeyError) as exc:
        if debug:
            raise
        print(f"handsearch: error: {_one_line(exc)}", file=sys.stderr)
        return 1


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return " ".join(text.split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

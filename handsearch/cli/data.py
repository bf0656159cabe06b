"""``handsearch data synth|info|convert|fit-poses`` and ``handsearch show``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from handsearch.camera import Camera
from handsearch.cli.checks import check_optimizer, data_spec
from handsearch.cli.common import UsageError, check_out_dir, check_out_file
from handsearch.data.bank_fitting import fit_bank, optimizer_refiner
from handsearch.data.convert import convert
from handsearch.data.sources import open_source
from handsearch.data.synthetic import (
    ArmModel,
    BackgroundModel,
    ShapeModel,
    SyntheticConfig,
    synthesize,
)
from handsearch.hand.skeleton import LAYERS
from handsearch.report.frames import plot_frame, save_figure
from handsearch.scale import make_backend

__all__ = [
    "convert_command",
    "dataset_summary",
    "fit_poses_command",
    "info_command",
    "show_command",
    "synth_command",
]


def _synth_config(args: argparse.Namespace) -> SyntheticConfig:
    """The generator settings of ``data synth``: today's defaults, ``--realistic``, overrides."""
    realism: dict[str, object] = {}
    hidden = {} if args.arm_max_hidden is None else {"max_hidden": args.arm_max_hidden}
    if args.arm_length is not None:
        realism["arm"] = ArmModel(length_mm=args.arm_length, **hidden)
    elif hidden and args.realistic:
        realism["arm"] = ArmModel(**hidden)
    elif hidden:
        raise UsageError(
            "handsearch data synth: --arm-max-hidden limits the forearm; give --arm-length "
            "or --realistic too"
        )
    if args.sensor is not None:
        realism["sensor"] = args.sensor
    if args.background is not None:
        realism["background"] = (
            BackgroundModel(probability=args.background) if args.background > 0 else None
        )
    if args.shape is not None:
        realism["shape"] = ShapeModel() if args.shape == "per-bone" else None
    arm = realism.get("arm", ArmModel() if args.realistic else None)
    if args.forearm and arm is not None:
        raise UsageError(
            "handsearch data synth: --forearm (the legacy 3-sphere forearm) cannot be combined "
            "with --arm-length or --realistic (the drawn forearm)"
        )
    background = realism.get("background", args.realistic or None)
    if args.alternatives and (arm is not None or background):
        raise UsageError(
            "handsearch data synth: --alternatives needs the plain scene: no --arm-length, "
            "--background or --realistic (the alternative-label check renders the hand alone)"
        )
    settings = dict(
        view=args.view,
        camera=Camera.preset(args.camera),
        forearm=args.forearm,
        poses=args.poses,
        poses_fraction=args.poses_fraction,
        alternatives=args.alternatives,
    )
    if args.realistic:
        return SyntheticConfig.realistic(**settings, **realism)
    return SyntheticConfig(**settings, **realism)


def synth_command(args: argparse.Namespace) -> int:
    """Render a synthetic data set to shards (resumable)."""
    check_out_dir("data synth", args.out)
    config = _synth_config(args)
    with make_backend(args.backend, jobs=args.jobs, address=args.address) as backend:
        # in this process, frame by frame (a finer bar); elsewhere, a shard per task
        serial = backend.name == "local" and backend.workers == 1
        where = "" if serial else f" ({backend.describe()})"
        with tqdm(
            total=args.frames,
            desc=f"synth {args.view}{where}",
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
                backend=None if serial else backend,
            )
    poses = f", real articulations from {args.poses}" if args.poses else ""
    if args.alternatives:
        poses += f", up to {args.alternatives} alternative labels per occluded finger"
    if config.arm is not None:
        low, high = config.arm.length_mm
        poses += f", forearm {low:g}-{high:g} mm"
        if config.arm.max_hidden < 1:
            poses += f" hiding at most {config.arm.max_hidden:.0%} of the hand"
    if config.shape is not None:
        poses += ", per-bone hand shapes"
    if args.sensor is not None or args.realistic:
        poses += f", sensor {args.sensor or 'random'}"
    if config.background is not None:
        poses += f", background in {config.background.probability:.0%} of frames"
    print(
        f"wrote {len(dataset)} {args.view}-view frames ({args.camera} camera, seed {args.seed}"
        f"{poses}) to {args.out}"
    )
    return 0


def convert_command(args: argparse.Namespace) -> int:
    """Write the frames of any data spec as shards (resumable)."""
    spec = data_spec("data convert", args.spec, "SPEC")
    check_out_dir("data convert", args.out)
    source = open_source(spec)
    if spec.kind == "synthetic" and spec.split == "train" and args.limit is None:
        raise UsageError(f"handsearch data convert: {spec} has {len(source):,} frames; "
                         "say how many with --limit N")  # fmt: skip
    if args.skip >= len(source):
        raise UsageError(f"handsearch data convert: --skip {args.skip}: {spec} has only "
                         f"{len(source):,} frames")  # fmt: skip
    available = len(source) - args.skip
    total = available if args.limit is None else min(args.limit, available)
    with make_backend("local", jobs=args.jobs) as backend:
        parallel = backend.workers > 1
        where = f" ({backend.describe()})" if parallel else ""
        with tqdm(
            total=total, desc=f"convert{where}", unit="frame", disable=args.quiet,
            file=sys.stderr,
        ) as bar:  # fmt: skip
            dataset = convert(
                args.spec,
                args.out,
                shard_size=args.shard_size,
                limit=args.limit,
                skip=args.skip,
                progress=bar.update,
                source=source,
                backend=backend if parallel else None,
            )
    first = f" (from frame {args.skip:,})" if args.skip else ""
    print(f"wrote {len(dataset)} frames of {args.spec}{first} as shards to {args.out}")
    return 0


def fit_poses_command(args: argparse.Namespace) -> int:
    """Fit the hand model to real labels and write a pose bank."""
    check_out_file("data fit-poses", args.out)
    refine = None
    if args.optimizer:
        check_optimizer("data fit-poses", args.optimizer)
        refine = optimizer_refiner(args.optimizer, budget=args.budget, seed=args.seed)
    with tqdm(desc="fit poses", unit="frame", disable=args.quiet, file=sys.stderr) as bar:

        def total(n: int) -> None:
            bar.total = n
            bar.refresh()

        bank, report = fit_bank(
            args.labels,
            max_frames=args.max_frames,
            every=args.every,
            progress=bar.update,
            on_total=total,
            refine=refine,
        )
    bank.save(args.out)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{'source':<10} {'fitted':>13}  {'residual mm: mean':>17} {'median':>6} "
              f"{'p95':>6}  {'scale':>5}  {'seconds':>7}")  # fmt: skip
        for name, r in report.items():
            fitted = f"{r['fitted']}/{r['frames']}"
            print(
                f"{name:<10} {fitted:>13}  {r['mean_residual_mm']:17.2f} "
                f"{r['median_residual_mm']:6.2f} {r['p95_residual_mm']:6.2f}  "
                f"{r['mean_scale']:5.2f}  {r['seconds']:7.1f}"
            )
    size = Path(args.out).stat().st_size / 1000
    print(f"wrote {len(bank)} articulations to {args.out} ({size:.0f} kB)")
    return 0


def dataset_summary(directory: str, sample: int | None = None) -> dict:
    """Frames, image size, camera, view and the occluded finger-joint rate of a data source.

    ``directory`` is a shard directory or any ``--data`` spec. The image statistics
    use ``sample`` evenly spaced frames: by default all of a shard directory and 200
    of any other source (real frames are read and completed, synthetic ones rendered).
    """
    spec = data_spec("data info", directory, "SPEC")
    dataset = open_source(spec)
    n_all = len(dataset)
    if sample is None:
        sample = n_all if spec.kind == "shards" else 200
    picked = range(n_all)
    if sample < n_all:
        picked = np.unique(np.linspace(0, n_all - 1, sample).round().astype(int)).tolist()
    finger_joints = np.array([j for layer in LAYERS[1:] for j in layer])
    occluded = visible_px = 0
    depths = []
    alt_frames: list[int] = []  # alternatives of the sampled frames that have the field
    for index in picked:
        frame = dataset[index]
        if frame.alt_joints is not None:
            alt_frames.append(len(frame.alt_joints))
        occluded += int((~frame.visible[finger_joints]).sum())
        fg = frame.depth > 0
        visible_px += int(fg.sum())
        depths.append(float(frame.depth[fg].mean()) if fg.any() else 0.0)
    n = len(picked)
    cam = dataset.camera
    info = dict(getattr(dataset, "info", {}) or {})
    return {
        "directory": str(directory),
        "source": spec.kind if spec.kind != "shards" else info.get("dataset", "shards"),
        "frames": n_all,
        "sampled_frames": n,
        "image": [cam.width, cam.height],
        "camera": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy},
        "view": info.get("view"),
        "seed": info.get("seed"),
        "occluded_finger_joint_rate": occluded / (n * len(finger_joints)) if n else 0.0,
        "mean_hand_pixels": visible_px / n if n else 0.0,
        "mean_hand_depth_mm": float(np.mean(depths)) if n else 0.0,
        # None where no sampled frame carries alternative labels (data synth --alternatives)
        "frames_with_alternatives": sum(a > 0 for a in alt_frames) if alt_frames else None,
        "alternatives": sum(alt_frames) if alt_frames else None,
    }


def info_command(args: argparse.Namespace) -> int:
    """Print the summary of a data set (a table, or JSON)."""
    summary = dataset_summary(args.dir, args.sample)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    cam = summary["camera"]
    rows = [
        ("directory", summary["directory"]),
        ("source", summary["source"]),
        ("frames", summary["frames"]),
        *(
            [("frames sampled", f"{summary['sampled_frames']} (evenly spaced; --sample N)")]
            if summary["sampled_frames"] < summary["frames"]
            else []
        ),
        ("image", "{}x{}".format(*summary["image"])),
        ("camera", f"fx {cam['fx']:.2f} fy {cam['fy']:.2f} cx {cam['cx']:.2f} cy {cam['cy']:.2f}"),
        ("view", summary["view"] or "-"),
        (
            "occluded finger-joint rate",
            f"{summary['occluded_finger_joint_rate']:.3f}  (PIP, DIP and TIP joints, Table 3.3)",
        ),
        ("mean hand pixels", f"{summary['mean_hand_pixels']:.0f}"),
        ("mean hand depth", f"{summary['mean_hand_depth_mm']:.0f} mm"),
        *(
            [
                (
                    "alternative labels",
                    f"{summary['alternatives']} on {summary['frames_with_alternatives']} frames",
                )
            ]
            if summary["alternatives"] is not None
            else []
        ),
    ]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:<{width}}  {value}")
    return 0


def show_command(args: argparse.Namespace) -> int:
    """Draw one frame with its skeleton to a PNG."""
    spec = data_spec("show", args.dir, "SPEC")
    check_out_file("show", args.out)
    dataset = open_source(spec)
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

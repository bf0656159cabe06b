"""The ``handsearch`` command: subcommands grouped by job.

Usage errors exit with code 2, failures with code 1, each with one line on stderr;
``--debug`` shows the traceback instead. Each job lives in a ``_cmd_*`` function
that gets the parsed arguments; later jobs (run, eval, grid, train, optimizers)
add their parser in :func:`build_parser`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from handsearch import __version__

__all__ = ["build_parser", "main"]


from handsearch.data.counts import FrameCountError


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


def _mm_range(text: str) -> tuple[float, float]:
    """``MIN,MAX`` in mm, 0 <= MIN <= MAX (``--arm-length``)."""
    parts = text.split(",")
    try:
        low, high = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN,MAX in mm, got {text!r}") from None
    if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high):
        raise argparse.ArgumentTypeError(f"expected MIN,MAX with 0 <= MIN <= MAX, got {text!r}")
    return (low, high)


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 <= value <= 1:  # NaN fails too
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return value


# --- data ---------------------------------------------------------------------------
def _synth_config(args: argparse.Namespace):  # -> SyntheticConfig (imported lazily)
    """The generator settings of ``data synth``: today's defaults, ``--realistic``, overrides."""
    from handsearch.camera import Camera
    from handsearch.data.synthetic import (
        ArmModel,
        BackgroundModel,
        ShapeModel,
        SyntheticConfig,
    )

    realism: dict[str, object] = {}
    if args.arm_length is not None:
        realism["arm"] = ArmModel(length_mm=args.arm_length)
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


def _cmd_data_synth(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from handsearch.data.synthetic import synthesize

    config = _synth_config(args)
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
    poses = f", real articulations from {args.poses}" if args.poses else ""
    if args.alternatives:
        poses += f", up to {args.alternatives} alternative labels per occluded finger"
    if config.arm is not None:
        low, high = config.arm.length_mm
        poses += f", forearm {low:g}-{high:g} mm"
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


def _cmd_data_convert(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from handsearch.data.convert import convert
    from handsearch.data.sources import open_source

    source = open_source(args.spec)
    total = len(source) if args.limit is None else min(args.limit, len(source))
    with tqdm(
        total=total, desc="convert", unit="frame", disable=args.quiet, file=sys.stderr
    ) as bar:
        dataset = convert(
            args.spec,
            args.out,
            shard_size=args.shard_size,
            limit=args.limit,
            progress=bar.update,
            source=source,
        )
    print(f"wrote {len(dataset)} frames of {args.spec} as shards to {args.out}")
    return 0


def _cmd_data_fit_poses(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from handsearch.data.bank_fitting import fit_bank, optimizer_refiner

    refine = None
    if args.optimizer:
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
    from handsearch.data.sources import open_source, parse_spec
    from handsearch.hand.skeleton import LAYERS

    spec = parse_spec(directory)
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


def _cmd_data_info(args: argparse.Namespace) -> int:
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


# --- show ---------------------------------------------------------------------------
def _cmd_show(args: argparse.Namespace) -> int:
    from handsearch.data.sources import open_source
    from handsearch.report.frames import plot_frame, save_figure

    dataset = open_source(args.dir)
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


# --- eval ---------------------------------------------------------------------------
def _cmd_eval(args: argparse.Namespace) -> int:
    from pathlib import Path

    from handsearch.metrics import evaluate_files

    names = args.names or [Path(p).stem for p in args.pred]
    if len(names) != len(args.pred):
        raise UsageError(
            f"handsearch eval: {len(args.pred)} prediction files but {len(names)} --names"
        )
    result, curves = evaluate_files(args.dataset, args.gt, args.pred, names)
    text = json.dumps(result, indent=2, allow_nan=False)  # refuses NaN/inf: not JSON
    if args.json:
        print(text)
    else:
        width = max(11, *(len(n) for n in names))
        layers = list(result["predictions"][0]["per_layer_mm"])
        head = "".join(f"{name.split()[0]:>7}" for name in layers)
        print(f"{'predictions':<{width}}  {'frames':>6}  {'mean mm':>8}{head}  "
              f"{'max<=20':>8}  {'max<=40':>8}")  # fmt: skip
        for entry in result["predictions"]:
            per_layer = "".join(
                f"{'-':>7}" if v is None else f"{v:7.2f}" for v in entry["per_layer_mm"].values()
            )
            success = entry["success"]
            t = success["thresholds_mm"]
            within = success["frames_max_within"]
            at20 = within[t.index(20.0)] if 20.0 in t else float("nan")
            at40 = within[t.index(40.0)] if 40.0 in t else float("nan")
            print(
                f"{entry['name']:<{width}}  {entry['frames']:>6}  {entry['mean_mm']:8.3f}"
                f"{per_layer}  {100 * at20:7.1f}%  {100 * at40:7.1f}%"
            )
    if args.out:
        from handsearch.data.shards import atomic_write_bytes
        from handsearch.report.curves import plot_success_curves
        from handsearch.report.frames import save_figure

        out = Path(args.out)
        atomic_write_bytes(out / "metrics.json", (text + "\n").encode())
        title = f"{args.dataset.upper()}: {result['frames']} frames, {result['joints']} joints"
        save_figure(plot_success_curves(curves, title=title), out / "success.png")
        print(f"wrote {out / 'metrics.json'} and {out / 'success.png'}")
    return 0


def _cmd_eval_dist(args: argparse.Namespace) -> int:
    from handsearch.data.sources import load_frames
    from handsearch.regressors.zoo import load_regressor
    from handsearch.report.distributions import evaluate_and_write, format_table

    regressor = load_regressor(args.regressor, args.model)
    frames = load_frames(args.data, args.frames)
    if args.frames > len(frames):
        raise UsageError(f"handsearch eval-dist: --frames {args.frames} is larger than the "
                         f"{len(frames)} frames of {args.data}")  # fmt: skip
    config = {"data": args.data, "model": args.model}
    metrics = evaluate_and_write(regressor, [frames[i] for i in range(args.frames)],
                                 args.samples, args.out, seed=args.seed, config=config)  # fmt: skip
    out = Path(args.out)
    print(format_table(metrics))
    print(f"wrote {out / 'metrics.json'}, {out / 'success.png'}, {out / 'samples.png'}")
    return 0


# --- train --------------------------------------------------------------------------
def _cmd_train_rl(args: argparse.Namespace) -> int:
    from handsearch.rl.train import train_ppo

    data = args.data or "synthetic:third:test"
    frames = 200 if args.frames is None else args.frames
    if frames < 1:
        raise UsageError("handsearch train rl: --frames must be >= 1")
    result = train_ppo(
        args.out, env=args.env, timesteps=args.timesteps, regressor=args.proposals,
        samples=args.samples, discrete=args.discrete, data=data, frames=frames,
        seed=args.seed, progress=not args.quiet,
    )  # fmt: skip
    last = np.mean(result.returns[-50:]) if result.returns else float("nan")
    curve = Path(args.out).with_suffix(".curve.png")
    print(f"wrote {args.out} and {curve}; {len(result.returns)} episodes, mean return of the "
          f"last 50: {last:.3f}")  # fmt: skip
    return 0


def _density_options(args: argparse.Namespace) -> dict:
    """Constructor options of sgn/mdn/hmdn from the train flags (none for the others)."""
    if args.regressor in ("mdn", "hmdn"):
        options = {"components": args.components}
        return {**options, "loss": args.loss} if args.regressor == "hmdn" else options
    return {}


def _cmd_train(args: argparse.Namespace) -> int:
    from handsearch.regressors.train_job import run_training

    if args.regressor == "rl":
        return _cmd_train_rl(args)
    if args.frames is None:
        args.frames = 10000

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
        regressor_options=_density_options(args),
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


# --- run ----------------------------------------------------------------------------
def _parse_options(pairs: list[str]) -> dict:
    """``k=v`` optimizer options; values parsed as JSON when they can be (numbers, true)."""
    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise UsageError(f"handsearch run: --option expects KEY=VALUE, got {pair!r}")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    return options


def _cmd_run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from handsearch.data.sources import load_frames, parse_spec
    from handsearch.search.run import run_pipeline, summarize_run, write_outputs
    from handsearch.search.variants import build

    if args.variant and (args.regressor or args.optimizer or args.space != "joints"):
        raise UsageError(
            "handsearch run: give --variant or --regressor/--optimizer/--space, not both"
        )
    options = _parse_options(args.option)
    if args.variant:
        pipeline, variant = build(args.variant, chains=args.N, samples=args.M,
                                  silver=not args.no_silver, options=options,
                                  model_path=args.model)  # fmt: skip
    else:
        optimizer = args.optimizer or "pso"
        pipeline, variant = build(
            regressor=args.regressor or "cnn", optimizer=None if optimizer == "none" else optimizer,
            chains=args.N, samples=args.M, silver=not args.no_silver, options=options,
            space=args.space, model_path=args.model,
        )  # fmt: skip
    frames = load_frames(args.data, args.frames)
    if args.frames > len(frames):
        raise UsageError(f"handsearch run: --frames {args.frames} is larger than the "
                         f"{len(frames)} frames of {args.data}")  # fmt: skip
    with tqdm(total=args.frames, desc=variant.name, unit="frame", disable=args.quiet,
              file=sys.stderr) as bar:  # fmt: skip
        estimates, seconds = run_pipeline(pipeline, frames, args.frames, seed=args.seed,
                                          batch=args.batch, progress=bar.update)  # fmt: skip
    config = {"data": args.data, "regressor": variant.regressor, "model": args.model,
              "optimizer": variant.optimizer,
              "N": pipeline.chains, "M": pipeline.samples, "silver": pipeline.silver,
              "space": pipeline.space, "options": options, "seed": args.seed}  # fmt: skip
    metrics = summarize_run(frames, estimates, seconds, variant, config)
    out = Path(args.out)
    write_outputs(out, metrics, frames, estimates, parse_spec(args.data).kind)
    layers = "  ".join(f"L{i} {x:5.1f}" for i, x in enumerate(metrics["per_layer_mm"])
                       if x is not None)  # fmt: skip
    within = "  ".join(f"<={t} {100 * v:4.1f}%" for t, v in metrics["within_mm"].items())
    print(f"{variant.name}: {metrics['frames']} frames of {args.data}, N={pipeline.chains}, "
          f"M={pipeline.samples}")  # fmt: skip
    print(f"mean error     {metrics['mean_error_mm']:.1f} mm")
    print(f"per layer      {layers} mm")
    print(f"joints within  {within}")
    print(f"speed          {metrics['fps']:.1f} frames/s ({metrics['ms_per_frame']:.0f} ms/frame)")
    print(f"wrote {out / 'metrics.json'}, {out / 'predictions_uvd.txt'}, {out / 'success.png'}")
    return 0


def _variant_list(text: str) -> list[str]:
    from handsearch.search.variants import VARIANTS

    if text == "all":
        return list(VARIANTS)
    names = [v for v in text.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown variant {(unknown or [text])[0]!r}; known variants: {', '.join(VARIANTS)}"
        )
    return names


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v]
    except ValueError:
        values = []
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers like 1,30,150, got {text!r}")
    return values


def _cmd_grid(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from handsearch.data.sources import load_frames
    from handsearch.report.grid import write_grid_report
    from handsearch.search.grid import grid_cells, run_grid

    cells = grid_cells(args.variants, chains=args.N, samples=args.M, sweep=not args.no_sweep,
                       sweep_m=args.sweep_M, sweep_n=args.sweep_N)  # fmt: skip
    available = len(load_frames(args.data, args.frames))
    if args.frames > available:
        raise UsageError(f"handsearch grid: --frames {args.frames} is larger than the "
                         f"{available} frames of {args.data}")  # fmt: skip
    out = Path(args.out)
    print(f"grid: {len(cells)} cells on {args.frames} frames of {args.data} -> {out}",
          file=sys.stderr)  # fmt: skip

    def bar(cell):
        handle = tqdm(total=args.frames, desc=cell.key, unit="frame", leave=False,
                      disable=args.quiet, file=sys.stderr)  # fmt: skip
        bars.append(handle)
        return handle.update

    def done(result, reused):
        while bars:
            bars.pop().close()
        m = result.metrics
        tag = "kept" if reused else "ran "
        print(f"  {tag} {result.cell.key:<24} {m['mean_error_mm']:6.1f} mm  "
              f"{m['ms_per_frame']:7.1f} ms/frame", file=sys.stderr)  # fmt: skip

    bars: list = []
    results = run_grid(cells, args.data, args.frames, out, seed=args.seed, jobs=args.jobs,
                       on_cell=done, progress=bar)  # fmt: skip
    files = write_grid_report(results, out, args.data)
    print((out / "report.md").read_text())
    print(f"wrote {', '.join(str(f) for f in files)}")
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
    synth.add_argument(
        "--poses",
        metavar="BANK.npz",
        default=None,
        help="draw real articulations from a pose bank ('bundled': the ICVL+NYU test bank) "
        "instead of the sampler",
    )
    synth.add_argument(
        "--poses-fraction",
        type=float,
        default=1.0,
        metavar="F",
        help="with --poses: the fraction of frames that take a bank articulation (the rest "
        "the sampler's)",
    )
    synth.add_argument(
        "--alternatives",
        type=_nonnegative_int,
        default=0,
        metavar="K",
        help="for each occluded finger, up to K alternative labels: re-sampled finger poses "
        "whose rendering is unchanged (stored as alt_joints; at most 20K tries per finger; "
        "0 = none)",
    )
    from handsearch.data.sensor import SENSOR_PRESETS

    synth.add_argument(
        "--arm-length",
        type=_mm_range,
        default=None,
        metavar="MIN,MAX",
        help="draw a forearm per frame with a visible length in MIN..MAX mm (e.g. 0,300), "
        "flexion ±70°, deviation -20..+35°; default: no forearm",
    )
    synth.add_argument(
        "--sensor",
        choices=(*SENSOR_PRESETS, "random"),
        default=None,
        help="sensor model preset (random: one of structured-light, time-of-flight, "
        "coded-light per frame); default: legacy",
    )
    synth.add_argument(
        "--background",
        type=_probability,
        default=None,
        metavar="P",
        help="a background plane 50-400 mm behind the hand in a fraction P of the frames; "
        "default: 0 (none)",
    )
    synth.add_argument(
        "--shape",
        choices=("per-bone", "legacy"),
        default=None,
        help="hand shapes: per-bone (palm length, width, fingers, thickness drawn separately) "
        "or legacy (one global scale); default: legacy",
    )
    synth.add_argument(
        "--realistic",
        action="store_true",
        help="all of the above on (SyntheticConfig.realistic): --arm-length 0,300 --shape "
        "per-bone --sensor random --background 0.3; the other options override",
    )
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
    from handsearch.data.sources import SPEC_HELP

    info.add_argument("dir", metavar="SPEC", help=f"shard directory or data spec: {SPEC_HELP}")
    info.add_argument(
        "--sample",
        type=_positive_int,
        default=None,
        help="image statistics over N evenly spaced frames (default: all of a shard "
        "directory, 200 of another source)",
    )
    info.add_argument("--json", action="store_true", help="print JSON instead of a table")
    info.set_defaults(func=_cmd_data_info)

    convert = data_jobs.add_parser(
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
    convert.add_argument(
        "--limit", type=_positive_int, default=None, help="convert the first N frames only"
    )
    convert.add_argument("--shard-size", type=_positive_int, default=250, help="frames per shard")
    convert.add_argument("--quiet", action="store_true", help="no progress bar")
    convert.set_defaults(func=_cmd_data_convert)

    fit = data_jobs.add_parser(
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
    fit.add_argument("--every", type=_positive_int, default=1, help="fit every N-th frame")
    fit.add_argument(
        "--max-frames",
        type=_positive_int,
        default=None,
        help="subsample each source evenly to at most N frames",
    )
    fit.add_argument(
        "--optimizer",
        default=None,
        metavar="NAME",
        help="also refine each fit with a registered optimizer (see 'handsearch optimizers'); "
        "default: least squares alone",
    )
    fit.add_argument(
        "--budget", type=_positive_int, default=300, help="energy evaluations per refinement"
    )
    fit.add_argument("--seed", type=_nonnegative_int, default=0, help="seed of the refinement")
    fit.add_argument("--json", action="store_true", help="print the report as JSON")
    fit.add_argument("--quiet", action="store_true", help="no progress bar")
    fit.set_defaults(func=_cmd_data_fit_poses)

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
    show.set_defaults(func=_cmd_show)

    from handsearch.data.predictions import FORMATS

    evaluate = jobs.add_parser(
        "eval",
        help="mean errors and success curves of predictions",
        formatter_class=fmt,
        description="Evaluate predictions in the community's uvd text format (one frame per "
        "line, joints as u v d) against ground truth in the same format: mean 3D error, "
        "per layer, and the three success rates. With --out, writes DIR/metrics.json and "
        "DIR/success.png.",
    )
    evaluate.add_argument(
        "--dataset", required=True, choices=sorted(FORMATS), help="whose joints and camera"
    )
    evaluate.add_argument("--gt", required=True, metavar="FILE", help="ground-truth uvd file")
    evaluate.add_argument("pred", nargs="+", metavar="PRED", help="prediction uvd file(s)")
    evaluate.add_argument(
        "--names", nargs="+", default=None, metavar="NAME", help="names of the predictions"
    )
    evaluate.add_argument("--out", default=None, metavar="DIR", help="write metrics and figure")
    evaluate.add_argument("--json", action="store_true", help="print JSON instead of a table")
    evaluate.set_defaults(func=_cmd_eval)

    eval_dist = jobs.add_parser(
        "eval-dist", help="sample-based errors of a density regressor (Chapter 6.6)",
        formatter_class=fmt,
        description="Draw K samples per joint from the distributions of SGN, MDN or HMDN "
                    "and measure them, visible and occluded joints apart: the expected "
                    "error of a sample (Table 6.1), the minimum error of K samples (Fig. "
                    "6.9b) and the set distance between the K samples and the joint's "
                    "labels, truth and alternatives (last row of Table 6.1). Alternative "
                    "labels come with data made by 'handsearch data synth --view ego "
                    "--alternatives 10'; without them the set distance uses the truth "
                    "alone (metrics.json: alternatives false). Writes OUT/metrics.json, "
                    "OUT/success.png (Fig. 6.9a) and OUT/samples.png (Fig. 6.6).",
    )  # fmt: skip
    eval_dist.add_argument("--regressor", required=True, choices=["sgn", "mdn", "hmdn"],
                           help="density regressor to evaluate")  # fmt: skip
    eval_dist.add_argument("--model", default=None, metavar="FILE",
                           help="model file; without it, the shipped model")  # fmt: skip
    eval_dist.add_argument("--data", default="synthetic:ego:test",
                           help="data spec or shard directory (synthetic:ego: the "
                                "built-in ego test set, seed 7, no alternatives)")  # fmt: skip
    eval_dist.add_argument("--frames", type=_positive_int, default=100, help="frames to use")
    eval_dist.add_argument("--samples", type=_int_list, default=[1, 10, 100], metavar="K1,K2,...",
                           help="sample counts K; max(K) samples are drawn per joint")  # fmt: skip
    eval_dist.add_argument("--seed", type=_nonnegative_int, default=0, help="sampling seed")
    eval_dist.add_argument("--out", default="runs/eval-dist", metavar="DIR",
                           help="output directory")  # fmt: skip
    eval_dist.set_defaults(func=_cmd_eval_dist)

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
        "train", help="train a regressor or an RL policy", formatter_class=fmt,
        description="Train a regressor on labelled frames (any --data spec, or synthetic "
                    "third-person frames generated on the fly) and write the model file with "
                    "FILE.val.png (validation error per epoch) and FILE.card.json (model card). "
                    "CNNs are checkpointed atomically after every improvement and stop early.",
    )  # fmt: skip
    train.add_argument("regressor", choices=[*sorted(REGRESSORS), "rl"],
                       help="a regressor, or rl: a PPO policy for the rl optimizer")  # fmt: skip
    train.add_argument(
        "--data",
        metavar="SPEC",
        default=None,
        help="data spec, or a shard directory (default: synthetic third-person frames "
        "generated on the fly)",
    )
    train.add_argument(
        "--frames",
        type=_nonnegative_int,
        default=None,
        help="frames to use (synthetic: to generate; 0 = all of --data); default 10000 for "
        "a regressor, 200 for rl",
    )
    train.add_argument("--epochs", type=_positive_int, default=30,
                       help="CNN, SGN, MDN, HMDN epochs at most")  # fmt: skip
    train.add_argument("--components", type=_positive_int, default=20,
                       help="mdn, hmdn: C, Gaussians of the occluded mixture")  # fmt: skip
    train.add_argument("--loss", choices=["soft", "hard"], default="soft",
                       help="hmdn: soft (eqs. 6.10-6.11) or hard (eqs. 6.8-6.9) loss")  # fmt: skip
    train.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed")
    train.add_argument("--out", required=True, metavar="FILE", help="model file to write")
    train.add_argument("--quiet", action="store_true", help="no progress bars")
    rl = train.add_argument_group("rl (PPO on an environment; needs the rl extra)")
    rl.add_argument("--env", default="HierarchicalPose-v0", help="environment to train on")
    rl.add_argument("--timesteps", type=_positive_int, default=20000, help="environment steps")
    rl.add_argument("--proposals", choices=sorted(REGRESSORS), default="forest",
                    help="regressor whose proposals the environment observes")  # fmt: skip
    rl.add_argument("--samples", type=_positive_int, default=16,
                    help="M, proposal samples per observation")  # fmt: skip
    rl.add_argument("--discrete", action="store_true",
                    help="pick-a-proposal actions instead of joint positions")  # fmt: skip
    train.set_defaults(func=_cmd_train)
    from handsearch.search.variants import VARIANTS

    run = jobs.add_parser(
        "run", help="estimate hand poses by HSO and measure them", formatter_class=fmt,
        description="Estimate hand poses with Hierarchical Sampling Optimization: a named "
                    "variant of Table 5.1, or any regressor with any registered optimizer "
                    "(--optimizer none: the regressor's deterministic chained estimate). "
                    "Prints a summary and writes OUT/metrics.json, OUT/predictions_uvd.txt "
                    "and OUT/success.png.",
    )  # fmt: skip
    run.add_argument(
        "--variant",
        choices=list(VARIANTS),
        default=None,
        help="a named variant (instead of --regressor/--optimizer)",
    )
    run.add_argument(
        "--regressor",
        choices=sorted(REGRESSORS),
        default=None,
        help="regressor (default cnn when no variant is given)",
    )
    run.add_argument(
        "--optimizer", default=None, help="registered optimizer name, or none (default pso)"
    )
    run.add_argument(
        "--data",
        default="synthetic:third:test",
        help="data spec (synthetic[:view] is the built-in test set, seed 7)",
    )
    run.add_argument("--frames", type=_positive_int, default=100, help="frames K to estimate")
    run.add_argument("--N", type=_positive_int, default=100, help="chains")
    run.add_argument(
        "--M",
        type=_positive_int,
        default=150,
        help="samples per layer and chain (also the silver budget)",
    )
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
    run.add_argument(
        "--no-silver",
        action="store_true",
        help="pass samples straight to golden selection (Chapter 5.5)",
    )
    run.add_argument("--batch", type=_positive_int, default=4, help="frames per pipeline call")
    run.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed")
    run.add_argument("--out", default="runs/run", metavar="DIR", help="output directory")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)

    grid = jobs.add_parser(
        "grid", help="run the Chapter 5 grid of variants, resumably", formatter_class=fmt,
        description="Run every variant of Table 5.1 (and the extensions) on the same frames, "
                    "plus a sweep over M and N for naive HSO with each regressor (Figs. "
                    "5.9/5.10). Finished cells are kept in OUT/cells and skipped when the "
                    "grid is run again with the same data, frames and seed. Writes "
                    "OUT/grid.csv, OUT/report.md and the figures.",
    )  # fmt: skip
    grid.add_argument("--variants", type=_variant_list, default="all", metavar="V1,V2,...",
                      help="comma-separated variants to run, or all")  # fmt: skip
    grid.add_argument("--data", default="synthetic:third:test",
                      help="data spec (synthetic[:view]: the built-in test set)")  # fmt: skip
    grid.add_argument("--frames", type=_positive_int, default=100, help="frames K per cell")
    grid.add_argument("--N", type=_positive_int, default=100, help="chains of the table's cells")
    grid.add_argument("--M", type=_positive_int, default=150,
                      help="samples per layer and chain of the table's cells")  # fmt: skip
    grid.add_argument("--no-sweep", action="store_true", help="skip the M x N sweep")
    grid.add_argument("--sweep-M", type=_int_list, default=[1, 30, 150], metavar="M1,M2,...",
                      help="M values of the sweep")  # fmt: skip
    grid.add_argument("--sweep-N", type=_int_list, default=[1, 3, 10, 30, 100],
                      metavar="N1,N2,...", help="N values of the sweep")  # fmt: skip
    grid.add_argument("--jobs", type=_positive_int, default=1,
                      help="worker processes, frames split between them")  # fmt: skip
    grid.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed")
    grid.add_argument("--out", default="runs/grid", metavar="DIR", help="output directory")
    grid.add_argument("--quiet", action="store_true", help="no progress bars")
    grid.set_defaults(func=_cmd_grid)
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
    except FrameCountError as exc:  # a count the data cannot give is a usage error
        if debug:
            raise
        print(f"handsearch: error: {_one_line(exc)}", file=sys.stderr)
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

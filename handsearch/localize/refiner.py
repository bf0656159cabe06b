"""The learned centre refiner: crop at the current centre, predict the way to the hand, repeat.

In the manner of DeepPrior++'s centre refinement: the depth-only centre
(:func:`handsearch.camera.estimate_hand_center`) is the start; at each of
``iterations`` steps the cube crop at the current centre (:class:`handsearch.camera.Crop`,
the crop every regressor sees) goes through a small CNN that predicts where the
reference point of the hand (:func:`~handsearch.localize.reference.reference_point`)
lies, in the crop's normalised uvd (units of the cube half-size: u, v of the crop box,
d of the cube's depth range), and the centre moves there. Each step is one batched
network call for all frames. With ``stop_mm`` a frame stops once a step has moved
it less than that (after ``min_iterations`` steps): most frames are near the hand after
two steps and then only jitter by a few mm, while a frame whose start lay on the forearm
keeps walking (up to ``iterations`` steps).

Model files hold the weights as float16 (:mod:`handsearch.regressors.weights`) and a
JSON-able header (``meta``: format ``handsearch-localizer``, version, kind, the
network's options, the crop it reads); they are read with ``weights_only=True``
(:func:`handsearch.safe_load.load_torch`) and refused, naming the file, when the header
is not a localizer's. Training lives in :mod:`handsearch.localize.training`.

A refiner may carry a **fine stage** (``fine``): a second refiner, trained on starts
near the hand (where the first stage leaves it) and reading a smaller cube, that takes
over after the first stage's steps. The first stage is trained to converge from far
starts (the forearm, the space beside the hand), which costs it precision near the
hand; the fine stage only has to be precise there, and ``max_shift_mm`` bounds how far
it may move the centre it is given, so a first stage that lost the hand is never
walked further off by a stage that never saw such a start. Both live in one model file.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from handsearch.camera import Camera, Crop, estimate_hand_center
from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.regressors.inference import for_inference
from handsearch.regressors.weights import loaded_state, stored_state
from handsearch.safe_load import load_model_file

__all__ = ["DEFAULT_LOCALIZER", "FORMAT", "CenterNet", "CenterRefiner", "load_localizer"]

FORMAT = "handsearch-localizer"
VERSION = 1
KIND = "localizer"
#: The shipped refiner.
DEFAULT_LOCALIZER = Path(__file__).resolve().parents[1] / "models" / "localizer.pt"
#: The largest move of one step, in units of the cube half-size: the reference point can
#: only be seen inside the crop, so one step never jumps further than its edge.
MAX_STEP = 1.0
#: The nearest a refined centre may come to the camera (mm): a step that would put it
#: closer (an untrained or lost network moving through the camera) stops there, so
#: the next crop still exists.
MIN_DEPTH_MM = 50.0


class CenterNet(nn.Module):
    """Four strided convolutions (64 -> 4 pixels) and a two-layer head: crop -> 3 offsets.

    ``blocks`` convolutions per resolution (the strided one, then ``blocks - 1`` 3×3
    convolutions at its output size, from the second resolution on: the first layer's
    32×32 maps are the costliest to refine); ``norm`` adds batch normalisation after
    every convolution. ``blocks=1, norm=False`` is wave 1's network.
    """

    def __init__(
        self, width: int = 8, hidden: int = 128, size: int = 64, blocks: int = 1,
        norm: bool = False,
    ) -> None:  # fmt: skip
        super().__init__()
        if blocks < 1:
            raise ValueError(f"blocks must be >= 1, got {blocks}")
        w = width
        layers: list[nn.Module] = []
        channels_in = 1
        for stage, channels in enumerate((w, 2 * w, 4 * w, 4 * w)):
            kernel = 5 if stage == 0 else 3
            convs = [nn.Conv2d(channels_in, channels, kernel, stride=2, padding=kernel // 2)]
            if stage > 0:
                convs += [nn.Conv2d(channels, channels, 3, padding=1) for _ in range(blocks - 1)]
            for conv in convs:
                layers.append(conv)
                if norm:
                    layers.append(nn.BatchNorm2d(channels))
                layers.append(nn.ReLU(inplace=True))
            channels_in = channels
        self.conv = nn.Sequential(*layers)
        cells = (size // 16) ** 2
        self.head = nn.Sequential(
            nn.Linear(4 * w * cells, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 3)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Crops ``(B, 1, S, S)`` -> offsets ``(B, 3)`` in normalised crop uvd."""
        return self.head(self.conv(x).flatten(1))


def _fold_batch_norm(net: CenterNet) -> nn.Module:
    """``net`` for inference: each convolution with the batch normalisation after it in one.

    The same function to float rounding, with a third fewer layers to call; the head
    is shared, not copied.
    """
    layers: list[nn.Module] = []
    for layer in net.conv:
        if isinstance(layer, nn.BatchNorm2d) and layers and isinstance(layers[-1], nn.Conv2d):
            layers[-1] = fuse_conv_bn_eval(layers[-1], layer)
        else:
            layers.append(layer)
    return nn.Sequential(*layers, nn.Flatten(1), net.head).eval()


def _depths_and_cameras(
    frames: Sequence[Frame] | np.ndarray, camera: Camera | Sequence[Camera] | None
) -> tuple[list[np.ndarray], list[Camera]]:
    """The depth images and cameras of frames, or of depth ``(B, H, W)`` with their camera(s)
    (or a list of depth images, each with its camera: the shapes may differ)."""
    if camera is None:
        frames = list(frames)
        if not all(isinstance(f, Frame) for f in frames):
            raise TypeError("refine takes frames, or depth images with their camera")
        return [f.depth for f in frames], [f.camera for f in frames]
    if isinstance(frames, (list, tuple)) and not isinstance(camera, Camera):
        depths, cameras = [np.asarray(d) for d in frames], list(camera)
        if len(cameras) != len(depths) or any(d.ndim != 2 for d in depths):
            raise ValueError(f"{len(depths)} depth images (each (H, W)) need as many cameras,"
                             f" got {len(cameras)}")  # fmt: skip
        return depths, cameras
    depth = np.asarray(frames)
    if depth.ndim == 2:
        depth = depth[None]
    if depth.ndim != 3:
        raise ValueError(f"depth must have shape (H, W) or (B, H, W), got {depth.shape}")
    cameras = [camera] * len(depth) if isinstance(camera, Camera) else list(camera)
    if len(cameras) != len(depth):
        raise ValueError(f"{len(depth)} depth images but {len(cameras)} cameras")
    return list(depth), cameras


class CenterRefiner:
    """A small CNN that moves a hand centre to the reference point, iterated.

    ``width`` and ``hidden`` size the network (:class:`CenterNet`); ``cube_mm`` and
    ``size`` are the crop it reads (the regressors' crop by default); ``iterations`` is
    how many refinement steps :meth:`refine` takes unless told otherwise;
    ``max_shift_mm`` (``None``: unbounded) is the furthest its steps together may move
    a centre from where they started; ``fine`` is a second stage that refines further
    from this one's result (see the module docstring). ``stop_mm`` (``None``: every
    frame takes all ``iterations`` steps) stops a frame once a step moved it less than
    that, after at least ``min_iterations`` steps; ``iterations`` is then the most.
    """

    def __init__(
        self,
        *,
        width: int = 8,
        hidden: int = 128,
        cube_mm: float = 250.0,
        size: int = 64,
        iterations: int = 3,
        seed: int = 0,
        blocks: int = 1,
        norm: bool = False,
        max_shift_mm: float | None = None,
        fine: CenterRefiner | None = None,
        stop_mm: float | None = None,
        min_iterations: int = 1,
    ) -> None:
        if size % 16:
            raise ValueError(f"the refiner's crop size must be a multiple of 16, got {size}")
        if iterations < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}")
        self.width, self.hidden = int(width), int(hidden)
        self.cube_mm, self.size = float(cube_mm), int(size)
        self.iterations, self.seed = int(iterations), int(seed)
        if blocks < 1:
            raise ValueError(f"blocks must be >= 1, got {blocks}")
        self.blocks, self.norm = int(blocks), bool(norm)
        if max_shift_mm is not None and not max_shift_mm > 0:
            raise ValueError(f"max_shift_mm must be > 0 or None, got {max_shift_mm}")
        self.max_shift_mm = None if max_shift_mm is None else float(max_shift_mm)
        if stop_mm is not None and not stop_mm > 0:
            raise ValueError(f"stop_mm must be > 0 or None, got {stop_mm}")
        if min_iterations < 0:
            raise ValueError(f"min_iterations must be >= 0, got {min_iterations}")
        self.stop_mm = None if stop_mm is None else float(stop_mm)
        self.min_iterations = int(min_iterations)
        if fine is not None and fine.fine is not None:
            raise ValueError("a fine stage cannot have a fine stage of its own")
        self.fine = fine
        self.net_: CenterNet | None = None
        #: (network, its tensors, their versions, the folded network): _inference_net
        self._folded: tuple[nn.Module, list, tuple, nn.Module] | None = None

    # --- the network ----------------------------------------------------------------
    def build(self) -> CenterNet:
        """A fresh (untrained) network of this refiner's options."""
        return CenterNet(self.width, self.hidden, self.size, self.blocks, self.norm)

    def _check_fitted(self) -> CenterNet:
        if self.net_ is None:
            raise ValueError("CenterRefiner is not trained; train it or load a model")
        return self.net_

    @torch.inference_mode()
    def predict_offsets(self, images: np.ndarray) -> np.ndarray:
        """The reference point ``(B, 3)`` in normalised crop uvd of crops ``(B, S, S)``."""
        net = self._inference_net()
        x = torch.from_numpy(np.ascontiguousarray(images, dtype=np.float32))[:, None]
        return net(x).numpy().astype(np.float64)

    def _inference_net(self) -> nn.Module:
        """The network in eval mode, each batch normalisation folded into its convolution.

        Built again whenever a parameter or buffer has been written since (their
        version counters): a training run that scores its held-out frames between epochs
        sees its current weights.
        """
        net = for_inference(self._check_fitted())
        cached = self._folded
        if cached is not None and cached[0] is net:
            tensors, versions, folded = cached[1:]
            if tuple(t._version for t in tensors) == versions:
                return folded
        tensors = [*net.parameters(), *net.buffers()]
        folded = _fold_batch_norm(net) if isinstance(net, CenterNet) else net
        self._folded = (net, tensors, tuple(t._version for t in tensors), folded)
        return folded

    def crops(self, cameras: Sequence[Camera], centers: np.ndarray) -> list[Crop]:
        """The refiner's crop at each centre."""
        return [Crop(cam, c, self.cube_mm, self.size) for cam, c in zip(cameras, centers)]

    def step(
        self, depths: Sequence[np.ndarray], cameras: Sequence[Camera], centers: np.ndarray
    ) -> np.ndarray:
        """One refinement step for every frame: the centres ``(B, 3)`` mm it moves to."""
        crops = self.crops(cameras, centers)
        images = np.stack([crop.image(d) for crop, d in zip(crops, depths)])
        offsets = np.clip(self.predict_offsets(images), -MAX_STEP, MAX_STEP)
        moved = np.stack([crop.crop_to_xyz(o) for crop, o in zip(crops, offsets)])
        moved[:, 2] = np.maximum(moved[:, 2], MIN_DEPTH_MM)
        return moved

    def refine(
        self,
        frames: Sequence[Frame] | np.ndarray,
        camera: Camera | Sequence[Camera] | None = None,
        *,
        start: np.ndarray | None = None,
        iterations: int | None = None,
        fine: bool = True,
    ) -> np.ndarray:
        """Refined hand centres ``(B, 3)`` mm of frames (or of depth images and their camera).

        ``start`` ``(B, 3)`` mm is where the refinement begins (default: the depth-only
        estimate of each frame); ``iterations`` (the first stage's steps) defaults to the
        model's; the fine stage, if any, then takes its own steps (``fine=False``: not).
        A single depth image ``(H, W)`` gives one centre ``(3,)``.
        """
        single = isinstance(camera, Camera) and np.ndim(frames) == 2
        depths, cameras = _depths_and_cameras(frames, camera)
        if not depths:
            raise ValueError("no frames to refine")
        if start is None:
            centers = np.stack([estimate_hand_center(d, c) for d, c in zip(depths, cameras)])
        else:
            centers = np.asarray(start, dtype=np.float64).reshape(len(depths), 3)
        centers = self.walk(depths, cameras, centers, iterations)
        if fine and self.fine is not None:
            centers = self.fine.walk(depths, cameras, centers)
        return centers[0] if single else centers

    def walk(
        self,
        depths: Sequence[np.ndarray],
        cameras: Sequence[Camera],
        start: np.ndarray,
        iterations: int | None = None,
    ) -> np.ndarray:
        """This stage's steps alone from ``start`` ``(B, 3)`` mm, held within ``max_shift_mm``.

        With ``stop_mm``, a frame takes no more steps once one moved it less than that
        (after ``min_iterations``); the others go on, in one network call per step.
        """
        centers = np.array(start, dtype=np.float64)
        walking = np.arange(len(centers))
        for k in range(self.iterations if iterations is None else int(iterations)):
            moved = self.step([depths[i] for i in walking], [cameras[i] for i in walking],
                              centers[walking])  # fmt: skip
            shift = np.linalg.norm(moved - centers[walking], axis=1)
            centers[walking] = moved
            if self.stop_mm is not None and k + 1 >= self.min_iterations:
                walking = walking[shift >= self.stop_mm]
                if not len(walking):
                    break
        if self.max_shift_mm is not None:
            shift = centers - start
            norm = np.linalg.norm(shift, axis=1, keepdims=True)
            scale = np.minimum(1.0, self.max_shift_mm / np.maximum(norm, 1e-12))
            centers = start + shift * scale
        return centers

    # --- files ----------------------------------------------------------------------
    def meta(self) -> dict:
        """The header a model file carries: format, version, kind and the options."""
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "kind": KIND,
            **self.stage_options(),
        }
        if self.fine is not None:
            meta["fine"] = self.fine.stage_options()
        return meta

    def stage_options(self) -> dict:
        """This stage's network and crop options, as the header holds them."""
        options = {
            "width": self.width,
            "hidden": self.hidden,
            "cube_mm": self.cube_mm,
            "size": self.size,
            "iterations": self.iterations,
            "seed": self.seed,
            "blocks": self.blocks,
            "norm": self.norm,
            "reference": "centroid of joints 0-5 (wrist and MCPs)",
        }
        if self.max_shift_mm is not None:
            options["max_shift_mm"] = self.max_shift_mm
        if self.stop_mm is not None:
            options["stop_mm"] = self.stop_mm
            options["min_iterations"] = self.min_iterations
        return options

    def save(self, path: str | Path) -> None:
        """Weights (float16) and header via ``torch.save``, written atomically.

        Only the written copy is rounded; the network in hand keeps its float32 weights.
        """
        blob = {"meta": self.meta(), "state": stored_state(self._check_fitted())}
        if self.fine is not None:
            blob["fine_state"] = stored_state(self.fine._check_fitted())
        buffer = io.BytesIO()
        torch.save(blob, buffer)
        atomic_write_bytes(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> CenterRefiner:
        """A refiner written by :meth:`save`; refuses other formats, versions and shapes."""
        path = Path(path)
        blob, meta = load_model_file(path, "handsearch localizer file", FORMAT, VERSION, KIND)
        model = cls._stage(meta, blob.get("state"), path, "")
        if meta.get("fine") is not None:
            model.fine = cls._stage(meta["fine"], blob.get("fine_state"), path, "fine stage ")
        return model

    @classmethod
    def _stage(cls, options: object, state: object, path: Path, what: str) -> CenterRefiner:
        """One stage of a model file: its options from the header, its weights."""
        try:
            if not isinstance(options, dict):
                raise TypeError(f"options are a {type(options).__name__}, not a mapping")
            shift, stop = options.get("max_shift_mm"), options.get("stop_mm")
            model = cls(
                width=int(options["width"]),
                hidden=int(options["hidden"]),
                cube_mm=float(options["cube_mm"]),
                size=int(options["size"]),
                iterations=int(options["iterations"]),
                seed=int(options.get("seed", 0)),
                blocks=int(options.get("blocks", 1)),  # files before blocks/norm: wave 1's
                norm=bool(options.get("norm", False)),
                max_shift_mm=None if shift is None else float(shift),
                stop_mm=None if stop is None else float(stop),  # files before it: every step
                min_iterations=int(options.get("min_iterations", 1)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(
                f"{path}: localizer {what}header is incomplete or wrong ({exc})"
            ) from None
        net = model.build()
        try:
            net.load_state_dict(loaded_state(state))
        except (RuntimeError, KeyError, AttributeError, TypeError) as exc:
            reason = " ".join(str(exc).split())[:200]
            raise ValueError(
                f"{path}: weights do not fit the localizer {what}network ({reason})"
            ) from None
        model.net_ = net.eval()
        return model


_LOADED: dict[tuple[Path, int, int], CenterRefiner] = {}


def load_localizer(path: str | Path | None = None) -> CenterRefiner:
    """The shipped refiner (``handsearch/models/localizer.pt``), or the one in ``path``.

    Each file is read once per process (again if it is rewritten).
    """
    file = Path(path) if path is not None else DEFAULT_LOCALIZER
    if not file.is_file():
        hint = (
            f"train it with 'handsearch train localizer --out {file}'"
            if path is None
            else "check the path"
        )
        raise FileNotFoundError(f"no localizer model at {file}; {hint}")
    stat = file.stat()
    key = (file.resolve(), stat.st_mtime_ns, stat.st_size)  # a rewritten file is read again
    if key not in _LOADED:
        _LOADED[key] = CenterRefiner.load(file)
    return _LOADED[key]

"""The learned verifier of issue 17 (after Krull et al., 2015): compare a hypothesis with the image.

A small CNN reads three 64 × 64 channels — the observed crop, a full-pose hypothesis
rendered into the same crop (the sphere model, default hand shape, as the golden
energy sees it) and their difference — and predicts the hypothesis' mean joint error
in mm *relative to the median hypothesis of its frame*: only the order of a frame's
hypotheses matters for a pick, and the relative target removes what makes a frame hard
for every hypothesis alike. Lower is better, like an energy.

Model files hold a JSON-able header (``meta``: format ``handsearch-verifier``,
version, kind, the network's options) and float16 weights, written atomically and
read with ``weights_only=True`` (no code runs on load).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch
from scipy.stats import rankdata
from torch import nn

from handsearch.camera import Crop
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.regressors.weights import loaded_state, stored_state
from handsearch.render.poses import render_poses
from handsearch.safe_load import load_model_file

__all__ = [
    "DEFAULT_VERIFIER",
    "FORMAT",
    "KIND",
    "VERSION",
    "Verifier",
    "VerifierNet",
    "load_verifier",
    "rank_sum_pick",
    "render_hypotheses",
]

FORMAT, VERSION, KIND = "handsearch-verifier", 1, "verifier"
#: Crop side the network reads (the regressors' crop, :class:`handsearch.camera.Crop`).
SIZE = 64
#: The shipped verifier (``handsearch train verifier``; its card beside it).
DEFAULT_VERIFIER = Path(__file__).resolve().parent.parent / "models" / "verifier.pt"
#: Hypotheses scored per network call (bounds the activations' memory).
_CHUNK = 512


class VerifierNet(nn.Module):
    """Observed, rendered and their difference in; one relative error (mm) out."""

    def __init__(self, width: int = 16) -> None:
        super().__init__()
        w = width
        self.net = nn.Sequential(
            nn.Conv2d(3, w, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(w, 2 * w, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(2 * w, 4 * w, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(4 * w, 4 * w, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(), nn.Linear(4 * w * (SIZE // 16) ** 2, 128), nn.ReLU(),
            nn.Linear(128, 1),
        )  # fmt: skip

    def forward(self, observed: torch.Tensor, rendered: torch.Tensor) -> torch.Tensor:
        """``observed`` and ``rendered`` ``(B, S, S)``: predicted relative errors ``(B,)``."""
        return self.net(torch.stack([observed, rendered, observed - rendered], 1)).squeeze(1)


def render_hypotheses(poses_mm: np.ndarray, crop: Crop) -> np.ndarray:
    """Full poses ``(N, 21, 3)`` mm rendered into ``crop`` as its image is: ``(N, S, S)``
    float32 normalised depth (background 1), the default hand shape."""
    poses = np.asarray(poses_mm, dtype=np.float64)
    if (poses.ndim != 3 or poses.shape[1:] != (NUM_JOINTS, 3)
            or not np.all(np.isfinite(poses))):  # fmt: skip
        raise ValueError(f"hypotheses must be finite poses (N, {NUM_JOINTS}, 3) mm, got "
                         f"{poses.shape}")  # fmt: skip
    depth, _ = render_poses(poses, crop.crop_camera)
    return crop.normalize_depth(depth).astype(np.float32)


def rank_sum_pick(scores: np.ndarray, golden: np.ndarray) -> int:
    """The hypothesis whose within-frame ranks by ``scores`` and by ``golden`` (both lower
    is better, ``(N,)``) sum lowest; equal values share their rank (the average), and
    ties of the sum go to the lower golden energy, then the lower index."""
    golden = np.asarray(golden, dtype=np.float64)
    both = rankdata(golden) + rankdata(np.asarray(scores, dtype=np.float64))
    return int(np.lexsort((np.arange(len(golden)), golden, both))[0])


class Verifier:
    """A trained (or untrained) verifier network with its options; see the module docstring."""

    def __init__(self, *, width: int = 16, seed: int = 0) -> None:
        if int(width) != width or width < 1:
            raise ValueError(f"verifier width must be an integer >= 1, got {width}")
        self.width, self.seed = int(width), int(seed)
        self.net_: VerifierNet | None = None

    def build(self) -> VerifierNet:
        """A freshly initialised network (seeded by ``seed``)."""
        torch.manual_seed(self.seed)
        return VerifierNet(self.width)

    def _check_fitted(self) -> VerifierNet:
        if self.net_ is None:
            raise RuntimeError("verifier is not trained; train it or load a model file")
        return self.net_

    @torch.no_grad()
    def score(self, observed: np.ndarray, rendered: np.ndarray) -> np.ndarray:
        """Predicted relative errors ``(N,)`` (mm, lower is better) of ``N`` hypotheses
        rendered ``(N, S, S)`` against one observed crop ``(S, S)``."""
        net = self._check_fitted().eval()
        obs = np.asarray(observed, dtype=np.float32)
        ren = np.asarray(rendered, dtype=np.float32)
        if obs.shape != (SIZE, SIZE) or ren.ndim != 3 or ren.shape[1:] != (SIZE, SIZE):
            raise ValueError(f"verifier reads a ({SIZE}, {SIZE}) crop and (N, {SIZE}, {SIZE}) "
                             f"renders, got {obs.shape} and {ren.shape}")  # fmt: skip
        if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(ren))):
            raise ValueError("verifier input holds NaN or infinite depth")
        out = np.empty(len(ren), dtype=np.float32)
        for first in range(0, len(ren), _CHUNK):
            part = torch.from_numpy(ren[first : first + _CHUNK])
            out[first : first + len(part)] = net(
                torch.from_numpy(obs)[None].expand(len(part), -1, -1), part
            ).numpy()  # fmt: skip
        return out

    def score_poses(self, observed: np.ndarray, poses_mm: np.ndarray, crop: Crop) -> np.ndarray:
        """:meth:`score` of full poses ``(N, 21, 3)`` mm, rendered into ``crop`` first."""
        return self.score(observed, render_hypotheses(poses_mm, crop))

    # --- files ----------------------------------------------------------------------
    def meta(self) -> dict:
        """The header a model file carries."""
        return {"format": FORMAT, "version": VERSION, "kind": KIND, "width": self.width,
                "seed": self.seed, "size": SIZE,
                "target": "mean joint error (mm) minus its frame's median"}  # fmt: skip

    def save(self, path: str | Path) -> None:
        """Header and float16 weights via ``torch.save``, written atomically."""
        buffer = io.BytesIO()
        torch.save({"meta": self.meta(), "state": stored_state(self._check_fitted())}, buffer)
        atomic_write_bytes(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> Verifier:
        """A verifier written by :meth:`save`; refuses other formats, versions and shapes."""
        path = Path(path)
        blob, meta = load_model_file(path, "handsearch verifier file", FORMAT, VERSION, KIND)
        try:
            model = cls(width=int(meta["width"]), seed=int(meta.get("seed", 0)))
            if int(meta.get("size", SIZE)) != SIZE:
                raise ValueError(f"crop size {meta['size']}, this version reads {SIZE}")
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: verifier header is incomplete or wrong ({exc})") from None
        net = VerifierNet(model.width)
        try:
            net.load_state_dict(loaded_state(blob.get("state")))
        except (RuntimeError, KeyError, AttributeError, TypeError) as exc:
            reason = " ".join(str(exc).split())[:200]
            raise ValueError(f"{path}: weights do not fit the verifier network "
                             f"({reason})") from None  # fmt: skip
        model.net_ = net.eval()
        return model


def load_verifier(path: str | Path | None = None) -> Verifier:
    """The shipped verifier, or the one in ``path``; a missing file names how to make it."""
    file = Path(path) if path is not None else DEFAULT_VERIFIER
    if not file.is_file():
        hint = (f"train it with 'handsearch train verifier --out {file}'" if path is None
                else "check the path")  # fmt: skip
        raise FileNotFoundError(f"no verifier model at {file}; {hint}")
    return Verifier.load(file)

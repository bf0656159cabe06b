"""Shard files: frames stored as validated ``.npz`` arrays, and directories of shards.

A shard holds ``depth (N,H,W) float32`` mm, ``joints (N,21,3) float32`` mm,
``visible (N,21) bool``, ``parts (N,H,W) int8`` (-1 background, 21 forearm), ``camera (4,)``
float64 fx fy cx cy, and optionally ``shape (N,55) float32`` hand-shape records,
``params (N,26) float32`` kinematic parameters, and alternative labels of occluded
joints as ``alt_count (N,) int32`` (alternatives per frame, -1 = not computed) with
``alt_joints (M,21,3) float32`` mm, the frames' alternatives one after another
(``M`` the sum of the counts). Optional keys are additive, so the format version
stays 1: shards without them load as before (the field is ``None``), and a reader
that predates a key ignores it. A data set directory holds shards
``shard-00000.npz``, ... and ``dataset.json`` (frame counts, camera, how it was made).
Files are written to a temporary name and renamed, so none is ever half-written;
loading never unpickles.
"""

from __future__ import annotations

import errno
import io
import json
import os
import tempfile
import zipfile
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.camera import Camera
from handsearch.data.frame import Frame
from handsearch.hand.shape import SHAPE_VECTOR_SIZE, HandShape
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.hand.spheres import FOREARM_LABEL
from handsearch.safe_load import ArrayHeader, load_npz
from handsearch.scale import Backend

__all__ = [
    "CONVERT_RECIPE",
    "DATASET_FILE",
    "SYNTH_RECIPE",
    "ShardDataset",
    "ShardError",
    "atomic_write_bytes",
    "read_shard",
    "shard_bytes",
    "write_dataset_index",
    "write_resumable",
    "write_shard",
]

DATASET_FILE = "dataset.json"
FORMAT_NAME = "handsearch-shards"
FORMAT_VERSION = 1
#: Decoded shards a :class:`ShardDataset` keeps (the most recently read): a shard of
#: 100 frames of 320×240 decodes to about 38 MB.
CACHED_SHARDS = 4
#: The recipe files of the resumable writers, and the command that resumes each.
SYNTH_RECIPE = "synth.json"
CONVERT_RECIPE = "convert.json"
_RECIPES = {
    SYNTH_RECIPE: ("synthetic data set", "handsearch data synth"),
    CONVERT_RECIPE: ("converted data set", "handsearch data convert"),
}


class ShardError(ValueError):
    """A shard or data set directory is missing, corrupt or not in the expected format."""


# key -> (dtype, shape with N/H/W placeholders)
_SCHEMA: dict[str, tuple[np.dtype, tuple[str | int, ...]]] = {
    "depth": (np.dtype(np.float32), ("N", "H", "W")),
    "joints": (np.dtype(np.float32), ("N", NUM_JOINTS, 3)),
    "visible": (np.dtype(bool), ("N", NUM_JOINTS)),
    "parts": (np.dtype(np.int8), ("N", "H", "W")),
    "camera": (np.dtype(np.float64), (4,)),
    "shape": (np.dtype(np.float32), ("N", SHAPE_VECTOR_SIZE)),
    "params": (np.dtype(np.float32), ("N", 26)),
}
_REQUIRED = ("depth", "joints", "visible", "parts", "camera")
# Alternative labels: a variable number per frame, so they get their own check.
_ALT_KEYS = ("alt_count", "alt_joints")


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a rename.

    An error names ``path``, never the temporary file (which is removed).
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a directory, not a file", str(path))
    blocking = next((p for p in path.parents if p.exists()), None)
    if blocking is not None and not blocking.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"{blocking} is a file, not a directory", str(path))
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a finished file gets the usual mode
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise type(exc)(exc.errno, f"cannot write: {exc.strerror or exc}", str(path)) from exc
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise


#: The time stamp of every member of a shard's zip: a shard's bytes depend on its frames
#: only, not on when (or on which machine, through which backend) it was written.
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """``arrays`` as the bytes of a compressed ``.npz`` (what ``np.savez_compressed`` makes,
    with a fixed time stamp instead of the clock's, so equal arrays give equal bytes)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for key, value in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o600 << 16
            with archive.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
    return buffer.getvalue()


def shard_bytes(frames: Sequence[Frame], where: str | os.PathLike[str] = "shard") -> bytes:
    """Labelled frames (same camera) as the bytes of one compressed shard.

    The same frames give the same bytes, so a shard made by a worker and written by the
    driver equals one written in place. ``where`` names the shard in errors.
    """
    if not frames:
        raise ValueError(f"{where}: cannot write a shard with no frames")
    camera = frames[0].camera
    arrays: dict[str, np.ndarray] = {"camera": camera.to_array()}
    for i, frame in enumerate(frames):
        if frame.camera != camera:
            raise ValueError(f"{where}: frame {i} has a different camera than frame 0")
        for key in ("joints", "visible", "parts"):
            if getattr(frame, key) is None:
                raise ValueError(f"{where}: frame {i} has no {key}; shards store labelled frames")
    arrays["depth"] = np.stack([f.depth for f in frames]).astype(np.float32)
    arrays["joints"] = np.stack([f.joints for f in frames]).astype(np.float32)
    arrays["visible"] = np.stack([f.visible for f in frames]).astype(bool)
    arrays["parts"] = np.stack([f.parts for f in frames]).astype(np.int8)
    if all(f.shape is not None for f in frames):
        arrays["shape"] = np.stack([f.shape.to_vector() for f in frames])
    if all(f.params is not None for f in frames):
        arrays["params"] = np.stack([f.params for f in frames]).astype(np.float32)
    if any(f.alt_joints is not None for f in frames):
        alts = [f.alt_joints for f in frames if f.alt_joints is not None]
        arrays["alt_count"] = np.array(
            [-1 if f.alt_joints is None else len(f.alt_joints) for f in frames], dtype=np.int32
        )
        arrays["alt_joints"] = np.concatenate(alts).astype(np.float32)
    return _npz_bytes(arrays)


def write_shard(path: str | os.PathLike[str], frames: Sequence[Frame]) -> None:
    """Write labelled frames (same camera) to one compressed shard, atomically."""
    atomic_write_bytes(path, shard_bytes(frames, path))


def _check_layout(
    path: Path,
    headers: Mapping[str, ArrayHeader],
    frames: int | None = None,
    size: tuple[int, int] | None = None,
) -> None:
    """Refuse missing keys and wrong dtypes or shapes from the declared headers, before reading.

    ``frames`` and ``size`` (width, height) are what ``dataset.json`` says the shard
    holds; a shard that declares more (or other) is refused without allocating it.
    """
    missing = [k for k in _REQUIRED if k not in headers]
    if missing:
        raise ShardError(f"{path}: missing key(s) {', '.join(missing)}; a shard needs {_REQUIRED}")
    depth = headers["depth"].shape
    if len(depth) != 3:
        raise ShardError(f"{path}: key 'depth' must have shape (N, H, W), got {depth}")
    dims = {"N": depth[0], "H": depth[1], "W": depth[2]}
    if frames is not None and dims["N"] != frames:
        raise ShardError(f"{path}: has {dims['N']} frames, {DATASET_FILE} says {frames}")
    if size is not None and (dims["W"], dims["H"]) != size:
        raise ShardError(
            f"{path}: images are {dims['W']}x{dims['H']}, {DATASET_FILE} says {size[0]}x{size[1]}"
        )
    for key, header in headers.items():
        if key not in _SCHEMA:
            continue
        dtype, spec = _SCHEMA[key]
        if header.dtype != dtype:
            raise ShardError(f"{path}: key {key!r} has dtype {header.dtype}, expected {dtype}")
        expected = tuple(dims[s] if isinstance(s, str) else s for s in spec)
        if header.shape != expected:
            raise ShardError(f"{path}: key {key!r} has shape {header.shape}, expected {expected}")
    _check_alternatives_layout(path, headers, dims["N"])


def _check_alternatives_layout(path: Path, headers: Mapping[str, ArrayHeader], n: int) -> None:
    present = [k for k in _ALT_KEYS if k in headers]
    if not present:
        return
    if len(present) == 1:
        other = next(k for k in _ALT_KEYS if k not in headers)
        raise ShardError(f"{path}: key {present[0]!r} needs key {other!r} too")
    count, alt = headers["alt_count"], headers["alt_joints"]
    if count.dtype != np.int32:
        raise ShardError(f"{path}: key 'alt_count' has dtype {count.dtype}, expected int32")
    if count.shape != (n,):
        raise ShardError(f"{path}: key 'alt_count' has shape {count.shape}, expected ({n},)")
    if alt.dtype != np.float32:
        raise ShardError(f"{path}: key 'alt_joints' has dtype {alt.dtype}, expected float32")
    if len(alt.shape) != 3 or alt.shape[1:] != (NUM_JOINTS, 3):
        raise ShardError(
            f"{path}: key 'alt_joints' has shape {alt.shape}, expected (M, {NUM_JOINTS}, 3)"
        )


def _load_arrays(
    path: Path, frames: int | None = None, size: tuple[int, int] | None = None
) -> dict[str, np.ndarray]:
    if path.is_dir():
        raise ShardError(f"{path}: is a directory, expected a shard file")
    if not path.is_file():
        raise ShardError(f"{path}: shard file not found")
    return load_npz(
        path, ".npz shard", error=ShardError,
        check=lambda headers: _check_layout(path, headers, frames, size),
    )  # fmt: skip


def _validate(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Check the values of arrays whose layout :func:`_check_layout` has passed."""
    for key, arr in arrays.items():
        if key in _SCHEMA and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ShardError(f"{path}: key {key!r} contains NaN or inf")
    depth = arrays["depth"]
    n, h, w = depth.shape
    if np.any(depth < 0):
        raise ShardError(f"{path}: key 'depth' has negative values")
    parts = arrays["parts"]
    if parts.size and (parts.min() < -1 or parts.max() > FOREARM_LABEL):
        raise ShardError(f"{path}: key 'parts' has labels outside -1..{FOREARM_LABEL}")
    try:
        Camera.from_array(arrays["camera"], w, h)
    except ValueError as exc:
        raise ShardError(f"{path}: key 'camera' is not a valid camera: {exc}") from exc
    _validate_alternatives(path, arrays, n)


def _validate_alternatives(path: Path, arrays: dict[str, np.ndarray], n: int) -> None:
    if "alt_count" not in arrays:
        return
    count, alt = arrays["alt_count"], arrays["alt_joints"]
    if n and count.min() < -1:
        raise ShardError(f"{path}: key 'alt_count' has values below -1 (-1 = not computed)")
    total = int(np.maximum(count, 0).sum())
    if alt.shape != (total, NUM_JOINTS, 3):
        raise ShardError(
            f"{path}: key 'alt_joints' has shape {alt.shape}, expected ({total}, {NUM_JOINTS}, 3) "
            f"(the sum of 'alt_count')"
        )
    if not np.all(np.isfinite(alt)):
        raise ShardError(f"{path}: key 'alt_joints' contains NaN or inf")


def _split_alternatives(arrays: dict[str, np.ndarray]) -> list[np.ndarray | None]:
    n = arrays["depth"].shape[0]
    if "alt_count" not in arrays:
        return [None] * n
    count = arrays["alt_count"]
    ends = np.cumsum(np.maximum(count, 0))
    alt = arrays["alt_joints"]
    return [None if c < 0 else alt[e - c : e] for c, e in zip(count.tolist(), ends.tolist())]


def read_shard(
    path: str | os.PathLike[str],
    *,
    frames: int | None = None,
    size: tuple[int, int] | None = None,
) -> list[Frame]:
    """The frames of one shard, after checking every key's dtype, shape and values.

    ``frames`` and ``size`` (width, height), when given, are what the shard must hold;
    they are checked against the arrays' declared headers before anything is read.
    """
    path = Path(path)
    arrays = _load_arrays(path, frames, size)
    _validate(path, arrays)
    n, h, w = arrays["depth"].shape
    camera = Camera.from_array(arrays["camera"], w, h)
    alternatives = _split_alternatives(arrays)
    out = []
    for i in range(n):
        out.append(
            Frame(
                depth=arrays["depth"][i],
                camera=camera,
                joints=arrays["joints"][i],
                visible=arrays["visible"][i],
                parts=arrays["parts"][i],
                shape=HandShape.from_vector(arrays["shape"][i]) if "shape" in arrays else None,
                params=arrays["params"][i] if "params" in arrays else None,
                meta={"source": f"{path}[{i}]"},
                alt_joints=alternatives[i],
            )
        )
    return out


def write_dataset_index(
    directory: str | os.PathLike[str],
    shards: Sequence[tuple[str, int]],
    camera: Camera,
    info: dict[str, Any] | None = None,
) -> None:
    """Write ``dataset.json`` listing the shards (file name, frame count) of a directory."""
    index = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "frames": int(sum(n for _, n in shards)),
        "shards": [{"file": name, "frames": int(n)} for name, n in shards],
        "camera": [float(x) for x in camera.to_array()],
        "width": camera.width,
        "height": camera.height,
        "info": info or {},
    }
    data = (json.dumps(index, indent=2) + "\n").encode()
    atomic_write_bytes(Path(directory) / DATASET_FILE, data)


def _no_index(directory: Path) -> str:
    """Why ``directory`` has no index: an interrupted writer (and how to resume it), or nothing."""
    for recipe, (what, command) in _RECIPES.items():
        if (directory / recipe).is_file():
            written = len(list(directory.glob("shard-*.npz")))
            return (
                f"{directory}: no {DATASET_FILE}: an interrupted {what} ({recipe}, {written} "
                f"shard(s) written); '{command}' with the same options and --out {directory} "
                f"resumes it"
            )
    return (
        f"{directory}: no {DATASET_FILE}; not a handsearch shard directory "
        f"(make one with 'handsearch data synth')"
    )


def _plain_name(name: object) -> bool:
    """Whether a shard entry is a plain file name inside the directory (no path, no '..')."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and "/" not in name
        and "\\" not in name
        and "\0" not in name
    )


def _parse_shards(index_path: Path, entries: object) -> list[tuple[str, int]]:
    """The ``(file, frames)`` entries of an index, each a plain name with a count >= 0."""
    if not isinstance(entries, list):
        raise ShardError(
            f"{index_path}: field 'shards' must be a list, got {type(entries).__name__}"
        )
    shards: list[tuple[str, int]] = []
    for k, entry in enumerate(entries):
        if not isinstance(entry, dict) or "file" not in entry or "frames" not in entry:
            raise ShardError(
                f"{index_path}: shards[{k}] must be an object with 'file' and 'frames'"
            )
        name, count = entry["file"], entry["frames"]
        if not _plain_name(name):
            raise ShardError(
                f"{index_path}: shards[{k}] file {name!r} must be a plain file name inside "
                f"the directory (no path, no '..')"
            )
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise ShardError(
                f"{index_path}: shards[{k}] ({name}) frames must be an integer >= 0, got {count!r}"
            )
        if any(name == other for other, _ in shards):
            raise ShardError(f"{index_path}: shards[{k}] lists {name} a second time")
        shards.append((name, count))
    return shards


class ShardDataset:
    """A directory of shards read lazily: ``len``, indexing and iteration give `Frame`s."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        index_path = self.directory / DATASET_FILE
        if not self.directory.is_dir():
            raise ShardError(f"{self.directory}: not a directory")
        if not index_path.is_file():
            raise ShardError(_no_index(self.directory))
        try:
            index = json.loads(index_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ShardError(f"{index_path}: not valid JSON ({exc})") from exc
        if not isinstance(index, dict) or index.get("format") != FORMAT_NAME:
            raise ShardError(f"{index_path}: not a {FORMAT_NAME} index")
        if index.get("version") != FORMAT_VERSION:
            raise ShardError(
                f"{index_path}: format version {index.get('version')!r}, "
                f"this handsearch reads version {FORMAT_VERSION}"
            )
        if "shards" not in index:
            raise ShardError(f"{index_path}: malformed index (no field 'shards')")
        self._shards = _parse_shards(index_path, index["shards"])
        try:
            self.camera = Camera.from_array(index["camera"], index["width"], index["height"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ShardError(f"{index_path}: malformed index ({exc})") from exc
        info = index.get("info", {})
        if not isinstance(info, dict):
            raise ShardError(f"{index_path}: field 'info' must be an object")
        self.info: dict[str, Any] = dict(info)
        self._starts = np.cumsum([0] + [n for _, n in self._shards])
        self._cache: OrderedDict[int, list[Frame]] = OrderedDict()

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _shard(self, k: int) -> list[Frame]:
        """Shard ``k``'s frames, decoded once while it is among the last
        :data:`CACHED_SHARDS` read: random access over a few shards (an environment
        drawing its episodes from 200 frames, two shards of the test cache) would
        otherwise decompress a whole shard on almost every draw."""
        if k in self._cache:
            self._cache.move_to_end(k)
            return self._cache[k]
        name, count = self._shards[k]
        # the count and image size are checked against the headers before reading
        frames = read_shard(
            self.directory / name,
            frames=count,
            size=(self.camera.width, self.camera.height),
        )
        self._cache[k] = frames
        while len(self._cache) > CACHED_SHARDS:
            self._cache.popitem(last=False)
        return frames

    def __getitem__(self, index: int) -> Frame:
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"frame index {index} out of range for {n} frames in {self.directory}")
        index %= n
        k = int(np.searchsorted(self._starts, index, side="right") - 1)
        frame = self._shard(k)[index - self._starts[k]]
        frame.meta.setdefault("index", index)
        return frame

    def __iter__(self) -> Iterator[Frame]:
        for k in range(len(self._shards)):
            yield from self._shard(k)


def _describe_index(directory: Path) -> str:
    """A few words on the data set indexed in ``directory`` (for refusals)."""
    try:
        index = json.loads((directory / DATASET_FILE).read_text())
        info = index.get("info") or {}
        where = info.get("converted_from") or info.get("generator") or info.get("dataset")
        return f"{int(index['frames'])} frames" + (f" of {where}" if where else "")
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return "unreadable"


def _refuse_other_dataset(out: Path, recipe_file: str) -> None:
    """Refuse to write into ``out`` when it holds another data set than this writer's own.

    A directory with this writer's recipe file is its own (the recipe is compared
    next, so only the same settings resume). Any other writer's recipe, an index or
    shard files without the recipe belong to another data set, which writing would
    overwrite in part and orphan in part.
    """
    if not out.exists():
        return
    if not out.is_dir():
        raise ShardError(f"{out}: exists and is not a directory; choose another --out")
    for other, (what, _) in _RECIPES.items():
        if other != recipe_file and (out / other).exists():
            raise ShardError(
                f"{out}: holds a {what} ({other}); choose another --out or delete the directory"
            )
    if (out / recipe_file).is_file():
        return
    if (out / DATASET_FILE).exists():
        raise ShardError(
            f"{out}: holds another data set ({DATASET_FILE}: {_describe_index(out)}); "
            f"choose another --out or delete the directory"
        )
    shards = sorted(p.name for p in out.glob("shard-*.npz"))
    if shards:
        raise ShardError(
            f"{out}: holds shard files of another data set ({shards[0]}, {len(shards)} in all) "
            f"but no {recipe_file}; choose another --out or delete the directory"
        )


def write_resumable(
    out_dir: str | os.PathLike[str],
    total: int,
    make_frames: Callable[[int, int], Iterable[Frame]],
    *,
    recipe: dict[str, Any],
    recipe_file: str,
    camera: Camera,
    info: dict[str, Any],
    shard_size: int = 250,
    progress: Callable[[int], None] | None = None,
    backend: Backend | None = None,
    make_shard: Callable[[int, int], bytes] | None = None,
) -> ShardDataset:
    """Write ``total`` frames as shards in ``out_dir``, keeping the shards already written.

    ``make_frames(start, count)`` yields frames ``start .. start + count - 1``. The
    settings that made them (``recipe``) are kept in ``recipe_file`` and must match on
    a second run, which then keeps every whole shard with the right frame count and
    writes the rest (each shard is written atomically, so a shard on disk is whole).
    ``dataset.json`` is written last. ``progress(k)`` follows frames made or found.

    With a ``backend``, the missing shards are tasks ``make_shard(start, count)`` (a
    picklable function giving :func:`shard_bytes` of those frames) on its workers, and
    this process writes each shard as it comes back: the same bytes as ``make_frames``
    gives here, and no filesystem shared with the workers.
    """
    if backend is not None and make_shard is None:
        raise ValueError("write_resumable: a backend needs make_shard, the task that makes one")
    if shard_size < 1:
        raise ValueError(f"shard size must be >= 1, got {shard_size}")
    out = Path(out_dir)
    _refuse_other_dataset(out, recipe_file)
    out.mkdir(parents=True, exist_ok=True)
    recipe = json.loads(json.dumps(recipe))  # as it reads back from the file
    recipe_path = out / recipe_file
    if recipe_path.is_file():
        try:
            previous = json.loads(recipe_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            previous = None
        if previous != recipe:
            raise ShardError(
                f"{out}: holds a data set made with other settings ({recipe_file}); "
                f"choose another --out or delete the directory"
            )
    else:
        atomic_write_bytes(recipe_path, (json.dumps(recipe, indent=2) + "\n").encode())
    shards = [(f"shard-{k:05d}.npz", min(shard_size, total - start))
              for k, start in enumerate(range(0, total, shard_size))]  # fmt: skip
    missing = []  # (name, start, count) of the shards to make
    for k, (name, count) in enumerate(shards):
        path = out / name
        if path.is_file():
            try:  # a shard of another count or image size fails on its headers, unread
                if len(read_shard(path, frames=count, size=(camera.width, camera.height))) == count:
                    if progress:
                        progress(count)
                    continue
            except ShardError:
                pass  # corrupt or partial: write it again
        missing.append((name, k * shard_size, count))
    if backend is not None:
        tasks = [(start, count) for _, start, count in missing]
        for i, data in backend.map(make_shard, tasks):
            atomic_write_bytes(out / missing[i][0], data)
            if progress:
                progress(missing[i][2])
    else:
        for name, start, count in missing:
            batch = []
            for frame in make_frames(start, count):
                batch.append(frame)
                if progress:
                    progress(1)
            write_shard(out / name, batch)
    write_dataset_index(out, shards, camera, info)
    return ShardDataset(out)

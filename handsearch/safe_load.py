"""Reading model and data files without executing code or trusting their declared sizes.

Two kinds of file come from outside: ``.npz`` archives of plain arrays (shards, forests,
pose banks, grid cells) and torch ``.pt`` files (CNN, MDN and policy weights). Both are
read here, so that every loader refuses the same bad files with the same one-line,
file-naming errors:

- :func:`npz_headers` reads only the ``.npy`` headers of an archive (shape, dtype) and
  checks them against the archive's own sizes, so that a caller can compare the
  declared shapes with what it expects *before* anything is allocated (a header that
  declares a 7 TiB array fails here, not in ``MemoryError``);
- :func:`load_npz` then reads the arrays, never unpickling;
- :func:`load_torch` calls ``torch.load(weights_only=True)`` and turns its refusal of
  pickled objects into an error that says so, without repeating torch's advice to
  switch the safety off.
"""

from __future__ import annotations

import os
import pickle
import warnings
import zipfile
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib import format as npy_format

__all__ = [
    "ArrayHeader",
    "check_model_header",
    "load_model_file",
    "load_npz",
    "load_torch",
    "npz_headers",
]

#: Deflate expands at most about 1032:1; a member claiming more is not a real archive.
_MAX_DEFLATE_RATIO = 1100


@dataclass(frozen=True)
class ArrayHeader:
    """What a ``.npy`` member of an archive declares: its shape and dtype."""

    shape: tuple[int, ...]
    dtype: np.dtype

    @property
    def nbytes(self) -> int:
        """Bytes the array would take in memory."""
        return int(np.prod(self.shape, dtype=object)) * self.dtype.itemsize


def _check_file(path: Path, what: str, error: type[Exception]) -> None:
    if path.is_dir():
        raise error(f"{path}: is a directory, expected a {what}")
    if not path.is_file():
        raise error(f"{path}: {what} not found")


def _read_header(fh: Any) -> tuple[tuple[int, ...], np.dtype]:
    version = npy_format.read_magic(fh)
    if version == (1, 0):
        shape, _, dtype = npy_format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, _, dtype = npy_format.read_array_header_2_0(fh)
    else:
        raise ValueError(f"unsupported .npy format version {version}")
    return tuple(int(s) for s in shape), np.dtype(dtype)


def npz_headers(
    path: str | os.PathLike[str], what: str = ".npz file", *, error: type[Exception] = ValueError
) -> dict[str, ArrayHeader]:
    """The declared shape and dtype of every array of an ``.npz``, checked, nothing allocated.

    Refuses (with ``error``, naming the file and the array) a path that is not an
    ``.npz`` (zip) file, members that are not ``.npy`` arrays, object (pickled) arrays,
    and headers whose declared size disagrees with the size the archive stores.
    """
    path = Path(path)
    _check_file(path, what, error)
    if not zipfile.is_zipfile(path):
        with open(path, "rb") as fh:
            magic = fh.read(6)
        if magic.startswith(b"PK"):
            reason = "a truncated or corrupt .npz (zip) file"
        elif magic == b"\x93NUMPY":
            reason = "a single .npy array, not an .npz (zip) archive"
        else:
            reason = "not an .npz (zip) file"
        raise error(f"{path}: not a readable {what}: {reason}")
    headers: dict[str, ArrayHeader] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                key = info.filename.removesuffix(".npy")
                if key == info.filename:
                    raise error(f"{path}: member {info.filename!r} is not a .npy array")
                if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                    raise error(f"{path}: array {key!r} uses an unsupported zip compression")
                with archive.open(info) as fh:
                    try:
                        shape, dtype = _read_header(fh)
                    except ValueError as exc:
                        raise error(
                            f"{path}: not a readable {what}: array {key!r} has a corrupt .npy "
                            f"header ({exc})"
                        ) from None
                    start = fh.tell()
                header = ArrayHeader(shape, dtype)
                if dtype.hasobject:
                    raise error(
                        f"{path}: not a readable {what}: array {key!r} holds Python objects "
                        f"(pickled data), which are never loaded"
                    )
                stored = info.file_size - start
                ratio = 1 if info.compress_type == zipfile.ZIP_STORED else _MAX_DEFLATE_RATIO
                if header.nbytes != stored or info.file_size > ratio * info.compress_size + 1024:
                    raise error(
                        f"{path}: array {key!r} declares shape {shape} {dtype} "
                        f"({header.nbytes} bytes) but the file holds {max(stored, 0)} bytes of it; "
                        f"truncated or corrupt"
                    )
                headers[key] = header
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
        raise error(f"{path}: not a readable {what} (truncated or corrupt: {exc})") from exc
    return headers


def load_npz(
    path: str | os.PathLike[str],
    what: str = ".npz file",
    *,
    error: type[Exception] = ValueError,
    check: Callable[[Mapping[str, ArrayHeader]], None] | None = None,
) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` file, read without unpickling, after checking the headers.

    ``check(headers)`` may refuse the declared shapes and dtypes (by raising) before
    any array is read. Errors are ``error``, one line naming the file (and the array).
    """
    path = Path(path)
    headers = npz_headers(path, what, error=error)
    if check is not None:
        check(headers)
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for key in headers:
                with archive.open(f"{key}.npy") as fh:
                    arrays[key] = npy_format.read_array(fh, allow_pickle=False)
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as exc:
        raise error(f"{path}: not a readable {what} (truncated or corrupt: {exc})") from exc
    return arrays


def _first_sentence(exc: BaseException) -> str:
    """The exception's type and the first sentence of its message, on one line."""
    text = " ".join(str(exc).split()).split(". ")[0][:160]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def load_torch(path: str | os.PathLike[str], what: str) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU, with errors that name the file.

    A file holding pickled objects (which only code execution could restore) is
    refused, and the error says so; torch's advice to retry with ``weights_only=False``
    is not passed on. A missing file raises :class:`FileNotFoundError`; a truncated or
    corrupt one a one-line :class:`ValueError` ``not a readable <what>``.
    """
    import torch  # heavy: imported only by the loaders that need it

    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a directory, expected a {what}")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {what} not found")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if not magic:
        raise ValueError(f"{path}: not a readable {what}: the file is empty")
    if not (magic.startswith(b"PK") or magic.startswith(b"\x80")):  # a zip, or a legacy pickle
        raise ValueError(f"{path}: not a readable {what}: not a torch .pt file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about pickle protocols it meets
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights only load failed" in str(exc).lower():
            raise ValueError(
                f"{path}: refused: not a readable {what}: it holds pickled Python objects that "
                f"only executing code could load, and model files are loaded without running code"
            ) from None
        raise ValueError(f"{path}: not a readable {what} ({_first_sentence(exc)})") from None
    except Exception as exc:  # torch raises many types for truncated or corrupt files
        reason = _first_sentence(exc)
        if "weights_only" in reason:
            reason = type(exc).__name__
        raise ValueError(
            f"{path}: not a readable {what} (truncated or corrupt: {reason})"
        ) from None


def check_model_header(meta: object, where: str, fmt: str, version: int, kind: str) -> dict:
    """Refuse model metadata of another format, version or regressor kind, saying which."""
    label = fmt.removeprefix("handsearch-")
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise ValueError(f"{where}: not a handsearch {label} file")
    if meta.get("version") != version:
        raise ValueError(
            f"{where}: {label} format version {meta.get('version')}, expected {version}"
        )
    if meta.get("kind") != kind:
        raise ValueError(f"{where}: holds a {meta.get('kind')!r} model, not {kind!r}")
    return meta


def load_model_file(
    path: str | os.PathLike[str], what: str, fmt: str, version: int, kind: str
) -> tuple[dict, dict]:
    """A model file saved as ``{"meta": header, ...}`` by ``torch.save``: the whole blob
    and its header, read by :func:`load_torch` and checked by :func:`check_model_header`."""
    blob = load_torch(path, what)
    meta = blob.get("meta") if isinstance(blob, dict) else None
    return blob, check_model_header(meta, str(path), fmt, version, kind)

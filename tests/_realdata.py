"""The real ICVL/NYU labels and published predictions the tests use, unpacked on demand.

The files live xz-compressed in ``tests/data/real`` (see its README for their sources);
they are unpacked once per machine into a temporary folder, each written atomically and
checked against the SHA-256 sum the README lists, so parallel test workers can share it.
"""

from __future__ import annotations

import hashlib
import lzma
import os
import re
import tempfile
from functools import cache
from pathlib import Path

PACKED = Path(__file__).resolve().parent / "data" / "real"


def _sums() -> dict[str, str]:
    text = (PACKED / "README.md").read_text()
    return {name: digest for digest, name in re.findall(r"^([0-9a-f]{64})  (\S+)$", text, re.M)}


@cache
def real_data() -> Path:
    """A folder with ``icvl/`` and ``nyu/`` holding the unpacked text files."""
    sums = _sums()
    key = hashlib.sha256("".join(sorted(sums.values())).encode()).hexdigest()[:12]
    root = Path(tempfile.gettempdir()) / f"handsearch-test-data-{key}"
    for name, digest in sums.items():
        target = root / name
        if target.is_file() and hashlib.sha256(target.read_bytes()).hexdigest() == digest:
            continue
        data = lzma.decompress((PACKED / f"{name}.xz").read_bytes())
        if hashlib.sha256(data).hexdigest() != digest:
            raise RuntimeError(f"{PACKED / name}.xz does not unpack to the file the README lists")
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.")
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, target)
    return root


ICVL = real_data() / "icvl"
NYU = real_data() / "nyu"
ICVL_GT = ICVL / "icvl_test_groundtruth_label.txt"
NYU_GT = NYU / "nyu_test_groundtruth_label.txt"

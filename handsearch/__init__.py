"""handsearch: 3D hand pose estimation from depth images, framed as search.

The product's top-level folders ``optimizers/`` and ``envs/`` are the sub-packages
``handsearch.optimizers`` and ``handsearch.envs`` (a ``package-dir`` mapping in
``pyproject.toml``, see ``docs/design.md``). An installed package (``pip install -e .``,
``make setup``) resolves them through that mapping; in a source checkout that is not
installed, :class:`_CheckoutFinder` resolves the same two names from the folders
beside this one, and only when nothing else does.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path

__version__ = "0.1.0"

#: Sub-packages that live in top-level folders of the repository, by folder.
MAPPED_SUBPACKAGES = {"handsearch.optimizers": "optimizers", "handsearch.envs": "envs"}


class _CheckoutFinder:
    """Find ``handsearch.optimizers`` / ``handsearch.envs`` in an uninstalled source checkout."""

    root = Path(__file__).resolve().parent.parent

    @classmethod
    def find_spec(cls, fullname: str, path: object = None, target: object = None):
        folder = MAPPED_SUBPACKAGES.get(fullname)
        if folder is None:
            return None
        init = cls.root / folder / "__init__.py"
        if not (init.is_file() and (cls.root / "pyproject.toml").is_file()):
            raise ModuleNotFoundError(
                f"{fullname} is the folder {folder}/ of the handsearch repository, mapped at "
                f"install time: install the package (pip install -e . or make setup)",
                name=fullname,
            )
        return importlib.util.spec_from_file_location(
            fullname, init, submodule_search_locations=[str(init.parent)]
        )


if not any(isinstance(f, type) and f.__name__ == "_CheckoutFinder" for f in sys.meta_path):
    sys.meta_path.append(_CheckoutFinder)  # last: an installed mapping always wins

"""Optional dependencies of campaigns and tuning, imported on demand with an install hint."""

from __future__ import annotations

import importlib
from types import ModuleType

#: module -> extra of ``cdpr-damping`` that brings it.
EXTRAS: dict[str, str] = {
    "pandas": "campaign",
    "pyarrow": "campaign",
    "tqdm": "campaign",
    "distributed": "dask",
    "dask": "dask",
    "optuna": "tune",
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message says which extra brings it."""


def require(module: str) -> ModuleType:
    """Import ``module`` or explain which extra to install.

    Parameters
    ----------
    module : str
        Module name, a key of :data:`EXTRAS`.

    Returns
    -------
    module

    Raises
    ------
    MissingExtraError
        With the ``pip install`` command that brings it.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        extra = EXTRAS.get(module, "all")
        package = module
        raise MissingExtraError(
            f"{module} is needed for this command but is not installed: "
            f'pip install "cdpr-damping[{extra}]"  (or: pip install {package})') from exc

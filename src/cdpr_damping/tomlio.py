"""The one TOML reading toolkit of robot, scenario and campaign files.

* :func:`read_toml`: a shipped name or a path to parsed data, with the source string used in
  every error message and the directory that relative paths inside the file are resolved
  against;
* :func:`located`: a context in which a :class:`~cdpr_damping.errors.SettingsError` becomes a
  :class:`~cdpr_damping.errors.FileError` naming the file (and the table the field is in);
* :func:`shipped_names`: the files shipped in one of the package's data directories.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from .errors import FileError, NotFoundError, SettingsError

__all__ = ["TomlFile", "data_dir", "located", "read_toml", "shipped_names"]


def data_dir(kind: str) -> Traversable:
    """The package's directory of shipped ``kind`` files (``"robots"``, ``"scenarios"``).

    Parameters
    ----------
    kind : str
        Plural name of the directory under ``cdpr_damping/data``.

    Returns
    -------
    Traversable
    """
    return resources.files("cdpr_damping") / "data" / kind


def shipped_names(kind: str) -> list[str]:
    """Names (file stems) of the shipped ``kind`` files, sorted.

    Parameters
    ----------
    kind : str
        ``"robots"`` or ``"scenarios"``.

    Returns
    -------
    list of str
    """
    return sorted(p.name.removesuffix(".toml") for p in data_dir(kind).iterdir()
                  if p.name.endswith(".toml"))


@dataclass(frozen=True)
class TomlFile:
    """A parsed TOML file.

    Attributes
    ----------
    data : dict
        The parsed document.
    source : str
        The path, or ``"NAME.toml (shipped)"``; used in error messages.
    base_dir : Path or None
        Directory against which relative paths in the file resolve (``None`` for shipped
        files, whose references are shipped names).
    """

    data: dict[str, Any]
    source: str
    base_dir: Path | None


def read_toml(name_or_path: str | Path, kind: str, error: type[FileError],
              base_dir: Path | None = None) -> TomlFile:
    """Read a shipped ``kind`` file by name, or a TOML file by path.

    Parameters
    ----------
    name_or_path : str or Path
        A shipped name (``"planar-3c4t"``), or a path (anything ending in ``.toml`` or
        containing a path separator, or an existing file).
    kind : str
        Data directory of the shipped files (``"robots"``, ``"scenarios"``).
    error : type
        The :class:`FileError` subclass of this kind of file (its ``KIND`` names it).
    base_dir : Path, optional
        Directory a relative path is resolved against (the referring file's directory).

    Returns
    -------
    TomlFile

    Raises
    ------
    NotFoundError
        Unknown shipped name (the shipped ones are listed), missing path, or a directory.
    FileError
        TOML syntax error (field ``"<syntax>"``) or an unreadable file.
    """
    what = error.KIND
    text_name = str(name_or_path)
    path = Path(name_or_path)
    looks_like_path = (path.suffix == ".toml" or "/" in text_name or "\\" in text_name
                       or path.exists())
    if looks_like_path:
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        if not path.exists():
            raise NotFoundError(f"{what} file {path} does not exist")
        if not path.is_file():
            raise NotFoundError(f"{what} file {path} is not a file (a directory?)")
        source = str(path)
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise error(source, "<file>", f"cannot be read: {exc}") from exc
        base: Path | None = path.parent
    else:
        candidate = data_dir(kind) / f"{text_name}.toml"
        if not candidate.is_file():
            raise NotFoundError(f"unknown {what} {text_name!r}; shipped {kind}: "
                                f"{', '.join(shipped_names(kind))}; or give a path to a "
                                ".toml file")
        text, source, base = candidate.read_text(), f"{text_name}.toml (shipped)", None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(source, "<syntax>", str(exc)) from exc
    return TomlFile(data, source, base)


@contextmanager
def located(source: str, error: type[FileError], prefix: str = "") -> Iterator[None]:
    """Turn a :class:`SettingsError` raised inside into a ``error`` naming ``source``.

    Parameters
    ----------
    source : str
        The file, as in :attr:`TomlFile.source`.
    error : type
        The :class:`FileError` subclass to raise.
    prefix : str
        Dotted path of the table the checked fields are in (``"controllers[2]"``).

    Yields
    ------
    None
    """
    try:
        yield
    except FileError:
        raise
    except SettingsError as err:
        raise error.from_settings(err, source, prefix) from err

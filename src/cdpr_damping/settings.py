"""Settings: frozen dataclasses validated once, and the field checks they are built from.

Every configurable part of the package (controllers, sensor, estimator, valves, tank, plant
changes, simulation) has one settings dataclass that is the single definition of its field
names, defaults, units and validation rules. The rules run in ``__post_init__``, so a settings
object that exists is valid; files (robot, scenario, campaign) map their tables onto these
classes field by field (:meth:`Settings.from_dict`) and only add the file name to the error.

The check functions below take the value and the field name, return the value normalised
(floats, read-only numpy arrays) and raise :class:`~cdpr_damping.errors.SettingsError` naming
the field and the value otherwise.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from typing import Any, Self

import numpy as np

from .errors import SettingsError

__all__ = [
    "NONE_SPELLING",
    "STD_MAX",
    "Settings",
    "boolean",
    "choice",
    "integer",
    "matrix",
    "number",
    "sized",
    "std",
    "table",
    "table_of",
    "vector",
]


#: Largest standard deviation a noise setting accepts, in SI units (m, rad, m/s, N, ...): far
#: above any sensor or disturbance (a value this large is a unit mistake), and far enough
#: below the float range that its square, a covariance, stays finite. (Whether a steady
#: Kalman gain exists depends on the ratio of the noises, not on their size: the scenario
#: checks that by building the filter.)
STD_MAX = 1e6


def std(value: Any, field: str, *, vector_ok: bool = True) -> np.ndarray | float:
    """A noise standard deviation (or one per axis): finite, in ``[0, STD_MAX]``.

    Parameters
    ----------
    value : object
        The value to check.
    field : str
        Field name for the error message.
    vector_ok : bool
        Accept a list (one std per axis) as well as one number.

    Returns
    -------
    ndarray or float
        A read-only array (0-d for one number) if ``vector_ok``, else a float.
    """
    if vector_ok:
        return vector(value, field, scalar=True, low=0.0, high=STD_MAX)
    return number(value, field, low=0.0, high=STD_MAX)


def is_number(v: Any) -> bool:
    """Whether ``v`` is a real number (a bool is not)."""
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def number(value: Any, field: str, *, low: float | None = None, high: float | None = None,
           low_open: bool = False, high_open: bool = False, finite: bool = True) -> float:
    """A real number within ``[low, high]`` (``low_open`` / ``high_open``: strict bounds).

    Parameters
    ----------
    value : object
        The value to check.
    field : str
        Field name for the error message.
    low, high : float, optional
        Bounds (``None``: unbounded).
    low_open, high_open : bool
        Whether the bounds are strict.
    finite : bool
        Refuse ``inf`` and ``nan`` (default).

    Returns
    -------
    float
    """
    if not is_number(value):
        raise SettingsError(field, "must be a number", value)
    v = float(value)
    if math.isnan(v) or (finite and math.isinf(v)):
        raise SettingsError(field, "must be a finite number", value)
    if low is not None and (v <= low if low_open else v < low):
        raise SettingsError(field, f"must be {'>' if low_open else '>='} {low:g}", value)
    if high is not None and (v >= high if high_open else v > high):
        raise SettingsError(field, f"must be {'<' if high_open else '<='} {high:g}", value)
    return v


def integer(value: Any, field: str, *, low: int | None = None, high: int | None = None) -> int:
    """An integer within ``[low, high]``.

    Parameters
    ----------
    value : object
        The value to check (a float with an integral value is refused: say what you mean).
    field : str
        Field name for the error message.
    low, high : int, optional
        Inclusive bounds.

    Returns
    -------
    int
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise SettingsError(field, "must be an integer", value)
    v = int(value)
    if low is not None and v < low:
        raise SettingsError(field, f"must be an integer >= {low}", value)
    if high is not None and v > high:
        raise SettingsError(field, f"must be an integer <= {high}", value)
    return v


def boolean(value: Any, field: str) -> bool:
    """``True`` or ``False`` (no 0/1, no strings).

    Parameters
    ----------
    value : object
        The value to check.
    field : str
        Field name for the error message.

    Returns
    -------
    bool
    """
    if not isinstance(value, bool | np.bool_):
        raise SettingsError(field, "must be true or false", value)
    return bool(value)


def choice(value: Any, field: str, choices: Iterable[str]) -> str:
    """One of ``choices`` (exact, case-sensitive strings).

    Parameters
    ----------
    value : object
        The value to check.
    field : str
        Field name for the error message.
    choices : iterable of str
        The accepted values.

    Returns
    -------
    str
    """
    options = list(choices)
    if not isinstance(value, str) or value not in options:
        raise SettingsError(field, "must be one of " + ", ".join(repr(c) for c in options),
                            value)
    return value


def table(value: Any, field: str) -> dict[str, Any]:
    """A mapping (a TOML table).

    Parameters
    ----------
    value : object
        The value to check.
    field : str
        Field name for the error message.

    Returns
    -------
    dict
    """
    if not isinstance(value, Mapping):
        raise SettingsError(field, "must be a table", value)
    return dict(value)


def table_of(value: Any, allowed: Iterable[str], field: str = "", *,
             what: str = "key") -> dict[str, Any]:
    """A mapping whose keys are all in ``allowed`` (a TOML table of a known schema).

    Parameters
    ----------
    value : object
        The value to check.
    allowed : iterable of str
        The accepted keys (listed in the error).
    field : str
        Dotted path of the table, prefixed to the key in the error ("" at the top level).
    what : str
        What a key is called in the error ("key", "setting of a PWM controller", ...).

    Returns
    -------
    dict
    """
    out = table(value, field)
    allowed = sorted(allowed)
    for key in out:
        if key not in allowed:
            raise SettingsError(f"{field}.{key}" if field else key,
                                f"unknown {what}; allowed: " + ", ".join(allowed))
    return out


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def vector(value: Any, field: str, size: int | None = None, *, scalar: bool = False,
           low: float | None = None, low_open: bool = False, high: float | None = None,
           nonempty: bool = True) -> np.ndarray:
    """A vector of finite numbers (a list or a 1-D array), each within ``[low, high]``.

    Parameters
    ----------
    value : object
        The value to check.
    field : str
        Field name for the error message.
    size : int, optional
        Required length (``None``: any).
    scalar : bool
        Also accept one number (returned as a 0-d array; broadcast it with :func:`sized`).
    low : float, optional
        Lower bound of every entry.
    low_open : bool
        Whether the lower bound is strict.
    high : float, optional
        Upper bound of every entry.
    nonempty : bool
        Refuse an empty list (default).

    Returns
    -------
    ndarray
        Read-only float array, shape ``(size,)`` (or ``()`` for an accepted scalar).
    """
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if scalar and is_number(value):
        v = number(value, field, low=low, low_open=low_open, high=high)
        return _frozen(np.asarray(v))
    what = f"a list of {size} numbers" if size is not None else "a list of numbers"
    if scalar:
        what += " or one number"
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or not all(is_number(v) for v in value):
        raise SettingsError(field, f"must be {what}", value)
    if (size is not None and len(value) != size) or (nonempty and not value):
        raise SettingsError(field, f"must be {what}", value)
    for i, v in enumerate(value):
        number(v, f"{field}[{i}]", low=low, low_open=low_open, high=high)
    return _frozen(np.asarray(value, dtype=float))


def sized(value: np.ndarray | float, n: int, field: str) -> np.ndarray:
    """Broadcast a scalar setting to ``(n,)``, or check that a vector has ``n`` entries.

    Parameters
    ----------
    value : ndarray or float
        A scalar or a vector (as returned by :func:`vector`).
    n : int
        The size the robot needs.
    field : str
        Field name for the error message.

    Returns
    -------
    ndarray, shape (n,)
    """
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise SettingsError(field, f"must have {n} entries for this robot (or be one number)",
                            a.tolist())
    return np.array(a)


def matrix(value: Any, field: str, *, diagonal: bool = True, definite: str | None = None,
           symmetric: bool = False) -> np.ndarray:
    """A square matrix of finite numbers, or (``diagonal``) the vector of its diagonal.

    Parameters
    ----------
    value : object
        A list of rows, or a list of numbers (the diagonal).
    field : str
        Field name for the error message.
    diagonal : bool
        Accept a vector as the diagonal (returned as the full matrix).
    definite : {None, "psd", "pd"}
        Require the symmetric part to be positive semidefinite / definite.
    symmetric : bool
        Require symmetry (relative tolerance 1e-9).

    Returns
    -------
    ndarray, shape (n, n)
        Read-only.
    """
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, list | tuple) and value and all(is_number(v) for v in value):
        if not diagonal:
            raise SettingsError(field, "must be a square matrix (a list of rows)", value)
        M = np.diag(vector(value, field))
    else:
        ok = (isinstance(value, list | tuple) and value
              and all(isinstance(r, list | tuple) and len(r) == len(value)
                      and all(is_number(x) for x in r) for r in value))
        if not ok:
            what = "a list of numbers (the diagonal) or a square matrix" if diagonal \
                else "a square matrix (a list of rows)"
            raise SettingsError(field, f"must be {what}", value)
        M = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(M)):
            raise SettingsError(field, "must hold finite numbers", value)
    scale = max(1.0, float(np.max(np.abs(M))))
    if symmetric and np.max(np.abs(M - M.T)) > 1e-9 * scale:
        raise SettingsError(field, "must be symmetric", M.tolist())
    if definite is not None:
        ev = np.linalg.eigvalsh(0.5 * (M + M.T))
        if definite == "pd" and ev.min() <= 1e-12 * scale:
            raise SettingsError(field, "must be positive definite (every eigenvalue > 0; "
                                f"smallest {ev.min():.3g})", M.tolist())
        if definite == "psd" and ev.min() < -1e-9 * scale:
            raise SettingsError(field, "must be positive semidefinite (smallest eigenvalue "
                                f"{ev.min():.3g})", M.tolist())
    return _frozen(M)


def _plain(v: Any) -> Any:
    """JSON-friendly copy of a settings value."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, Settings):
        return v.to_dict()
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, np.generic):
        return v.item()
    return v


#: How a TOML file says "no value" for an optional setting (``None`` in Python), which TOML
#: cannot write: ``regulator = "none"`` (or ``regulator = false``).
NONE_SPELLING = "none"


def _optional_fields(cls: type) -> frozenset[str]:
    """The fields of a settings class that accept ``None`` (annotated ``X | None``)."""
    cached = cls.__dict__.get("_optional_cache")
    if cached is not None:
        return cached
    import types
    import typing

    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # noqa: BLE001 - an annotation that cannot be evaluated here
        hints = {}
    out = set()
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        hint = hints.get(f.name)
        args = typing.get_args(hint) if hint is not None else ()
        if (isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union) \
                and type(None) in args and bool not in args:
            out.add(f.name)
        elif (hint is None or hint is typing.Any) and f.default is None:
            out.add(f.name)
    result = frozenset(out)
    cls._optional_cache = result  # type: ignore[attr-defined]
    return result


def _from_toml(cls: type, data: dict[str, Any]) -> dict[str, Any]:
    """A table's values with the TOML spellings of ``None`` (``"none"``, ``false``) mapped
    back, for the optional fields of ``cls``."""
    optional = _optional_fields(cls)
    return {k: None if k in optional and (v is False or (isinstance(v, str)
                                                         and v.lower() == NONE_SPELLING))
            else v for k, v in data.items()}


def _toml_plain(v: Any) -> Any:
    """A settings value as TOML can write it (``None`` as :data:`NONE_SPELLING`)."""
    if v is None:
        return NONE_SPELLING
    if isinstance(v, Settings):
        return v.to_table()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, tuple | list):
        return [_toml_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _toml_plain(x) for k, x in v.items()}
    if isinstance(v, np.generic):
        return v.item()
    return v


class Settings:
    """Mixin of the frozen settings dataclasses: mapping from a table, JSON out, replace.

    Subclasses are ``@dataclass(frozen=True, eq=False)`` and validate in ``__post_init__``
    with the check functions of this module (use ``object.__setattr__`` to store the
    normalised value). An optional field (annotated ``X | None``) is written ``"none"`` (or
    ``false``) in a file, since TOML has no null.
    """

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The field names a table may give, in declaration order.

        Returns
        -------
        tuple of str
        """
        return tuple(f.name for f in dataclasses.fields(cls) if f.init)  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, **extra: Any) -> Self:
        """Build from a mapping of field names to values (e.g. a TOML table).

        Parameters
        ----------
        data : mapping or None
            Field values; unknown keys are refused with the accepted ones listed.
        **extra
            Further field values that the mapping cannot give (set by the caller).

        Returns
        -------
        Settings
            A validated instance.

        Raises
        ------
        SettingsError
            Naming the unknown or invalid field.
        """
        data = _from_toml(cls, table_of({} if data is None else data, cls.keys()))
        return cls(**{**data, **extra})

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-friendly dict (arrays become lists).

        Returns
        -------
        dict
        """
        return {f.name: _plain(getattr(self, f.name))
                for f in dataclasses.fields(self)}  # type: ignore[arg-type]

    def to_table(self) -> dict[str, Any]:
        """The fields as a TOML table (what :meth:`from_dict` reads back to an equal object).

        Returns
        -------
        dict
            Like :meth:`to_dict`, with ``None`` written ``"none"``.
        """
        return {f.name: _toml_plain(getattr(self, f.name))
                for f in dataclasses.fields(self) if f.init}  # type: ignore[arg-type]

    def replace(self, **changes: Any) -> Self:
        """A validated copy with some fields changed.

        Parameters
        ----------
        **changes
            New field values.

        Returns
        -------
        Settings
        """
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

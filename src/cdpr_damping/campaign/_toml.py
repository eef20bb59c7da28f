"""A small TOML writer for the files this package reads back (scenarios, campaigns).

Handles what those files hold: strings, booleans, integers, finite floats, (nested) lists of
them inline, tables and arrays of tables. Output is checked by parsing it back.
"""

from __future__ import annotations

import json
import math
import tomllib
from typing import Any

__all__ = ["dumps"]


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"TOML files of this package hold finite numbers, got {v}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML: {v!r}")


def _key(k: str) -> str:
    bare = k and all(c.isalnum() or c in "_-" for c in k)
    return k if bare else json.dumps(k)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _body(data: dict[str, Any], prefix: str) -> list[str]:
    lines = [f"{_key(k)} = {_value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and not _is_table_array(v)]
    for k, v in data.items():
        name = f"{prefix}{_key(k)}"
        if isinstance(v, dict):
            lines += ["", f"[{name}]", *_body(v, name + ".")]
        elif _is_table_array(v):
            for item in v:
                lines += ["", f"[[{name}]]", *_body(item, name + ".")]
    return lines


def dumps(data: dict[str, Any]) -> str:
    """``data`` as TOML text (parsed back and compared before it is returned).

    Parameters
    ----------
    data : dict

    Returns
    -------
    str
    """
    text = "\n".join(_body(data, "")).lstrip("\n") + "\n"
    if tomllib.loads(text) != json.loads(json.dumps(data)):  # pragma: no cover - a bug
        raise ValueError("the TOML writer lost information")
    return text

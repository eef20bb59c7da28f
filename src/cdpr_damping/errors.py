"""The package's exceptions: one base class, so that callers (and the CLI) catch one thing.

* :class:`CdprError` is the base of every error the package raises on purpose: bad input, a
  physically impossible robot, a controller that cannot work on a robot.
* :class:`SettingsError` names the field and the value of a settings object that is wrong;
  a file loader turns it into a :class:`FileError`, which also names the file.
* :class:`ModelError` is a robot or model that loads but cannot be (a slack equilibrium, a
  thruster layout that cannot push in a direction a controller needs, ...).

All of them are also :class:`ValueError` (they are about values), so code written against
plain ``ValueError`` keeps working.
"""

from __future__ import annotations

from typing import Any

__all__ = ["CdprError", "FileError", "ModelError", "NotFoundError", "SettingsError"]

#: Marker for "no value to show" in an error message (``None`` is a legitimate value).
NO_VALUE: Any = object()


class CdprError(Exception):
    """Base class of the errors the package raises on purpose (the CLI prints their text)."""


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 200 else text[:197] + "..."


class SettingsError(CdprError, ValueError):
    """A setting is invalid.

    Parameters
    ----------
    field : str
        Dotted name of the field (``"Q"``, ``"controllers[2].time_limit"``).
    problem : str
        What is wrong, as a phrase (``"must be positive"``).
    value : object, optional
        The offending value, shown in the message.
    """

    def __init__(self, field: str, problem: str, value: Any = NO_VALUE):
        self.field = field
        self.problem = problem
        self.value = value
        msg = f"field '{field}': {problem}" if field else problem
        if value is not NO_VALUE:
            msg += f" (got {_shown(value)})"
        super().__init__(msg)

    def within(self, prefix: str) -> SettingsError:
        """The same error with its field name prefixed (``prefix.field``).

        Parameters
        ----------
        prefix : str
            Dotted path of the table the field is in (``"controllers[2]"``); empty: none.

        Returns
        -------
        SettingsError
            A new error; this one is unchanged.
        """
        field = f"{prefix}.{self.field}" if prefix and self.field else (prefix or self.field)
        return SettingsError(field, self.problem, self.value)


class FileError(SettingsError):
    """A file (robot, scenario, campaign) is invalid; names the file, the field and the value.

    Parameters
    ----------
    source : str
        The file (path, or ``"name.toml (shipped)"``).
    field : str
        Dotted name of the field, or ``"<syntax>"`` / ``"<file>"``.
    problem : str
        What is wrong.
    value : object, optional
        The offending value.
    kind : str, optional
        What the file describes (``"robot"``, ``"scenario"``, ``"campaign"``); default the
        class's :attr:`KIND`.
    """

    #: What files of this class describe (subclasses set it).
    KIND = "input"

    def __init__(self, source: str, field: str, problem: str, value: Any = NO_VALUE,
                 kind: str | None = None):
        self.source = source
        self.kind = kind = kind or self.KIND
        SettingsError.__init__(self, field, problem, value)
        self.args = (f"{kind} file {source}: {self.args[0]}",)

    def __str__(self) -> str:
        return str(self.args[0])

    @classmethod
    def from_settings(cls, err: SettingsError, source: str, prefix: str = "") -> FileError:
        """A :class:`SettingsError` located in a file, its field prefixed by ``prefix``.

        Parameters
        ----------
        err : SettingsError
            The error of a settings check.
        source : str
            The file.
        prefix : str
            Dotted path of the table the field is in.

        Returns
        -------
        FileError
        """
        inner = err.within(prefix)
        return cls(source, inner.field, inner.problem, inner.value)


class ModelError(CdprError, ValueError):
    """A robot or model that cannot be used as asked (physically impossible, uncontrollable)."""


class NotFoundError(CdprError, ValueError):
    """A named input (shipped robot, scenario, file path) does not exist or is not a file."""

"""The error a scenario file or dictionary raises: it names the file, the key path and the line."""

from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario file or dictionary that cannot be loaded.

    Attributes
    ----------
    file : str or None
        The file (or the ``source`` label of :func:`scenario_from_dict`).
    field : str or None
        Key path of the offending entry, e.g. ``"teams[1].hard_radius"``.
    line : int or None
        1-based line in the file where the key was found, if it was.
    reason : str
        The message without the location.
    """

    def __init__(self, reason: str, *, file: str | None = None, field: str | None = None, line: int | None = None):
        self.reason, self.file, self.field, self.line = reason, file, field, line
        location = ""
        if file is not None:
            location = f"{file}, line {line}: " if line is not None else f"{file}: "
        super().__init__(location + reason)

    def __reduce__(self):
        return _rebuild_error, (type(self), self.reason, self.file, self.field, self.line)


class ScenarioTypeError(ScenarioError, TypeError):
    """A :class:`ScenarioError` for a value of the wrong type (also a ``TypeError``)."""


def _rebuild_error(cls, reason, file, field, line):
    return cls(reason, file=file, field=field, line=line)


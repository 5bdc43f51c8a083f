"""The one input-error type of trunkplan (ARCHITECTURE.md §4).

Every bad robot file, scene file, plan document, posture list, request part or command-line
option surfaces as an :class:`InputError` carrying three attributes that callers read
directly (the service maps them to problem+json, the CLI prints them):

``source``  the file, request part or option the bad input came from (``octarm-vi.yaml``,
            ``scene``, ``--posture``)
``field``   the dotted path of the bad field inside it (``sections[0].dead_lenght``), or ``""``
            when the whole input is bad (unreadable, not YAML)
``problem`` what is wrong, in words a user can act on
"""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad input from a user: ``str(exc)`` reads ``SOURCE: FIELD: PROBLEM``.

    It derives from :class:`ValueError` (it *is* a bad value), but callers catch it by its own
    type: a plain ``ValueError`` elsewhere is a bug, not bad input.
    """

    def __init__(self, source: str | Path | None, field: str | None, problem: str) -> None:
        self.source = str(source) if source is not None else "<input>"
        self.field = field or ""
        self.problem = problem
        where = f"{self.source}: {self.field}: " if self.field else f"{self.source}: "
        super().__init__(where + problem)

    def __reduce__(self):  # survive pickling across the service's worker processes
        return (type(self), (self.source, self.field, self.problem))

    def within(self, source: str | Path | None = None, prefix: str = "") -> InputError:
        """The same error reported against another ``source`` and/or under the field ``prefix``."""
        return InputError(self.source if source is None else source, join_field(prefix, self.field), self.problem)


class FieldError(ValueError):
    """Raised in a schema's model validator about one of its fields: the error is then reported
    at ``field`` under the model's own place (``queries[0].goal``), not at the model itself."""

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        super().__init__(problem)


def join_field(prefix: str, field: str) -> str:
    """``("robot", "sections[0].radius")`` -> ``"robot.sections[0].radius"``; an index joins without a dot."""
    if not prefix:
        return field
    if not field:
        return prefix
    return prefix + (field if field.startswith("[") else "." + field)

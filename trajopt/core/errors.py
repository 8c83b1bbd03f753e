"""The exception tree of trajopt.

``TrajoptError`` is the root; every error the library raises on purpose derives from it,
so a caller (and the CLI) can tell a user mistake from a bug.
"""

from __future__ import annotations

from pathlib import Path


class TrajoptError(Exception):
    """Root of all trajopt errors."""


class ProblemError(TrajoptError):
    """A problem file (or a ``Problem`` built in Python) is invalid.

    Parameters
    ----------
    message
        What is wrong, in one sentence.
    file
        The problem file, when there is one.
    field
        Dotted path of the offending field, e.g. ``"agents[3].start"``.
    fix
        What the user should do instead.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | Path | None = None,
        field: str | None = None,
        fix: str | None = None,
    ) -> None:
        self.message = message
        self.file = str(file) if file is not None else None
        self.field = field
        self.fix = fix
        super().__init__(self.__str__())

    def located(self, file: str | Path | None) -> ProblemError:
        """This error, naming ``file`` when it does not name one yet (errors raised deep in
        a planner know the field, the caller knows the file)."""
        if self.file is not None or file is None:
            return self
        return ProblemError(self.message, file=file, field=self.field, fix=self.fix)

    def __str__(self) -> str:
        where = self.file or "<problem>"
        if self.field:
            where += f": field '{self.field}'"
        text = f"{where}: {self.message}"
        if self.fix:
            text += f" (fix: {self.fix})"
        return text


class SolverNotFound(TrajoptError):
    """A solver backend or a method name is unknown or not installed."""


class SolverError(TrajoptError):
    """A solver failed in a way that is not a legitimate outcome (infeasible etc.)."""

"""Error types.

Every data error names the file, the field or column, the row and what was expected.
"""

from __future__ import annotations


class CpasError(Exception):
    """Base class of every error cpasjax raises on purpose."""


class DataError(CpasError, ValueError):
    """Bad input data.

    The message has the form ``<file>: <field> [row N]: <problem>; expected <what>``. ``row`` is the
    1-based line number in the file (header = line 1) for CSV files, or ``None`` where it does not
    apply (JSON keys).
    """

    def __init__(
        self,
        file: str,
        field: str | None,
        problem: str,
        expected: str,
        row: int | None = None,
    ):
        """The error of ``problem`` at ``file`` / ``field`` / ``row`` (message as above).

        Arguments:
            file: the file (str or path) the problem is in.
            field: the field or column, or None.
            problem: what is wrong.
            expected: what was expected.
            row: 1-based line number in the file (header = line 1), or None.
        """
        self.file = str(file)
        self.field = field
        self.row = row
        self.problem = problem
        self.expected = expected
        where = self.file
        if field is not None:
            where += f": {field}"
        if row is not None:
            where += f" row {row}"
        super().__init__(f"{where}: {problem}; expected {expected}")


class SolveError(CpasError, RuntimeError):
    """A simulation did not complete (max steps, NaN, an event never reached)."""

"""CSV text for every table the project writes (stdlib :mod:`csv`, one dialect)."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence


def csv_text(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """CSV text of a header and rows of already formatted cells.

    Arguments:
        header: the column names.
        rows: one sequence of cell strings per row (an empty string is an empty cell).

    Returns:
        The text, ``\\n`` line ends, cells quoted (and quotes doubled) only where they hold a
        comma, a quote or a line break (:data:`csv.QUOTE_MINIMAL`).
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()

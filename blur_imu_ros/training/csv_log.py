"""Training logs as CSV files, one row per call (the header written with the first row)."""

from __future__ import annotations

import csv
from pathlib import Path


def append_row(path: Path, row: dict) -> None:
    """Append ``row`` to the CSV at ``path``, writing its keys as the header when the file is new.

    Raises ValueError when the file's header names other columns (a run resumed by a version that logs
    different figures), rather than appending a row that its header would misname.
    """
    new = not path.exists()
    if not new:
        with path.open(newline="") as fh:
            header = next(csv.reader(fh), [])
        if header != list(row):
            raise ValueError(
                f"{path} has the columns {header}, this run logs {list(row)}: continue the run in a new output "
                "folder (its init_from can name this one's last.pt), or move the old log aside"
            )
    with path.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


__all__ = ["append_row"]

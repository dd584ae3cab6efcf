"""The files a run writes as it goes: its CSV logs, TensorBoard scalars, and the progress bar.

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> path = Path(tempfile.mkdtemp()) / "eval.csv"
    >>> append_csv(path, {"env_step": 100, "eval_return": 1.5})
    >>> append_csv(path, {"env_step": 200, "eval_return": 2.5})
    >>> drop_rows_after(path, 100)
    >>> path.read_text().splitlines()
    ['env_step,eval_return', '100,1.5']
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

__all__ = ["NullWriter", "append_csv", "drop_rows_after", "progress_bar", "summary_writer"]


def append_csv(path: Path, row: dict[str, Any]) -> None:
    """Appends one row, writing the header first if the file is new; keeps an existing file's
    columns (a key it lacks is dropped, a column the row lacks stays empty)."""
    fields = list(row)
    if path.is_file():
        with open(path, newline="") as f:
            fields = next(csv.reader(f), fields)
    new = not path.is_file()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore", restval="")
        if new:
            w.writeheader()
        w.writerow(row)


def drop_rows_after(path: Path, env_step: int) -> None:
    """Drops a log's rows newer than the resume state: a kill between appending a row and saving
    the state leaves some, and the resumed run writes those steps again."""
    if not path.is_file():
        return
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows, fields = list(reader), reader.fieldnames or []
    kept = [row for row in rows if int(row["env_step"]) <= env_step]
    if len(kept) == len(rows):
        return
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(kept)
    os.replace(tmp, path)


def summary_writer(logdir: Path) -> Any:
    """A TensorBoard ``SummaryWriter`` on ``logdir``, or a :class:`NullWriter` without
    tensorboard."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is a dependency, but don't die for want of logs
        return NullWriter()
    return SummaryWriter(str(logdir))


class NullWriter:
    """Takes a ``SummaryWriter``'s calls and writes nothing."""

    def add_scalar(self, *args: Any, **kwargs: Any) -> None: ...
    def flush(self) -> None: ...
    def close(self) -> None: ...


def progress_bar(total: int, initial: int, *, enabled: bool) -> Any:
    """A tqdm bar over env steps (``disable``-d unless ``enabled``)."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", disable=not enabled,
                dynamic_ncols=True, desc="env steps")

"""Training logs: CSV files (always) and TensorBoard (only when the tensorboard package is installed)."""
from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Mapping, Optional, Sequence


class CSVLog:
    """Rows of named numbers appended to a CSV file; the header is the first row's keys (plus any ``columns``).

    ``truncate_after(step)`` drops rows whose ``iter`` is beyond ``step`` (rows logged after the checkpoint a run
    resumes from would otherwise appear twice).
    """

    def __init__(self, path, columns: Sequence[str] = ()):
        self.path = Path(path)
        self.columns = list(columns)
        self._header: Optional[list] = None  # read from the file once, then kept

    def _read(self) -> tuple[list, list]:
        if not self.path.is_file():
            return [], []
        with open(self.path, newline="") as f:
            reader = csv.DictReader(f)
            return list(reader.fieldnames or []), list(reader)

    def truncate_after(self, step: int) -> None:
        header, rows = self._read()
        if not header:
            return
        kept = [r for r in rows if _as_int(r.get("iter")) is None or _as_int(r["iter"]) <= step]
        self._rewrite(header, kept)

    def _rewrite(self, header, rows) -> None:
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=header, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)
        self._header = list(header)

    def write(self, row: Mapping[str, object]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self._header is None:
            self._header = self._read()[0]
        new_keys = [k for k in list(self.columns) + list(row) if k not in self._header]
        if new_keys:
            # a new column (e.g. the first validation metric): rewrite once with the wider header
            self._rewrite(self._header + new_keys, self._read()[1])
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self._header, extrasaction="ignore").writerow(
                {k: _fmt(v) for k, v in row.items()})


def _as_int(v) -> Optional[int]:
    try:
        return int(float(v))
    except (TypeError, ValueError):
        return None


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


class TensorBoardLog:
    """Scalars to TensorBoard when ``torch.utils.tensorboard`` works (the tensorboard package is optional)."""

    def __init__(self, folder, enabled: bool = True):
        self.writer = None
        if not enabled:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except Exception:  # ImportError, or tensorboard present but broken: logging is optional
            return
        self.writer = SummaryWriter(log_dir=str(folder))

    @property
    def active(self) -> bool:
        return self.writer is not None

    def write(self, prefix: str, values: Mapping[str, float], step: int) -> None:
        if self.writer is None:
            return
        for k, v in values.items():
            if isinstance(v, (int, float)):
                self.writer.add_scalar(f"{prefix}/{k}", v, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()

"""What a training run logs, in one place: TensorBoard scalars and the validation rows (``validation.jsonl``).

A resumed run repeats the iterations after its checkpoint, so it first drops the rows those iterations logged the
first time (:meth:`RunLog.open`) and TensorBoard purges its events past the checkpoint's step; a row is appended
and flushed at once (``swingrl.runfiles``), so a kill loses at most the line being written.
"""

from __future__ import annotations

import json
from pathlib import Path

from swingrl.runfiles import append_line, open_for_append

VALIDATION_FILE = "validation.jsonl"  # OUT/: one row per validation (rl.validation)
TENSORBOARD_DIR = "tensorboard"
VALIDATION_SCALARS = ("success_strict", "success_broad", "time_to_seat_median_s")


class RunLog:
    """The run's TensorBoard writer and its validation log, in ``out``."""

    def __init__(self, out: Path, resume_step: int | None = None):
        """``resume_step``: the checkpoint's step a resumed run continues from (None: a new run)."""
        from torch.utils.tensorboard import SummaryWriter

        self.out = Path(out)
        self.logged_steps = set() if resume_step is None else _drop_rows_after(self.out / VALIDATION_FILE, resume_step)
        self.writer = SummaryWriter(str(self.out / TENSORBOARD_DIR), purge_step=resume_step)

    def scalars(self, values: dict[str, float], step: int) -> None:
        """One scalar per name (``group/name``; a bare name goes under ``train/``) at environment step ``step``."""
        for name, value in values.items():
            self.writer.add_scalar(name if "/" in name else f"train/{name}", value, step)

    def validation(self, rows: list[dict]) -> None:
        """Append validation rows to ``validation.jsonl`` and their success rates and seat time to TensorBoard."""
        if not rows:
            return
        with open_for_append(self.out / VALIDATION_FILE) as file:
            for row in rows:
                append_line(file, row)
                for key in VALIDATION_SCALARS:
                    if row[key] is not None:
                        self.writer.add_scalar(f"validation/{key}", row[key], row["step"])

    def close(self) -> None:
        self.writer.close()


def _drop_rows_after(path: Path, step: int) -> set[int]:
    """Keep the rows of a JSON-lines log with ``"step" <= step`` (a partial last line, cut by a kill, is dropped);
    returns the steps of the rows kept."""
    if not path.exists():
        return set()
    rows = [r for r in path.read_text(encoding="utf-8").splitlines(keepends=True) if r.strip() and r.endswith("\n")]
    kept = [r for r in rows if json.loads(r)["step"] <= step]
    path.write_text("".join(kept), encoding="utf-8")
    return {json.loads(r)["step"] for r in kept}

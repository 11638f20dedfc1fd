"""``adapt-<step>.pt`` files of one folder: naming, newest first, keep the last K."""

from __future__ import annotations

from pathlib import Path

PREFIX, SUFFIX = "adapt-", ".pt"


class CheckpointRotation:
    """``adapt-<step>.pt`` files of one folder: naming, newest first, keep the last K."""

    def __init__(self, folder: str | Path, keep: int) -> None:
        self.folder, self.keep = Path(folder), keep

    def path(self, step: int) -> Path:
        return self.folder / f"{PREFIX}{step:08d}{SUFFIX}"

    @staticmethod
    def step_of(path: Path) -> int | None:
        core = path.name[len(PREFIX):-len(SUFFIX)]
        ok = path.name.startswith(PREFIX) and path.name.endswith(SUFFIX) and core.isdigit()
        return int(core) if ok else None

    def checkpoints(self) -> list[Path]:
        """Our checkpoints, newest (highest step) first."""
        if not self.folder.is_dir():
            return []
        found = [(self.step_of(p), p) for p in self.folder.iterdir() if p.is_file()]
        return [p for s, p in sorted(((s, p) for s, p in found if s is not None), reverse=True)]

    def prune(self) -> list[Path]:
        """Delete all but the newest ``keep``; returns what was deleted."""
        old = self.checkpoints()[self.keep:]
        for p in old:
            p.unlink(missing_ok=True)
        return old

    def clean_temp(self) -> list[Path]:
        """Remove temporary files of saves a kill interrupted (``.adapt-*.pt.*.tmp``)."""
        if not self.folder.is_dir():
            return []
        stale = [p for p in self.folder.glob(f".{PREFIX}*{SUFFIX}.*.tmp") if p.is_file()]
        for p in stale:
            p.unlink(missing_ok=True)
        return stale

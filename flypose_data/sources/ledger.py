"""Accounting: every object read ends kept, ignored or dropped with a reason (and file/line)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from ..utils.errors import StrictModeError

# Drop reasons that describe what the source *is*, not a defect in it. --strict does not stop
# on these; every other reason is a defect and stops a strict run.
EXPECTED_DROP_REASONS = frozenset({"non_person_class", "lost_track", "filtered"})


@dataclass
class Ledger:
    """Counts objects into exactly one bucket and keeps one entry per drop and per image problem."""

    strict: bool = False
    source: str | None = None  # the SOURCE as the user gave it: --strict errors start with it
    read: int = 0
    kept: int = 0
    ignored: int = 0
    dropped: int = 0
    dropped_by_reason: Counter = field(default_factory=Counter)
    drops: list[dict[str, Any]] = field(default_factory=list)
    image_problems: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def keep(self, n: int = 1) -> None:
        self.read += n
        self.kept += n

    def ignore(self, n: int = 1) -> None:
        self.read += n
        self.ignored += n

    def drop(self, file: str, reason: str, *, line: int | None = None,
             source_id: Any = None, detail: str | None = None) -> None:
        """Record one object read and dropped. `line` is 1-based; `source_id` is the source's id."""
        self.read += 1
        self.dropped += 1
        self.dropped_by_reason[reason] += 1
        entry: dict[str, Any] = {"file": file, "reason": reason}
        if line is not None:
            entry["line"] = line
        if source_id is not None:
            entry["source_id"] = source_id
        if detail:
            entry["detail"] = detail
        self.drops.append(entry)
        if self.strict and reason not in EXPECTED_DROP_REASONS:
            raise StrictModeError(self._where() + _describe(entry) + " (--strict stops at the first problem)")

    def drop_many(self, reason: str, entries: list[dict[str, Any]]) -> None:
        """Record many drops of one reason at once. Each entry holds file, `reason` (the caller makes
        them with it: a second pass over a million entries only to add it costs as much as making
        them), and line/source_id and detail where known."""
        if not entries:
            return
        if entries[0].get("reason") != reason:
            raise ValueError(f"drop_many({reason!r}): the entries must hold 'reason': {reason!r}")
        n = len(entries)
        self.read += n
        self.dropped += n
        self.dropped_by_reason[reason] += n
        self.drops.extend(entries)
        if self.strict and reason not in EXPECTED_DROP_REASONS:
            raise StrictModeError(self._where() + _describe(entries[0]) + " (--strict stops at the first problem)")

    def image_problem(self, file: str, reason: str, detail: str | None = None, image: str | None = None) -> None:
        """A problem with an image rather than an object (missing, unreadable, size mismatch...);
        `image` says what became of it where the caller knows ('kept' or 'dropped')."""
        entry = {"file": file, "reason": reason}
        if detail:
            entry["detail"] = detail
        if image:
            entry["image"] = image
        self.image_problems.append(entry)
        if self.strict:
            raise StrictModeError(self._where() + _describe(entry) + " (--strict stops at the first problem)")

    def _where(self) -> str:
        return f"{self.source}: " if self.source else ""

    def images_not_found(self) -> dict[str, int]:
        """Images whose file is absent: how many, kept (the annotation gave their size) and dropped."""
        missing = [e for e in self.image_problems if e["reason"] == "image_not_found"]
        dropped = sum(1 for e in missing if e.get("image") == "dropped")
        return {"images": len(missing), "kept": len(missing) - dropped, "dropped": dropped}

    def balanced(self) -> bool:
        return self.read == self.kept + self.ignored + self.dropped

    def to_dict(self) -> dict[str, Any]:
        return {
            "read": self.read,
            "kept": self.kept,
            "ignored": self.ignored,
            "dropped": self.dropped,
            "dropped_by_reason": dict(sorted(self.dropped_by_reason.items())),
            "drops": self.drops,
            "images_not_found": self.images_not_found(),
            "image_problems": self.image_problems,
            "warnings": self.warnings,
        }


def _describe(entry: dict[str, Any]) -> str:
    where = entry["file"]
    if "line" in entry:
        where += f" line {entry['line']}"
    if "source_id" in entry:
        where += f" (id {entry['source_id']})"
    msg = f"{where}: {entry['reason']}"
    if entry.get("detail"):
        msg += f": {entry['detail']}"
    return msg


def missing_images_line(missing: dict[str, int], images_root: str) -> str | None:
    """One line for the images a conversion did not find (None when it found them all), the same
    for every reader: whether an image was kept depends only on whether its annotation gave a size."""
    if not missing.get("images"):
        return None
    what = []
    if missing["kept"]:
        what.append(f"{missing['kept']} kept with the annotation's size (the set names files that are not there)")
    if missing["dropped"]:
        what.append(f"{missing['dropped']} dropped with their objects (no size without the file)")
    return f"{missing['images']} image(s) not found under {images_root}: {'; '.join(what)}"

"""JSON-lines recordings on disk (adapter): ``events.jsonl`` and ``status.jsonl`` as the simulator
and the companion write them, one JSON object a line, each line flushed as it is written.

A process killed mid-write leaves a torn last line (no newline, not a whole JSON object): the
readers here skip it and count it (``torn``), as they skip and count a complete line that is not
a JSON object (``malformed``); blank lines are ignored. :func:`read_jsonl` reads a whole file
(a recording after the run); :class:`JsonlTail` follows a file another process is still writing,
returning the lines completed since the last call (an unfinished last line waits for its end).
Bytes are decoded as UTF-8, undecodable bytes replaced (the line then fails to parse and counts).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass
class JsonlRecords:
    """The JSON objects of a file, in order, and what was skipped: ``torn`` (0 or 1) an
    unfinished last line, ``malformed`` complete lines that are not JSON objects."""

    records: list[dict] = field(default_factory=list)
    torn: int = 0
    malformed: int = 0


def _parse(line: bytes) -> dict | None:
    """The JSON object on ``line``, or None (not JSON, or JSON that is not an object)."""
    try:
        value = json.loads(line.decode("utf-8", "replace"))
    except ValueError:
        return None
    return value if isinstance(value, dict) else None


def _parse_complete(lines: list[bytes]) -> tuple[list[dict], int]:
    """The JSON objects among complete ``lines`` and the number of non-blank lines skipped."""
    out, bad = [], 0
    for line in lines:
        if not line.strip():
            continue
        rec = _parse(line)
        if rec is None:
            bad += 1
        else:
            out.append(rec)
    return out, bad


def read_jsonl(path: str | Path, missing_ok: bool = False) -> JsonlRecords:
    """Every JSON object line of ``path``. A last line without its newline is kept if it is a whole
    object (only the newline was lost), else counted as torn. A missing file raises
    ``FileNotFoundError``, or gives no records with ``missing_ok``."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        if missing_ok:
            return JsonlRecords()
        raise
    lines = data.split(b"\n")
    last = lines.pop()  # after the final newline: b"" for a file that ends cleanly
    records, bad = _parse_complete(lines)
    out = JsonlRecords(records, malformed=bad)
    if last.strip():
        rec = _parse(last)
        if rec is None:
            out.torn = 1
        else:
            out.records.append(rec)
    if out.torn:
        log.info("%s: skipped a torn last line (a killed writer)", p)
    if out.malformed:
        log.warning("%s: skipped %d lines that are not JSON objects", p, out.malformed)
    return out


class JsonlTail:
    """Follow ``path`` while another process appends to it: :meth:`read_new` returns the objects
    of the lines completed since the last call. A missing or unreadable file reads as nothing yet.
    ``malformed`` counts the complete lines skipped so far; ``torn`` is 1 while an unfinished last
    line waits for its end (torn for good if the writer was killed)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.malformed = 0
        self._pos = 0
        self._partial = b""

    @property
    def torn(self) -> int:
        return 1 if self._partial.strip() else 0

    def read_new(self) -> list[dict]:
        """The JSON objects of the lines completed since the last call."""
        try:
            with open(self.path, "rb") as f:
                f.seek(self._pos)
                chunk = f.read()
                self._pos = f.tell()
        except OSError:
            return []
        lines = (self._partial + chunk).split(b"\n")
        self._partial = lines.pop()  # an unfinished line waits for its end
        recs, bad = _parse_complete(lines)
        if bad:
            log.warning("%s: skipped %d lines that are not JSON objects", self.path, bad)
        self.malformed += bad
        return recs

"""Recording the companion's input stream (every sample handed to ``Pipeline.push``, and where
``Pipeline.flush`` was called) so a flight can be replayed offline, sample for sample
(``tools/replay_inputs.py``; issue 7: the inertial velocity filter's drift along corridors).
Adapter module (file I/O).

Format ``floorhop-inputs-1``:

- header: the magic ``b"FHINPUTS"``, the format name ``b"floorhop-inputs-1"`` and ``b"\\n"``,
  then one JSON line of metadata (``{"images": bool}``) ending in ``b"\\n"``;
- then frames, each a 4-byte little-endian unsigned length and that many bytes of a pickle
  (protocol 5) of one object: a sample (``companion.sources`` / ``companion.sources.samples``
  dataclasses, exactly as pushed: scans keep their float32 arrays and sweep timing, times are
  already in the pipeline's time base) or a :class:`FlushMark`. A scan whose beam angles equal
  the previous recorded scan's is stored with ``angles_rad = None`` (a shallow copy; the sample
  pushed is not touched) and gets that array back when read (4.3 kB less per 1081-beam scan).

Frames are appended in push order and handed to the OS every ``flush_interval_s`` (0.5 s) of
sample time, every ``flush_frames`` (500) frames and at every flush mark, so a companion killed
with SIGKILL leaves a file whose whole frames all read back: :func:`read_inputs` stops at a cut
last frame with a warning that says how many bytes it dropped.

Not recorded: images unless ``images=True`` (a 376 x 240 mono frame is 90 kB; the skipped ones
are counted in ``InputRecorder.counts["images_skipped"]``), so a replay of such a recording has
no visual loop closure (place recognition needs the images); raw MAVLink/Zenoh messages
(timesync, heartbeats, planner traffic: the pipeline never sees them); anything that happened on
other threads (a ``worker="thread"`` loop closure's timing).

Size, measured on a 10 s synthetic stream at the rates SITL sends
(``docs/BENCHMARKS.md``, "Companion input recording": ``SimulatedFlight`` scans of 1081 beams at 40 Hz, ATTITUDE and HIGHRES_IMU
at 100 Hz, baro 20 Hz, LOCAL_POSITION_NED 10 Hz): 15.6 MB per minute of flight without images
(about 310 MB for a 20-minute ``two_floor_loops_large`` flight; a scan frame is 4.6 kB), 70 MB
per minute with the default camera (376 x 240 mono at 10 Hz). Writing costs about 18 us per
sample (0.5 % of a core at 270 samples/s); reading back about 10 us per sample. A SITL flight
(``floorhop fly two_floor_return --record-inputs --no-camera``, 150 s) recorded 38.8 MB:
15.5 MB per minute.

Pickle runs code from the file when it is read: replay only recordings you made.
"""

from __future__ import annotations

import json
import logging
import copy
import pickle
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.sources import ImageSample, ScanSample
from floorhop.errors import FloorhopError

log = logging.getLogger(__name__)

MAGIC = b"FHINPUTS"
FORMAT = b"floorhop-inputs-1"
_LEN = struct.Struct("<I")
MAX_FRAME_BYTES = 1 << 28  # 256 MB: a longer frame means a corrupt file, not a sample


class InputRecordError(FloorhopError):
    """A recording that cannot be read: wrong header or a corrupt frame (the message names the file)."""


@dataclass
class FlushMark:
    """The app called ``Pipeline.flush()`` here; ``t_s``: the latest sample time written before it."""

    t_s: float


class InputRecorder:
    """Appends the samples pushed into the pipeline to ``path`` (format in the module docstring).

    ``write(sample)`` at each ``pipeline.push(sample)``, ``mark_flush()`` at each
    ``pipeline.flush()``, ``close()`` at exit. A write error (disk full) is logged once and stops
    the recording; it never stops the companion."""

    def __init__(self, path: str | Path, images: bool = False, flush_interval_s: float = 0.5, flush_frames: int = 500):
        self.path = Path(path)
        self.images = bool(images)
        self.flush_interval_s = flush_interval_s
        self.flush_frames = flush_frames
        self.counts = {"frames": 0, "bytes": 0, "images_skipped": 0, "flush_marks": 0}
        self._t_last = -float("inf")
        self._t_flushed: float | None = None
        self._unflushed = 0
        self._angles: np.ndarray | None = None  # the last recorded scan's beam angles
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        head = MAGIC + FORMAT + b"\n" + json.dumps({"images": self.images}).encode() + b"\n"
        self._f.write(head)
        self._f.flush()
        self.counts["bytes"] = len(head)

    @property
    def closed(self) -> bool:
        return self._f is None

    def write(self, sample) -> None:
        """Record one sample as pushed (images only with ``images=True``)."""
        if self._f is None:
            return
        if isinstance(sample, ImageSample) and not self.images:
            self.counts["images_skipped"] += 1
            return
        t = getattr(sample, "t_s", None)
        if t is not None and t > self._t_last:
            self._t_last = float(t)
        if isinstance(sample, ScanSample):
            a = sample.angles_rad
            prev = self._angles
            if prev is not None and a.shape == prev.shape and a.dtype == prev.dtype and np.array_equal(a, prev):
                sample = copy.copy(sample)
                sample.angles_rad = None
            else:
                self._angles = a.copy()
        self._frame(sample)
        if self._t_flushed is None:
            self._t_flushed = self._t_last
        if self._unflushed >= self.flush_frames or self._t_last - self._t_flushed >= self.flush_interval_s:
            self._os_flush()

    def mark_flush(self, t_s: float | None = None) -> None:
        """The app flushed the pipeline here (``t_s`` default: the latest sample time written)."""
        if self._f is None:
            return
        self.counts["flush_marks"] += 1
        self._frame(FlushMark(self._t_last if t_s is None else float(t_s)))
        self._os_flush()

    def close(self) -> None:
        if self._f is None:
            return
        try:
            self._f.close()
        except OSError as e:
            log.error("input recording %s: %s", self.path, e)
        self._f = None
        log.info("input recording %s: %d frames, %.1f MB, %d images skipped, %d flush marks", self.path,
                 self.counts["frames"], self.counts["bytes"] / 1e6, self.counts["images_skipped"], self.counts["flush_marks"])

    def _frame(self, obj) -> None:
        data = pickle.dumps(obj, protocol=5)
        try:
            self._f.write(_LEN.pack(len(data)))
            self._f.write(data)
        except OSError as e:
            self._fail(e)
            return
        self.counts["frames"] += 1
        self.counts["bytes"] += _LEN.size + len(data)
        self._unflushed += 1

    def _os_flush(self) -> None:
        try:
            self._f.flush()
        except OSError as e:
            self._fail(e)
            return
        self._unflushed = 0
        self._t_flushed = self._t_last

    def _fail(self, e: OSError) -> None:
        log.error("input recording %s stopped: %s", self.path, e)
        try:
            self._f.close()
        except OSError:
            pass
        self._f = None


def read_header(path: str | Path) -> dict:
    """The recording's metadata (``{"images": bool}``); :class:`InputRecordError` on a wrong header."""
    with open(path, "rb") as f:
        return _header(f, Path(path))


def _header(f, path: Path) -> dict:
    first = f.readline(len(MAGIC) + len(FORMAT) + 1)
    if first != MAGIC + FORMAT + b"\n":
        if first.startswith(MAGIC):
            raise InputRecordError(f"{path}: recording format {first[len(MAGIC):].strip()!r}, "
                                   f"this reader knows {FORMAT.decode()!r}")
        raise InputRecordError(f"{path}: not a floorhop input recording (no {FORMAT.decode()!r} header)")
    meta = f.readline(65536)
    try:
        out = json.loads(meta)
    except ValueError:
        raise InputRecordError(f"{path}: {FORMAT.decode()} header without its metadata line") from None
    if not isinstance(out, dict):
        raise InputRecordError(f"{path}: {FORMAT.decode()} metadata is not a mapping")
    return out


def read_inputs(path: str | Path) -> Iterator:
    """The recorded samples and :class:`FlushMark` objects, in recorded order. A cut last frame
    (a killed recorder) ends the stream with a warning; a wrong header or a frame that does not
    unpickle raises :class:`InputRecordError` naming the file."""
    p = Path(path)
    with open(p, "rb") as f:
        _header(f, p)
        k = 0
        angles = None
        while True:
            at = f.tell()
            head = f.read(_LEN.size)
            if not head:
                return
            n = _LEN.unpack(head)[0] if len(head) == _LEN.size else None
            if n is not None and n > MAX_FRAME_BYTES:
                raise InputRecordError(f"{p}: frame {k} at byte {at} claims {n} bytes: corrupt recording")
            data = f.read(n) if n is not None else b""
            if n is None or len(data) < n:
                dropped = len(head) + len(data)
                log.warning("%s: the last frame (%d) is cut (killed recorder?): %d bytes dropped after byte %d",
                            p, k, dropped, at)
                return
            try:
                obj = pickle.loads(data)
            except Exception as e:  # noqa: BLE001 - any unpickling failure is a corrupt frame
                raise InputRecordError(f"{p}: frame {k} at byte {at} does not unpickle: {e}") from None
            k += 1
            if isinstance(obj, ScanSample):
                if obj.angles_rad is None:
                    if angles is None:
                        raise InputRecordError(f"{p}: frame {k - 1} at byte {at}: a scan refers to earlier beam angles, there are none")
                    obj.angles_rad = angles
                else:
                    angles = obj.angles_rad
            yield obj

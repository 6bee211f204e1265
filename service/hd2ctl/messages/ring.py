"""The telemetry ring: every tick's frame as a fixed-layout record in shared memory
(docs/architecture.md, "The telemetry ring").

The control thread writes one record per tick (:meth:`FrameRing.write`, one
``struct.pack_into`` into a preallocated slot: no dict, no message struct, no JSON); the
API process reads the slots it needs at each WebSocket client's rate and the control
process's recorder at its own (:class:`RingReader`), and each turns a record into the
message set's :class:`~hd2ctl.messages.Frame` (:func:`frame_of`) only then. The record is
the telemetry frame (messages/frames.py) field for field: :data:`FRAME_RECORD`, a numpy
structured dtype, is the layout; the writer's and the readers' ``struct`` format is derived
from it (:data:`_RECORD`), so there is one definition.

Memory: a 64-byte header (magic, slot count, record size, records written) and ``slots``
slots, each a sequence word then the record. Writing record ``n`` into slot ``n % slots``
sets the slot's word to ``2n + 1`` (being written), packs the record, sets it to ``2n + 2``
(done), then the header's count to ``n + 1``. A reader of record ``i`` reads the word,
copies the record, reads the word again: the copy is record ``i`` whole only if both reads
gave ``2i + 2``; otherwise the writer had lapped the reader (the slot holds a newer record)
or was writing it meanwhile (torn), and the record counts as missed. The writer never waits
for a reader: latest wins, and a reader lapped by more than the ring resumes at the newest
half of it, counting what it skipped. (Ordering: one writer thread; x86's stores are seen in
program order, and CPython's calls are compiler barriers.)

Strings (state, controller, link state) are fixed-width ASCII; a value that may be null on
the wire (x when no sample came, the link's figures before the first capture, t_used,
action_lag_s) is NaN in the record, which the codec writes as null (the NaN rule,
messages/wire.py), so a frame read from the ring encodes to the bytes the control process
sent before the ring.
"""

from __future__ import annotations

import math
import secrets
import struct
from collections.abc import Callable, Sequence
from multiprocessing import resource_tracker, shared_memory
from typing import Any, Final

import numpy as np

from hd2ctl.messages.frames import Frame, FrameLink, FrameLoop

__all__ = [
    "FRAME_RECORD",
    "FrameRing",
    "RingReader",
    "frame_of",
    "record_of",
]

# the telemetry frame's record, field for field (docs/api.md, "Telemetry frame")
FRAME_RECORD: Final = np.dtype(
    [
        ("k", "<i8"),
        ("t", "<f8"),
        ("state", "S16"),
        ("controller", "S32"),
        ("lost", "?"),
        ("saturated", "?"),
        ("x", "<f8", (7,)),  # NaN when lost (null on the wire)
        ("x_used", "<f8", (7,)),
        ("xhat", "<f8", (7,)),
        ("e_ident", "<f8", (7,)),
        ("ref", "<f8", (5,)),
        ("e_track", "<f8", (3,)),
        ("ref_used", "<f8", (5,)),
        ("t_used", "<f8"),
        ("chi2_ref", "<f8", (2,)),
        ("u", "<f8", (2,)),
        ("horizon", "<i8"),
        ("delay_ticks", "<i8"),
        ("action_lag_s", "<f8"),
        ("link_state", "S8"),
        ("rtt_s", "<f8"),
        ("loss_down", "<f8"),
        ("loss_up", "<f8"),
        ("jitter_s", "<f8"),
        ("age_s", "<f8"),
        ("lateness_s", "<f8"),
        ("missed", "<i8"),
    ]
)


def _struct_format(dtype: np.dtype) -> str:
    """The ``struct`` format of a packed little-endian structured dtype."""
    out = ["<"]
    for name in dtype.names or ():
        sub = dtype.fields[name][0]  # type: ignore[index]
        base, shape = sub.base, sub.shape
        count = int(np.prod(shape)) if shape else 1
        if base.kind == "S":
            out.append(f"{base.itemsize}s")
            continue
        code = {"i8": "q", "f8": "d", "b1": "?"}[f"{base.kind}{base.itemsize}"]
        out.append(code * count)
    return "".join(out)


_RECORD: Final = struct.Struct(_struct_format(FRAME_RECORD))
assert _RECORD.size == FRAME_RECORD.itemsize, "the struct format and the dtype disagree"
N_VALUES: Final = len(_RECORD.unpack(bytes(_RECORD.size)))  # values a record packs

_MAGIC: Final = 0x31474E4952324448  # b"HD2RING1" little-endian
_HEADER: Final = struct.Struct("<QQQQ")  # magic, slots, record size, records written
_HEADER_BYTES: Final = 64
_COUNT_AT: Final = 24  # the header's records-written word
_WORD: Final = struct.Struct("<Q")
_SLOT_BYTES: Final = 8 + _RECORD.size
SLOT: Final = np.dtype([("seq", "<u8"), ("frame", FRAME_RECORD)])  # one slot, for numpy readers
assert SLOT.itemsize == _SLOT_BYTES

# the record's values in order: index of each field's first value (frame_of slices by them)
_AT: dict[str, int] = {}
_pos = 0
for _name in FRAME_RECORD.names or ():
    _AT[_name] = _pos
    _sub = FRAME_RECORD.fields[_name][0]  # type: ignore[index]
    _pos += 1 if _sub.base.kind == "S" or not _sub.shape else int(np.prod(_sub.shape))
assert _pos == N_VALUES


class FrameRing:
    """``slots`` frame records in one buffer: shared memory (:meth:`create`,
    :meth:`attach`) or a process's own (:meth:`local`). One writer; any number of readers."""

    def __init__(
        self,
        buffer: memoryview,
        *,
        shm: shared_memory.SharedMemory | None = None,
        owner: bool = False,
    ) -> None:
        magic, slots, size, _ = _HEADER.unpack_from(buffer, 0)
        if magic != _MAGIC or size != _RECORD.size or slots <= 0:
            raise ValueError(
                f"not a frame ring of this layout (magic {magic:#x}, record {size} bytes, "
                f"expected {_RECORD.size})"
            )
        if len(buffer) < _HEADER_BYTES + slots * _SLOT_BYTES:
            raise ValueError("the ring's buffer is shorter than its slots")
        self._buf = buffer
        self._shm = shm
        self._owner = owner
        self.slots: int = slots
        self._n = self.written  # the writer's next record (a writer starts after what is there)
        self._pack = _RECORD.pack_into
        self._word = _WORD.pack_into
        self._read_word = _WORD.unpack_from
        # the copy step of a read (a test puts a concurrent write between the two words here)
        self._copy: Callable[[int], bytes] = self._copy_record

    # --- making one --------------------------------------------------------------------------
    @staticmethod
    def _init(buffer: memoryview, slots: int) -> None:
        buffer[: _HEADER_BYTES + slots * _SLOT_BYTES] = bytes(_HEADER_BYTES + slots * _SLOT_BYTES)
        _HEADER.pack_into(buffer, 0, _MAGIC, slots, _RECORD.size, 0)

    @classmethod
    def nbytes(cls, slots: int) -> int:
        return _HEADER_BYTES + slots * _SLOT_BYTES

    @classmethod
    def local(cls, slots: int = 4096) -> FrameRing:
        """A ring in this process's memory (a simulation, a hub fed by hand)."""
        buf = memoryview(bytearray(cls.nbytes(slots)))
        cls._init(buf, slots)
        return cls(buf)

    @classmethod
    def create(cls, slots: int = 4096, name: str | None = None) -> FrameRing:
        """A ring in new shared memory (the control process's); :attr:`name` names it for
        :meth:`attach`. :meth:`close` unlinks it; if this process dies first, the
        multiprocessing resource tracker does."""
        shm = shared_memory.SharedMemory(
            name=name or f"hd2ctl-frames-{secrets.token_hex(6)}",
            create=True,
            size=cls.nbytes(slots),
        )
        assert shm.buf is not None
        cls._init(shm.buf, slots)
        return cls(shm.buf, shm=shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> FrameRing:
        """A reader's view of the ring ``name`` (the API process's). It never unlinks it."""
        shm = shared_memory.SharedMemory(name=name)
        # Python < 3.13 registers an attached segment with this process's resource tracker,
        # which would unlink it (under the writer) when this process exits: not ours to unlink
        resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
        assert shm.buf is not None
        return cls(shm.buf, shm=shm)

    @property
    def name(self) -> str | None:
        return None if self._shm is None else self._shm.name

    def close(self) -> None:
        """Let go of the memory (the creator also unlinks it)."""
        shm, self._shm = self._shm, None
        if shm is None:
            return
        self._buf.release()
        self._copy = _closed
        shm.close()
        if self._owner:
            shm.unlink()

    # --- the writer (one thread) -------------------------------------------------------------
    @property
    def written(self) -> int:
        """Records written so far (the index the next one gets)."""
        return int(_WORD.unpack_from(self._buf, _COUNT_AT)[0])

    def write(self, *values: object) -> int:
        """Write the next record: ``values`` in :data:`FRAME_RECORD`'s order, arrays flattened
        (:data:`N_VALUES` of them; strings as bytes); its index."""
        n = self._n
        off = _HEADER_BYTES + (n % self.slots) * _SLOT_BYTES
        buf = self._buf
        self._word(buf, off, 2 * n + 1)
        self._pack(buf, off + 8, *values)
        self._word(buf, off, 2 * n + 2)
        self._n = n + 1
        self._word(buf, _COUNT_AT, n + 1)
        return n

    def write_frame(self, frame: Frame) -> int:
        """Write a message-set frame (a hub fed by hand, the tests); the tick writes its
        parts directly (runtime/frames.py)."""
        return self.write(*record_of(frame))

    # --- readers -----------------------------------------------------------------------------
    def _copy_record(self, off: int) -> bytes:
        return bytes(self._buf[off + 8 : off + _SLOT_BYTES])

    def read(self, index: int) -> tuple[object, ...] | None:
        """Record ``index``'s values, or None when the slot no longer (or not yet) holds it
        whole: overwritten by a newer record, being written, or torn while it was copied."""
        if index < 0:
            return None
        off = _HEADER_BYTES + (index % self.slots) * _SLOT_BYTES
        done = 2 * index + 2
        if self._read_word(self._buf, off)[0] != done:
            return None
        data = self._copy(off)
        if self._read_word(self._buf, off)[0] != done:
            return None  # the writer came round while it was copied
        return _RECORD.unpack(data)

    def read_frame(self, index: int) -> Frame | None:
        values = self.read(index)
        return None if values is None else frame_of(values)

    def view(self) -> np.ndarray:
        """The slots as a numpy array of :data:`SLOT` (a live view, for numpy readers: check
        ``seq`` before and after a copy, as :meth:`read` does)."""
        return np.frombuffer(self._buf, dtype=SLOT, count=self.slots, offset=_HEADER_BYTES)


def _closed(off: int) -> bytes:
    raise ValueError("the frame ring is closed")


class RingReader:
    """One reader's cursor: the records written since it last read, in order, and how many it
    missed (lapped by the writer or torn). Starts at the newest record (``start`` None)."""

    def __init__(self, ring: FrameRing, start: int | None = None) -> None:
        self.ring = ring
        self.cursor = ring.written if start is None else start
        self.missed = 0

    def poll(self, limit: int | None = None) -> list[tuple[object, ...]]:
        """The records written since the last poll (at most ``limit``, the oldest first)."""
        ring = self.ring
        head = ring.written
        if head - self.cursor > ring.slots:  # lapped: latest wins, resume at the newest half
            resume = head - ring.slots // 2
            self.missed += resume - self.cursor
            self.cursor = resume
        end = head if limit is None else min(head, self.cursor + limit)
        out: list[tuple[object, ...]] = []
        for i in range(self.cursor, end):
            values = ring.read(i)
            if values is None:
                self.missed += 1
            else:
                out.append(values)
        self.cursor = end
        return out


# --- record <-> frame --------------------------------------------------------------------
def _vec(values: Sequence[Any], at: int, n: int) -> tuple[float, ...]:
    return tuple([round(v, 9) for v in values[at : at + n]])


def _opt(v: float) -> float | None:
    return None if math.isnan(v) else v


def _text(b: bytes) -> str:
    return b.rstrip(b"\0").decode("ascii")


_A = _AT


def frame_of(values: Sequence[Any]) -> Frame:
    """The frame of a record's values: the message the loop published (vectors rounded to
    9 decimals, times to 6 or 7, as runtime/frames.py always has)."""
    v = values
    lost = bool(v[_A["lost"]])
    lag = v[_A["action_lag_s"]]
    t_used = v[_A["t_used"]]
    return Frame(
        k=v[_A["k"]],
        t=round(v[_A["t"]], 6),
        state=_text(v[_A["state"]]),
        controller=_text(v[_A["controller"]]),
        x=None if lost else _vec(v, _A["x"], 7),
        x_used=_vec(v, _A["x_used"], 7),
        xhat=_vec(v, _A["xhat"], 7),
        e_ident=_vec(v, _A["e_ident"], 7),
        ref=_vec(v, _A["ref"], 5),
        e_track=_vec(v, _A["e_track"], 3),
        ref_used=_vec(v, _A["ref_used"], 5),
        t_used=round(t_used, 6),
        chi2_ref=_vec(v, _A["chi2_ref"], 2),
        u=_vec(v, _A["u"], 2),
        saturated=bool(v[_A["saturated"]]),
        lost=lost,
        horizon=v[_A["horizon"]],
        delay_ticks=v[_A["delay_ticks"]],
        action_lag_s=None if math.isnan(lag) else round(lag, 6),
        link=FrameLink(
            state=_text(v[_A["link_state"]]),
            rtt_s=_opt(v[_A["rtt_s"]]),
            loss_down=_opt(v[_A["loss_down"]]),
            loss_up=_opt(v[_A["loss_up"]]),
            jitter_s=_opt(v[_A["jitter_s"]]),
            age_s=_opt(v[_A["age_s"]]),
        ),
        loop=FrameLoop(round(v[_A["lateness_s"]], 7), v[_A["missed"]]),
    )


def _nan(v: float | None) -> float:
    return math.nan if v is None else v


def _floats(vec: Sequence[float | None] | None, n: int) -> list[float]:
    if vec is None:
        return [math.nan] * n
    if len(vec) != n:
        raise ValueError(f"a frame vector of {len(vec)} values where the record holds {n}")
    return [_nan(x) for x in vec]


def record_of(frame: Frame) -> tuple[object, ...]:
    """A frame's record values (the inverse of :func:`frame_of`, null as NaN)."""
    link, loop = frame.link, frame.loop
    return (
        frame.k,
        frame.t,
        frame.state.encode("ascii"),
        frame.controller.encode("ascii"),
        frame.lost,
        frame.saturated,
        *_floats(frame.x, 7),
        *_floats(frame.x_used, 7),
        *_floats(frame.xhat, 7),
        *_floats(frame.e_ident, 7),
        *_floats(frame.ref, 5),
        *_floats(frame.e_track, 3),
        *_floats(frame.ref_used, 5),
        _nan(frame.t_used),
        *_floats(frame.chi2_ref, 2),
        *_floats(frame.u, 2),
        frame.horizon,
        frame.delay_ticks,
        _nan(frame.action_lag_s),
        link.state.encode("ascii"),
        _nan(link.rtt_s),
        _nan(link.loss_down),
        _nan(link.loss_up),
        _nan(link.jitter_s),
        _nan(link.age_s),
        loop.lateness_s,
        loop.missed,
    )

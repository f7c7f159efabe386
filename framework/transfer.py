"""Objects from a forked worker process to its parent through shared memory.

``SlotRing`` pickles an object with protocol 5: its large contiguous buffers (numpy
arrays of at least ``IN_BAND_BYTES``) are taken out of band and copied into one slot of
an anonymous shared mapping, so only the small rest (the pickle stream and the slot
layout) goes through the pipe. A pipe costs about 1 ms per 2.5 MB on 2 cores (the
kernel copies it in 64 KB steps with a context switch each), a copy into shared memory
a tenth of that. The parent copies the buffers out of the slot before it frees it, so
the objects it gets own their memory (writable arrays, as in the worker).

The mapping is created before the fork (``mmap`` of ``-1`` is MAP_SHARED | MAP_ANONYMOUS
on Linux): no name, nothing to unlink, no resource tracker; its pages are committed only
where written, so a generous slot size costs address space, not memory. Slots are used
in turn; a counting semaphore holds the number of free ones (the worker takes one
before it writes, the parent gives it back once copied out). An object too large for a
slot goes through the pipe whole (slower, never wrong).
"""

from __future__ import annotations

import mmap
import pickle
from typing import Any

IN_BAND_BYTES = 4096
"""Buffers below this size stay in the pickle stream (a slot copy per tiny array costs
more than it saves)."""

_ALIGN = 64  # each buffer starts on a cache line of the slot


def _aligned(n: int) -> int:
    return (n + _ALIGN - 1) // _ALIGN * _ALIGN


class SlotRing:
    """A ring of ``slots`` shared-memory slots of ``slot_bytes`` each (see the module
    docstring). Create it in the parent before the fork; the worker calls ``acquire``
    then ``pack``, and sends the message; the parent calls ``unpack`` on each message in
    the order they were packed.

    Args:
        slots: number of slots (how many packed objects may wait for the parent).
        slot_bytes: capacity of one slot.
        ctx: the multiprocessing context whose semaphore counts the free slots.
    """

    def __init__(self, slots: int, slot_bytes: int, ctx: Any) -> None:
        self.slots, self.slot_bytes = int(slots), _aligned(int(slot_bytes))
        self._map = mmap.mmap(-1, self.slots * self.slot_bytes)
        self._free = ctx.Semaphore(self.slots)
        self._next = 0  # the slot the next ``pack`` writes (worker side)

    def acquire(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a free slot (worker side); True once one is
        taken."""
        return bool(self._free.acquire(timeout=timeout))

    def pack(self, obj: Any) -> tuple[int, bytes, list[tuple[int, int]] | None]:
        """(slot, pickle stream, [(offset, length)] of the out-of-band buffers in the
        slot, or None when ``obj`` went whole into the stream). Call after ``acquire``."""
        slot = self._next
        self._next = (slot + 1) % self.slots
        buffers: list[pickle.PickleBuffer] = []

        def out_of_band(buf: pickle.PickleBuffer) -> bool:
            if buf.raw().nbytes < IN_BAND_BYTES:
                return True  # in band
            buffers.append(buf)
            return False

        stream = pickle.dumps(obj, protocol=5, buffer_callback=out_of_band)
        sizes = [b.raw().nbytes for b in buffers]
        if sum(_aligned(n) for n in sizes) > self.slot_bytes:
            return slot, pickle.dumps(obj, protocol=5), None
        base, off, layout = slot * self.slot_bytes, 0, []
        for buf, n in zip(buffers, sizes, strict=True):
            with buf.raw() as raw:
                self._map[base + off: base + off + n] = raw
            layout.append((off, n))
            off += _aligned(n)
        return slot, stream, layout

    def unpack(self, message: tuple[int, bytes, list[tuple[int, int]] | None]) -> Any:
        """The object of a ``pack`` message (parent side); frees its slot."""
        slot, stream, layout = message
        try:
            if layout is None:
                return pickle.loads(stream)
            base = slot * self.slot_bytes
            with memoryview(self._map) as view:
                # copies: the slot is reused once freed; bytearray keeps the arrays writable
                buffers = [bytearray(view[base + off: base + off + n]) for off, n in layout]
            return pickle.loads(stream, buffers=buffers)
        finally:
            self._free.release()

    def close(self) -> None:
        """Unmap this process's view of the slots."""
        self._map.close()

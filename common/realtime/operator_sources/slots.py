"""Newest-value slots in memory shared between the master and its operator server.

The operator server (:mod:`~.server_process`) runs in a child process so that a client
flooding it costs the master's interpreter nothing; what crosses is only the newest
accepted setpoint (child to master), the counters (child to master) and the page's view
(master to child). Each goes through a :class:`Slot`: one writer, one reader, no lock,
no syscall on the reader's side. A slot is a sequence lock over a length-prefixed byte
string: the writer makes the sequence odd, writes, makes it even; the reader copies the
bytes between two equal even reads of the sequence, and otherwise tries again (or, in
the 1 kHz loop, at the next tick). The memory is an anonymous file (``memfd_create``)
the child inherits as a file descriptor: no name, nothing left behind.
"""

from __future__ import annotations

import mmap
import os
import struct
import tempfile

#: sequence, count (what the writer stored so far), length; then the data
_HEAD = struct.Struct("<QQI")
HEAD_BYTES = _HEAD.size


def shared_memory(size: int) -> tuple[int, mmap.mmap]:
    """An anonymous shared file of ``size`` bytes (zeroed) and its mapping: the file
    descriptor is for the child (``pass_fds``), the mapping for this process."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("teleop-operator", 0)
    else:  # not Linux: an unlinked temporary file does the same
        with tempfile.TemporaryFile() as fh:
            fd = os.dup(fh.fileno())
    os.ftruncate(fd, size)
    return fd, mmap.mmap(fd, size)


class Slot:
    """One newest-value slot of ``size`` bytes at ``offset`` in ``mem`` (module doc)."""

    def __init__(self, mem: mmap.mmap, offset: int, size: int) -> None:
        self.mem = mem
        self.offset = offset
        self.capacity = size - HEAD_BYTES
        self._seq_at = offset
        self._data_at = offset + HEAD_BYTES

    # -- the writer (one process, one thread) ---------------------------------------

    def write(self, data: bytes, count: int) -> bool:
        """Store ``data`` (False if it does not fit) and the writer's ``count``."""
        if len(data) > self.capacity:
            return False
        mem, at = self.mem, self._seq_at
        seq = _HEAD.unpack_from(mem, at)[0]
        struct.pack_into("<Q", mem, at, seq + 1)  # odd: being written
        mem[self._data_at:self._data_at + len(data)] = data
        struct.pack_into("<QI", mem, at + 8, count, len(data))
        struct.pack_into("<Q", mem, at, seq + 2)  # even: whole again
        return True

    # -- the reader ------------------------------------------------------------------

    def count(self) -> int:
        """The writer's count as last stored (one read, no copy: the loop's fast path)."""
        return struct.unpack_from("<Q", self.mem, self._seq_at + 8)[0]

    def read(self, tries: int = 4) -> tuple[int, bytes] | None:
        """(count, data) as the writer last stored them whole; None if nothing was stored
        yet, or the writer was busy in each of ``tries`` attempts."""
        mem, at = self.mem, self._seq_at
        for _ in range(tries):
            seq, count, length = _HEAD.unpack_from(mem, at)
            if seq & 1:
                continue
            if seq == 0:
                return None
            data = mem[self._data_at:self._data_at + min(length, self.capacity)]
            if struct.unpack_from("<Q", mem, at)[0] == seq:
                return count, data
        return None

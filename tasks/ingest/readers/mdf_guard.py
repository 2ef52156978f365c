"""A guard of an MDF 4 file's block graph, walked before asammdf opens the file.

asammdf follows the links of the data groups (DG), channel groups (CG) and channels (CN) as they
are: a data group whose "next" link points at itself (or at an earlier one) makes it loop for
ever, and a channel group whose cycle count claims 2⁴⁰ records makes it allocate for them. This
walk reads only the blocks' fixed headers and links (a few dozen bytes each, at most
:data:`MAX_BLOCKS` blocks), so it is bounded in time and memory whatever the file says, and
raises :class:`ReaderError` (the file is then quarantined with the reason) on:

* a link outside the file, or to a block of the wrong kind;
* a loop: a DG, CG or CN chain that comes back to a block it has passed;
* a channel group whose records (cycle count × record bytes) could not fit in the file even at
  deflate's largest compression ratio (1032:1).

MDF 3 files (a different block layout) are not walked.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

from tasks.ingest.readers.base import ReaderError

#: blocks walked at most (DG + CG + CN); a real file has far fewer
MAX_BLOCKS = 1_000_000
#: deflate cannot compress by more than this ratio: records beyond file size × this cannot be in the file
MAX_DEFLATE_RATIO = 1032
_HEAD = struct.Struct("<4s4xQQ")  # id, reserved, length, link count
_CG_DATA = struct.Struct("<QQHH4xII")  # record id, cycle count, flags, path separator, reserved, data bytes, inval bytes


class _Walk:
    def __init__(self, p: Path, fh: BinaryIO, size: int) -> None:
        self.p, self.fh, self.size, self.blocks = p, fh, size, 0

    def fail(self, what: str) -> None:
        raise ReaderError(f"{self.p}: the MDF file's block graph is broken: {what} — not read (asammdf would loop or "
                          f"run out of memory on it); re-copy it from the logger", file=str(self.p), format="mdf")

    def block(self, addr: int, kind: bytes, n_links: int) -> tuple[list[int], int]:
        """The links of the block at ``addr`` (checked to be a ``kind`` block inside the file) and its length."""
        self.blocks += 1
        if self.blocks > MAX_BLOCKS:
            self.fail(f"more than {MAX_BLOCKS:,} blocks")
        if addr + _HEAD.size > self.size:
            raise ReaderError(f"{self.p}: the MDF file is truncated: a block it links to (0x{addr:X}) lies past the "
                              f"end of its {self.size} bytes — re-copy it from the logger", file=str(self.p),
                              format="mdf")
        if addr < 64:
            self.fail(f"a link to byte {addr} (0x{addr:X}), inside the file's identification block")
        self.fh.seek(addr)
        bid, length, links = _HEAD.unpack(self.fh.read(_HEAD.size))
        if bid != kind:
            self.fail(f"the block at 0x{addr:X} is {bid!r}, where a {kind.decode()} block was linked")
        if addr + length > self.size and length >= _HEAD.size:
            raise ReaderError(f"{self.p}: the MDF file is truncated: the {kind.decode()} block at 0x{addr:X} ends at "
                              f"byte {addr + length}, past the end of its {self.size} bytes — re-copy it from the "
                              f"logger", file=str(self.p), format="mdf")
        if links < n_links or length < _HEAD.size + 8 * links:
            self.fail(f"the {kind.decode()} block at 0x{addr:X} (length {length}, {links} links) does not fit the file")
        return list(struct.unpack(f"<{links}Q", self.fh.read(8 * links))), length

    def chain(self, first: int, kind: bytes, n_links: int, what: str) -> list[tuple[int, list[int]]]:
        """The blocks of one chain (``next`` is link 0) from ``first``; a loop is an error."""
        out: list[tuple[int, list[int]]] = []
        seen: set[int] = set()
        addr = first
        while addr:
            if addr in seen:
                self.fail(f"a loop: the {what} chain comes back to the block at 0x{addr:X} "
                          f"(after {len(out)} block(s))")
            seen.add(addr)
            links, _length = self.block(addr, kind, n_links)
            out.append((addr, links))
            addr = links[0]
        return out


def check_block_graph(p: Path) -> None:
    """Walk the DG → CG → CN chains of an MDF 4 file; ReaderError on a loop, a bad link or an impossible size."""
    size = p.stat().st_size
    with p.open("rb") as fh:
        ident = fh.read(64)
        if len(ident) < 64 or not ident[8:9].isdigit() or int(ident[8:9]) < 4:
            return  # MDF 3 (or not MDF at all: the reader says so)
        w = _Walk(p, fh, size)
        hd_links, _ = w.block(64, b"##HD", 1)
        for g, (_dg, dg_links) in enumerate(w.chain(hd_links[0], b"##DG", 4, "data group")):
            fh.seek(_dg + _HEAD.size + 8 * len(dg_links))
            raw = fh.read(1)
            record_id_bytes = raw[0] if raw else 0
            for c, (cg, cg_links) in enumerate(w.chain(dg_links[1], b"##CG", 6, f"channel group of data group {g}")):
                fh.seek(cg + _HEAD.size + 8 * len(cg_links))
                data = fh.read(_CG_DATA.size)
                if len(data) < _CG_DATA.size:
                    w.fail(f"channel group {c} of data group {g} is cut off")
                _rid, cycles, flags, _sep, data_bytes, inval_bytes = _CG_DATA.unpack(data)
                record = record_id_bytes + data_bytes + inval_bytes
                if not flags & 0x1 and cycles * record > max(size, 1 << 20) * MAX_DEFLATE_RATIO:
                    w.fail(f"channel group {c} of data group {g} claims {cycles:,} records of {record} bytes "
                           f"({cycles * record:,} bytes), which a file of {size:,} bytes cannot hold even compressed")
                w.chain(cg_links[1], b"##CN", 8, f"channel list of channel group {c} of data group {g}")


__all__ = ["MAX_BLOCKS", "check_block_graph"]

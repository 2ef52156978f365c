"""The refresh's landing-file sha256 cache (tasks.refresh.step.ShaCache): hashes a file again only when it changed."""

from __future__ import annotations

import hashlib
import os

from tasks.refresh.step import ShaCache


def test_a_cached_sha256_is_reused_until_the_file_changes_size_or_time(tmp_path):
    root = tmp_path / "wh"
    root.mkdir()
    f = tmp_path / "day.csv"
    f.write_bytes(b"t,v\n0,1\n")
    cache = ShaCache.load(str(root))
    assert cache.sha256(str(f)) == hashlib.sha256(b"t,v\n0,1\n").hexdigest()
    cache.save()
    again = ShaCache.load(str(root))
    st = f.stat()
    again.rows[str(f)] = (st.st_size, st.st_mtime_ns, "cached")  # a hit returns the stored value, unread
    assert again.sha256(str(f)) == "cached" and not again.changed
    f.write_bytes(b"t,v\n0,2\n")  # same size, new time: read again
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert again.sha256(str(f)) == hashlib.sha256(b"t,v\n0,2\n").hexdigest() and again.changed


def test_an_object_store_warehouse_or_an_unreadable_cache_hashes_every_time(tmp_path):
    f = tmp_path / "day.csv"
    f.write_bytes(b"x")
    remote = ShaCache.load("s3://bucket/wh")
    assert remote.sha256(str(f)) == hashlib.sha256(b"x").hexdigest()
    remote.save()  # nowhere to write: nothing happens
    (tmp_path / ShaCache.NAME).write_bytes(b"not parquet")
    assert ShaCache.load(str(tmp_path)).rows == {}

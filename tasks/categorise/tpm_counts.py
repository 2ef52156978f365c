"""A category's transition counts, stored so that the next TPM adds its new drives' counts to them.

Why counts add up
-----------------
A TPM is the table of transition counts c(s → s') of a set of drives D (:mod:`tasks.markov.tpm`);
transitions are counted inside drives only, so for two disjoint sets of drives

    c_{D ∪ E}(s → s') = c_D(s → s') + c_E(s → s'),

and the probabilities p(s' | s) = c(s → s') / Σ_s'' c(s → s'') follow from the summed counts. The
one thing that is not additive is the state *numbering*: a TPM numbers its states on the smallest
grid covering its samples (s = i · n_accel + j − m0, with m0 the smallest acceleration bin seen),
so the grid of D ∪ E can be wider than D's. The counts are therefore kept on the **absolute** grid,
speed bin i = ⌊v / w + ½⌋ and acceleration bin j = ⌊a / b + ½⌋ (w, b the bin widths [m/s],
[m/s²]), where they add row by row; :meth:`TransitionCounts.to_tpm` numbers them on the bounding
box of the visited states, which is the grid :func:`tasks.markov.tpm.build_tpm` would choose for
the same samples (every sample is a visited state: a source, a target, or the only sample of a
one-sample drive, which the counts keep as a *visited-only* state).

Stored as ``<warehouse>/tpm/<tpm_id>.counts.parquet`` (:data:`schemas.stats.TPM_COUNTS_SCHEMA`, the
header in the schema metadata): one file per TPM id, so per (category, dataset version, bins),
immutable like the TPM beside it. :func:`tasks.categorise.tpm_store.get_or_build_tpm` reads the
latest earlier counts of the same category definition and bins, checks that the drives they count
are exactly the current members present at that version (sha256 of their ids), and counts only
the drives added since (``tests/test_tpm_incremental.py``: the counts-updated TPM equals the one
rebuilt from all samples, count for count and meta for meta).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from equicycle.errors import InputError
from equicycle.units import KMH
from schemas.stats import TPM_COUNTS_SCHEMA
from tasks.markov.tpm import DEAD_END_POLICY, TransitionMatrix, build_tpm_chunked, file_exists, is_uri

IntArray = npt.NDArray[np.int64]
META_KEY = b"equicycle.tpm_counts"
FORMAT_VERSION = 1
_EMPTY = np.zeros(0, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class TransitionCounts:
    """Transition counts of a set of drives on the absolute (speed bin, acceleration bin) grid.

    speed_bin_kmh, accel_bin_mps2, dt_s : the bins [km/h], [m/s²] and sample time [s] they were counted with.
    src_i, src_j, dst_i, dst_j, count : one entry per observed (from, to) pair, sorted, no repeats.
    lone_i, lone_j : states visited only as the single sample of a one-sample drive.
    n_drives, n_samples : the drives counted and their samples.
    """

    speed_bin_kmh: float
    accel_bin_mps2: float
    dt_s: float
    src_i: IntArray
    src_j: IntArray
    dst_i: IntArray
    dst_j: IntArray
    count: IntArray
    lone_i: IntArray = field(default_factory=lambda: _EMPTY)
    lone_j: IntArray = field(default_factory=lambda: _EMPTY)
    n_drives: int = 0
    n_samples: int = 0

    @property
    def n_transitions(self) -> int:
        return int(self.count.sum())

    def __add__(self, other: TransitionCounts) -> TransitionCounts:
        """The counts of both sets of drives (disjoint sets: the caller's promise), summed pair by pair."""
        if (self.speed_bin_kmh, self.accel_bin_mps2, self.dt_s) != (other.speed_bin_kmh, other.accel_bin_mps2,
                                                                    other.dt_s):
            raise InputError(f"cannot add transition counts of other bins or sample times ({self.speed_bin_kmh} km/h, "
                             f"{self.accel_bin_mps2} m/s², {self.dt_s} s against {other.speed_bin_kmh}, "
                             f"{other.accel_bin_mps2}, {other.dt_s})", where="TransitionCounts")
        cat = [np.concatenate([getattr(self, k), getattr(other, k)])
               for k in ("src_i", "src_j", "dst_i", "dst_j", "count")]
        keys, cnt = _group_sum(np.stack(cat[:4]), cat[4])
        lone = np.unique(np.stack([np.concatenate([self.lone_i, other.lone_i]),
                                   np.concatenate([self.lone_j, other.lone_j])]), axis=1)
        return TransitionCounts(self.speed_bin_kmh, self.accel_bin_mps2, self.dt_s, *keys, cnt, lone[0], lone[1],
                                self.n_drives + other.n_drives, self.n_samples + other.n_samples)

    def to_tpm(self, **meta: Any) -> TransitionMatrix:
        """The TPM of these counts on the bounding box of the visited states, with
        :func:`~tasks.markov.tpm.build_tpm`'s metadata (``meta`` added, as there)."""
        vi = np.concatenate([self.src_i, self.dst_i, self.lone_i])
        vj = np.concatenate([self.src_j, self.dst_j, self.lone_j])
        if vi.size == 0:
            raise InputError("TransitionCounts.to_tpm: no drives counted", where="TransitionCounts")
        m0, n_speed = int(vj.min()), int(vi.max()) + 1
        n_accel = int(vj.max()) - m0 + 1
        src = self.src_i * n_accel + (self.src_j - m0)
        dst = self.dst_i * n_accel + (self.dst_j - m0)
        order = np.lexsort((dst, src))
        n_states = n_speed * n_accel
        indptr = np.zeros(n_states + 1, dtype=np.int64)
        np.cumsum(np.bincount(src, minlength=n_states), out=indptr[1:])
        n_visited = int(np.unique(vi * n_accel + (vj - m0)).size)
        info = dict(meta)
        info.update({
            "n_drives": int(self.n_drives), "n_samples": int(self.n_samples), "n_transitions": self.n_transitions,
            "n_states": n_visited, "n_states_visited": n_visited,
            "n_states_live": int(np.count_nonzero(np.diff(indptr))),
            "speed_bin_kmh": float(self.speed_bin_kmh), "accel_bin_mps2": float(self.accel_bin_mps2),
            "dt_s": float(self.dt_s), "dead_end_policy": DEAD_END_POLICY,
            "accel_definition": "forward difference, last sample 0",
            "binning": "round to nearest: speed i*w, accel (m0+j)*b; speed bin 0 = standstill",
        })
        b = float(self.accel_bin_mps2)
        return TransitionMatrix(speed_bin_mps=float(self.speed_bin_kmh * KMH), accel_bin_mps2=b, n_speed=n_speed,
                                accel_min_mps2=float((m0 - 0.5) * b), n_accel=n_accel, indptr=indptr,
                                indices=dst[order].astype(np.int64), counts=self.count[order].astype(np.int64),
                                meta=info)


def _group_sum(keys: IntArray, count: IntArray) -> tuple[IntArray, IntArray]:
    """(unique key columns sorted, summed counts) of the stacked key rows ``keys`` (4 × n)."""
    if keys.shape[1] == 0:
        return keys.astype(np.int64), count.astype(np.int64)
    order = np.lexsort(keys[::-1])
    k = keys[:, order]
    first = np.r_[True, np.any(k[:, 1:] != k[:, :-1], axis=0)]
    starts = np.flatnonzero(first)
    return k[:, starts].astype(np.int64), np.add.reduceat(count[order], starts).astype(np.int64)


def counts_of(tpm: TransitionMatrix, lone: Sequence[tuple[int, int]] = ()) -> TransitionCounts:
    """The counts of a built TPM on the absolute grid; ``lone``: the (speed bin, acceleration bin) of
    its one-sample drives (a TPM does not keep them apart from its other visited states)."""
    src = np.repeat(np.arange(tpm.n_states, dtype=np.int64), np.diff(tpm.indptr))
    m0 = tpm.accel_offset
    si, sj = np.divmod(src, tpm.n_accel)
    di, dj = np.divmod(tpm.indices.astype(np.int64), tpm.n_accel)
    keys, cnt = _group_sum(np.stack([si, sj + m0, di, dj + m0]), tpm.counts.astype(np.int64))
    la = np.unique(np.asarray(list(lone), dtype=np.int64).reshape(-1, 2), axis=0).T
    m = tpm.meta
    return TransitionCounts(float(m["speed_bin_kmh"]), float(m["accel_bin_mps2"]), float(m["dt_s"]), *keys, cnt,
                            la[0], la[1], int(m["n_drives"]), int(m["n_samples"]))


def count_chunks(chunks: Iterable[Sequence[np.ndarray]], dt_s: float = 1.0, speed_bin_kmh: float = 1.0,
                 accel_bin_mps2: float = 0.2, **meta: Any) -> tuple[TransitionMatrix, TransitionCounts]:
    """(TPM, counts) of the drives of ``chunks`` [m/s]: the TPM from
    :func:`~tasks.markov.tpm.build_tpm_chunked` (one chunk in memory at a time), its counts on the
    absolute grid with the one-sample drives' states noted on the way."""
    lone: list[tuple[int, int]] = []
    w = speed_bin_kmh * KMH

    def noted(chunks: Iterable[Sequence[np.ndarray]]) -> Iterator[list[np.ndarray]]:
        for chunk in chunks:
            drives = [np.asarray(d, dtype=float).reshape(-1) for d in chunk]
            lone.extend((int(np.floor(d[0] / w + 0.5)), 0) for d in drives if d.size == 1)
            yield drives

    tpm = build_tpm_chunked(noted(chunks), dt_s=dt_s, speed_bin_kmh=speed_bin_kmh, accel_bin_mps2=accel_bin_mps2,
                            **meta)
    return tpm, counts_of(tpm, lone)


# ------------------------------------------------------------------------------------- storage
def counts_path(tpm_path: str) -> str:
    """The counts file beside the TPM file ``<id>.parquet``: ``<id>.counts.parquet``."""
    return tpm_path[: -len(".parquet")] + ".counts.parquet" if tpm_path.endswith(".parquet") else tpm_path + ".counts"


def save_counts(path: str | Path, counts: TransitionCounts, header: dict[str, Any]) -> str:
    """Write ``counts`` (schema :data:`~schemas.stats.TPM_COUNTS_SCHEMA`; ``header`` — the TPM id,
    the members' hash — and the bins, sizes in the schema metadata) to a local path or a URI."""
    n_lone = int(counts.lone_i.size)
    none = pa.nulls(n_lone, pa.int32())
    hdr = {"format_version": FORMAT_VERSION, "speed_bin_kmh": counts.speed_bin_kmh,
           "accel_bin_mps2": counts.accel_bin_mps2, "dt_s": counts.dt_s, "n_drives": counts.n_drives,
           "n_samples": counts.n_samples, **header}
    schema = TPM_COUNTS_SCHEMA.with_metadata({**(TPM_COUNTS_SCHEMA.metadata or {}),
                                              META_KEY: json.dumps(hdr, sort_keys=True).encode()})
    cols = [pa.concat_arrays([pa.array(a, pa.int32()), pa.array(b, pa.int32())]) if n_lone else pa.array(a, pa.int32())
            for a, b in ((counts.src_i, counts.lone_i), (counts.src_j, counts.lone_j))]
    cols += [pa.concat_arrays([pa.array(a, pa.int32()), none]) for a in (counts.dst_i, counts.dst_j)]
    cols.append(pa.array(np.concatenate([counts.count, np.zeros(n_lone, np.int64)]), pa.int64()))
    tbl = pa.Table.from_arrays(cols, schema=schema)
    if is_uri(path):
        fs, where = pafs.FileSystem.from_uri(str(path))
        pq.write_table(tbl, where, filesystem=fs)
        return str(path)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    pq.write_table(tbl, tmp)
    tmp.replace(p)
    return str(p)


def load_counts(path: str | Path) -> tuple[TransitionCounts, dict[str, Any]]:
    """(counts, header) of a counts file; :class:`InputError` when it is missing or not one."""
    if not file_exists(path):
        raise InputError(f"no transition counts at {path}", where=str(path))
    try:
        if is_uri(path):
            fs, where = pafs.FileSystem.from_uri(str(path))
            tbl = pq.read_table(where, filesystem=fs)
        else:
            tbl = pq.read_table(Path(path))
        hdr = json.loads(tbl.schema.metadata[META_KEY])
    except (KeyError, TypeError, ValueError, pa.ArrowException) as exc:
        raise InputError(f"{path} is not an equicycle transition-counts file ({exc})", where=str(path)) from None
    col = {n: tbl[n].to_numpy(zero_copy_only=False) for n in ("speed_bin_from", "accel_bin_from", "count")}
    lone = tbl["speed_bin_to"].is_null().to_numpy(zero_copy_only=False)
    to_i = tbl["speed_bin_to"].fill_null(0).to_numpy().astype(np.int64)
    to_j = tbl["accel_bin_to"].fill_null(0).to_numpy().astype(np.int64)
    fi, fj = col["speed_bin_from"].astype(np.int64), col["accel_bin_from"].astype(np.int64)
    c = TransitionCounts(float(hdr["speed_bin_kmh"]), float(hdr["accel_bin_mps2"]), float(hdr["dt_s"]),
                         fi[~lone], fj[~lone], to_i[~lone], to_j[~lone], col["count"][~lone].astype(np.int64),
                         fi[lone], fj[lone], int(hdr["n_drives"]), int(hdr["n_samples"]))
    return c, hdr

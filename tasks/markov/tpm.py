"""Transition probability matrix (TPM) of the speed–acceleration Markov chain (METHOD §5).

State
-----
Every 1-Hz sample k of a drive is a state x_k = (v_k, a_k) with the *forward-difference*
acceleration (the acceleration the vehicle is about to apply)::

    a_k = (v_{k+1} − v_k) / Δt      for k < n−1,      a_{n−1} = 0 (the drive's last sample)

Transitions are counted k → k+1 for k = 0 … n−2 inside each drive, never across drives, so a
set of drives with N samples in total and D drives gives exactly N − D transitions.

Binning (round to the nearest grid value, so every state value is its bin's centre)
-------------------------------------------------------------------------------------
With w = speed bin [m/s] (default 1 km/h = 1/3.6 m/s) and b = acceleration bin [m/s²]
(default 0.2)::

    speed bin   i = floor(v / w + ½)                 bin i holds [(i − ½) w, (i + ½) w),
                                                     value speed_of = i · w
    accel bin   j = floor(a / b + ½) − m0            bin j holds [accel_min + j b, accel_min + (j+1) b),
                                                     value accel_of = (m0 + j) · b
    state       s = i · n_accel + j

``accel_min_mps2 = (m0 − ½) b`` is the lower edge of acceleration bin 0; m0 is the smallest
rounded acceleration seen in the data. Speed bin 0 holds [0, w/2) (speeds are ≥ 0) and its value
is exactly 0: **speed bin 0 is standstill**, and the state (0, 0) — ``tpm.idle_state`` — is the
idle state the generator starts from. ``n_speed`` and ``n_accel`` are the smallest grid covering
every observed sample.

Playback (how a state sequence becomes a speed trace)
-----------------------------------------------------
A state sequence s_0, s_1, … is played back as the speed trace ``v_n = speed_of(s_n)``
(:meth:`TransitionMatrix.trace`). The acceleration component is the chain's memory: in the data
``accel_of(s_n)·Δt`` equals ``v_{n+1} − v_n`` to within one acceleration bin, so the next state's
speed follows v_{n+1} ≈ v_n + a_n Δt up to binning (|error| ≤ w + b Δt / 2). A drive's own state
sequence (:func:`drive_states`) therefore reproduces the drive to within w/2 at every sample.

Dead ends
---------
A state with no outgoing transitions (typically a state seen only as some drive's last sample)
is a *dead end*; its row in ``counts``/``probs`` is empty and it is never a source. Policy
``"reroute-same-speed"`` (recorded in ``meta["dead_end_policy"]``): a generator that lands in a
dead end continues from :meth:`TransitionMatrix.reroute` of it — the live state (one with
outgoing transitions) in the **same speed bin** with the nearest acceleration (ties → the smaller
|a|); if that speed bin has no live state, the nearest speed bin that has one (ties → the lower
speed), again with the nearest acceleration. Speed is kept, so the played-back trace stays
continuous; only the acceleration memory is replaced. The stored counts stay the observed ones.

Storage
-------
:meth:`TransitionMatrix.save` writes a sparse Parquet file: one row per observed (from, to)
pair, columns ``state_from``, ``state_to``, ``count``, sorted; binning and ``meta`` go into the
schema metadata under ``equicycle.tpm`` as JSON. :meth:`TransitionMatrix.load` reads it back
exactly.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from equicycle.errors import CycleError, InputError
from equicycle.units import KMH

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

DEAD_END_POLICY = "reroute-same-speed"
META_KEY = b"equicycle.tpm"
FORMAT_VERSION = 1


def _bin(x: npt.ArrayLike, width: float) -> IntArray:
    """Nearest grid index floor(x/width + ½) (half-way values go up, deterministically)."""
    return np.floor(np.asarray(x, dtype=float) / width + 0.5).astype(np.int64)


@dataclass(frozen=True, eq=False)
class TransitionMatrix:
    """Sparse (CSR) transition counts between (speed, acceleration) states.

    speed_bin_mps : speed bin width w. [m/s]
    accel_bin_mps2 : acceleration bin width b. [m/s²]
    n_speed : number of speed bins (bin i has value i·w; bin 0 is standstill).
    accel_min_mps2 : lower edge of acceleration bin 0. [m/s²]
    n_accel : number of acceleration bins.
    indptr : CSR row pointers over states, int64, length n_states + 1.
    indices : next-state ids, sorted within each row.
    counts : observed transitions, int64, aligned with ``indices``.
    meta : category, dataset_version, n_drives, n_transitions, bins, tpm_id, dead_end_policy…
    """

    speed_bin_mps: float
    accel_bin_mps2: float
    n_speed: int
    accel_min_mps2: float
    n_accel: int
    indptr: IntArray
    indices: IntArray
    counts: IntArray
    meta: dict[str, Any] = field(default_factory=dict)

    # ---------------------------------------------------------------- grid
    @property
    def n_states(self) -> int:
        """Size of the state grid n_speed · n_accel (most states are never visited)."""
        return int(self.n_speed * self.n_accel)

    @property
    def accel_offset(self) -> int:
        """m0: accel bin j has value (m0 + j)·b."""
        return int(round(self.accel_min_mps2 / self.accel_bin_mps2 + 0.5))

    @property
    def idle_state(self) -> int:
        """The standstill state (v, a) = (0, 0); raises if 0 m/s² is outside the grid."""
        return int(self.state_of(0.0, 0.0))

    def state_of(self, v_mps: npt.ArrayLike, a_mps2: npt.ArrayLike, clip: bool = False) -> IntArray:
        """State id(s) of speed(s) [m/s] and acceleration(s) [m/s²].

        Values outside the grid raise :class:`InputError` unless ``clip=True`` (then they map to
        the nearest edge bin).
        """
        i = _bin(v_mps, self.speed_bin_mps)
        j = _bin(a_mps2, self.accel_bin_mps2) - self.accel_offset
        if clip:
            i = np.clip(i, 0, self.n_speed - 1)
            j = np.clip(j, 0, self.n_accel - 1)
        else:
            bad = (i < 0) | (i >= self.n_speed) | (j < 0) | (j >= self.n_accel)
            if np.any(bad):
                raise InputError(
                    f"TPM state_of: (v, a) outside the TPM grid (speed 0…{(self.n_speed - 0.5) * self.speed_bin_mps:.3f}"
                    f" m/s, accel {self.accel_min_mps2:.3f}…{self.accel_min_mps2 + self.n_accel * self.accel_bin_mps2:.3f}"
                    f" m/s²) for {int(np.sum(bad))} value(s); pass clip=True to map them to the edge bins",
                    where="TransitionMatrix.state_of")
        s = i * self.n_accel + j
        return s if s.ndim else np.int64(s)

    def speed_bin_of(self, state: npt.ArrayLike) -> IntArray:
        return np.asarray(state, dtype=np.int64) // self.n_accel

    def accel_bin_of(self, state: npt.ArrayLike) -> IntArray:
        return np.asarray(state, dtype=np.int64) % self.n_accel

    def speed_of(self, state: npt.ArrayLike) -> FloatArray:
        """Speed value (bin centre) of state(s) [m/s]; speed bin 0 is exactly 0."""
        return self.speed_bin_of(state) * self.speed_bin_mps

    def accel_of(self, state: npt.ArrayLike) -> FloatArray:
        """Acceleration value (bin centre) of state(s) [m/s²]."""
        return (self.accel_bin_of(state) + self.accel_offset) * self.accel_bin_mps2

    def trace(self, states: npt.ArrayLike) -> FloatArray:
        """Played-back speed trace of a state sequence: v_n = speed_of(s_n) [m/s]."""
        return self.speed_of(states).astype(float)

    # ---------------------------------------------------------------- rows
    def row_sums(self) -> IntArray:
        """Outgoing transitions per state (= samples in that state that have a successor)."""
        c = np.concatenate([[0], np.cumsum(self.counts)])
        return c[self.indptr[1:]] - c[self.indptr[:-1]]

    def probs(self) -> FloatArray:
        """Transition probabilities aligned with ``indices`` (counts / row sums) [-]."""
        rs = np.repeat(self.row_sums(), np.diff(self.indptr))
        return self.counts / rs

    def successors(self, state: int) -> tuple[IntArray, FloatArray]:
        """(next states, probabilities) of one state; empty for a dead end."""
        lo, hi = int(self.indptr[state]), int(self.indptr[state + 1])
        c = self.counts[lo:hi]
        return self.indices[lo:hi], c / c.sum() if hi > lo else c.astype(float)

    def to_scipy(self):
        """The counts as a ``scipy.sparse.csr_matrix`` (n_states × n_states)."""
        from scipy.sparse import csr_matrix

        return csr_matrix((self.counts, self.indices, self.indptr), shape=(self.n_states, self.n_states))

    def occupancy(self) -> IntArray:
        """Samples per state, counting every sample that has a successor (row sums)."""
        return self.row_sums()

    def live_states(self) -> IntArray:
        """States with at least one outgoing transition."""
        return np.flatnonzero(np.diff(self.indptr) > 0)

    def dead_ends(self) -> IntArray:
        """Visited states (targets of some transition) without outgoing transitions."""
        visited = np.zeros(self.n_states, dtype=bool)
        visited[self.indices] = True
        return np.flatnonzero(visited & (np.diff(self.indptr) == 0))

    def reroute(self, state: npt.ArrayLike) -> IntArray:
        """Dead-end policy ``reroute-same-speed`` (module docstring); live states map to themselves."""
        s = np.atleast_1d(np.asarray(state, dtype=np.int64))
        live = np.diff(self.indptr) > 0
        if not live.any():
            raise InputError("TPM has no transitions at all; nothing to reroute to", where="TransitionMatrix.reroute")
        out = s.copy()
        need = ~live[s]
        if need.any():
            grid = live.reshape(self.n_speed, self.n_accel)
            speed_live = np.flatnonzero(grid.any(axis=1))
            acc_val = (np.arange(self.n_accel) + self.accel_offset) * self.accel_bin_mps2
            for k in np.flatnonzero(need):
                i, j = divmod(int(s[k]), self.n_accel)
                # nearest live speed bin (ties → lower speed)
                ii = int(speed_live[np.lexsort((speed_live, np.abs(speed_live - i)))[0]])
                cand = np.flatnonzero(grid[ii])
                # nearest acceleration, ties → smaller |a| (then the lower a)
                order = np.lexsort((cand, np.abs(acc_val[cand]), np.abs(cand - j)))
                out[k] = ii * self.n_accel + int(cand[order[0]])
        return out if np.ndim(state) else out[0]

    # ---------------------------------------------------------------- comparison / io
    def equals(self, other: TransitionMatrix, meta: bool = False) -> bool:
        """Same grid and same counts (and, with ``meta=True``, the same metadata)."""
        same = (self.speed_bin_mps == other.speed_bin_mps and self.accel_bin_mps2 == other.accel_bin_mps2
                and self.n_speed == other.n_speed and self.n_accel == other.n_accel
                and self.accel_min_mps2 == other.accel_min_mps2
                and np.array_equal(self.indptr, other.indptr) and np.array_equal(self.indices, other.indices)
                and np.array_equal(self.counts, other.counts))
        return same and (not meta or self.meta == other.meta)

    def header(self) -> dict[str, Any]:
        return {"format_version": FORMAT_VERSION, "speed_bin_mps": self.speed_bin_mps,
                "accel_bin_mps2": self.accel_bin_mps2, "n_speed": self.n_speed,
                "accel_min_mps2": self.accel_min_mps2, "n_accel": self.n_accel, "meta": self.meta}

    def save(self, path: str | Path) -> str | Path:
        """Write the sparse Parquet file (see module docstring) to a local path or a URI that
        pyarrow's filesystems support (``s3://``, ``file://`` …); returns where it went."""
        src = np.repeat(np.arange(self.n_states, dtype=np.int64), np.diff(self.indptr))
        schema = pa.schema(
            [pa.field("state_from", pa.int64(), nullable=False, metadata={"unit": "", "doc": "source state id"}),
             pa.field("state_to", pa.int64(), nullable=False, metadata={"unit": "", "doc": "next state id"}),
             pa.field("count", pa.int64(), nullable=False, metadata={"unit": "", "doc": "observed transitions"})],
            metadata={META_KEY: json.dumps(self.header(), sort_keys=True).encode(), b"equicycle.kind": b"tpm"})
        tbl = pa.table({"state_from": src, "state_to": self.indices.astype(np.int64), "count": self.counts},
                       schema=schema)
        out = write_parquet(tbl, path)
        return out if is_uri(path) else Path(out)

    @classmethod
    def load(cls, path: str | Path) -> TransitionMatrix:
        """Read a TPM file from a local path or a URI (``s3://`` …)."""
        if not file_exists(path):
            raise InputError(f"TPM file {path} does not exist; build it with `equicycle tpm build`", where=str(path))
        try:
            tbl = read_parquet(path)
            hdr = json.loads(tbl.schema.metadata[META_KEY])
        except (KeyError, TypeError, ValueError, pa.ArrowException) as exc:
            raise InputError(f"{path} is not an equicycle TPM file ({exc})", where=str(path)) from None
        n_states = int(hdr["n_speed"]) * int(hdr["n_accel"])
        src = tbl.column("state_from").to_numpy()
        indptr = np.zeros(n_states + 1, dtype=np.int64)
        np.cumsum(np.bincount(src, minlength=n_states), out=indptr[1:])
        return cls(speed_bin_mps=float(hdr["speed_bin_mps"]), accel_bin_mps2=float(hdr["accel_bin_mps2"]),
                   n_speed=int(hdr["n_speed"]), accel_min_mps2=float(hdr["accel_min_mps2"]),
                   n_accel=int(hdr["n_accel"]), indptr=indptr,
                   indices=tbl.column("state_to").to_numpy().astype(np.int64),
                   counts=tbl.column("count").to_numpy().astype(np.int64), meta=dict(hdr["meta"]))


def write_parquet(tbl: pa.Table, path: str | Path) -> str:
    """Write ``tbl`` to a local path (through a temporary file renamed into place) or a URI that pyarrow's
    filesystems support (``s3://``, ``file://`` …: one PUT of the whole file is atomic); returns where."""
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


def read_parquet(path: str | Path) -> pa.Table:
    """The Parquet file at a local path or a URI."""
    if is_uri(path):
        fs, where = pafs.FileSystem.from_uri(str(path))
        return pq.read_table(where, filesystem=fs)
    return pq.read_table(Path(path))


def is_uri(path: str | Path) -> bool:
    """``scheme://…`` (an object store or ``file://``), not a plain local path."""
    return "://" in str(path)


def file_exists(path: str | Path) -> bool:
    """Whether a local path or a URI names an existing file."""
    if not is_uri(path):
        return Path(path).is_file()
    fs, where = pafs.FileSystem.from_uri(str(path))
    return fs.get_file_info(where).type == pafs.FileType.File


# ------------------------------------------------------------------------------------- build
def forward_accel(v: npt.ArrayLike, dt_s: float = 1.0) -> FloatArray:
    """a_k = (v_{k+1} − v_k)/Δt, with a_{n−1} = 0 for the last sample [m/s²]."""
    v = np.asarray(v, dtype=float)
    a = np.zeros_like(v)
    a[:-1] = np.diff(v) / dt_s
    return a


def _concat(drives: Iterable[np.ndarray], where: str) -> tuple[FloatArray, IntArray]:
    parts, lengths = [], []
    for d in drives:
        arr = np.asarray(d, dtype=float).reshape(-1)
        if arr.size:
            parts.append(arr)
            lengths.append(arr.size)
    if not parts:
        raise InputError(f"{where}: no drives (or only empty ones) to build a TPM from; "
                         "check the category and dataset version", where=where)
    v = np.concatenate(parts)
    lengths_a = np.asarray(lengths, dtype=np.int64)
    lo, hi = v.min(), v.max()
    if not (np.isfinite(lo) and np.isfinite(hi) and lo >= 0):
        bad = ~np.isfinite(v) | (v < 0)
        k = int(np.flatnonzero(bad)[0])
        n = int(np.searchsorted(np.cumsum(lengths_a), k, side="right"))
        kind = "negative" if np.isfinite(v[k]) else "NaN or infinite"
        raise CycleError(f"{where}: drive #{n} has {kind} speeds ({int(bad.sum())} bad samples in all); "
                         "speeds must be finite and ≥ 0 m/s", where=where, drive=n)
    return v, lengths_a


def _bin_into(x: FloatArray, width: float, buf: FloatArray) -> IntArray:
    """:func:`_bin` with one scratch buffer (same arithmetic, so the same bits)."""
    np.divide(x, width, out=buf)
    buf += 0.5
    np.floor(buf, out=buf)
    return buf.astype(np.int64)


#: build with a dense bincount over (visited × visited) keys up to this many cells, else sort
_DENSE_MAX = 1 << 25


def _sample_states(v: FloatArray, ends: IntArray, dt_s: float, w: float,
                   accel_bin_mps2: float) -> tuple[IntArray, int, int, int]:
    """(state of every sample, n_speed, n_accel, m0): speed bin i and forward-acceleration bin j − m0
    (each drive's last sample accelerates 0), state i·n_accel + j, with one scratch buffer."""
    a = np.empty_like(v)
    np.subtract(v[1:], v[:-1], out=a[:-1])
    if dt_s != 1.0:
        a[:-1] /= dt_s
    a[ends] = 0.0
    buf = np.empty_like(v)
    i = _bin_into(v, w, buf)
    jr = _bin_into(a, accel_bin_mps2, buf)
    del a, buf
    m0 = int(jr.min())
    jr -= m0
    n_speed = int(i.max()) + 1
    n_accel = int(jr.max()) + 1
    i *= n_accel
    i += jr
    return i, n_speed, n_accel, m0


def _count_transitions(s: IntArray, n_states: int, cross: IntArray) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """(visited states, rows, cols, counts) of the transitions s[k] → s[k+1], but those at ``cross`` (from one
    drive into the next): a dense ``np.bincount`` over the visited states when visited² ≤ 2²⁵ cells, a
    sort-based ``np.unique`` over int64 keys otherwise."""
    occ = np.bincount(s, minlength=n_states)
    visited = np.flatnonzero(occ)
    nv = int(visited.size)
    if nv * nv <= _DENSE_MAX:
        lut = np.zeros(n_states, dtype=np.int64)
        lut[visited] = np.arange(nv)
        c = lut[s]
        key = c[:-1] * nv
        key += c[1:]
        key[cross] = nv * nv  # sentinel bin, dropped
        dense = np.bincount(key, minlength=nv * nv + 1)[:-1]
        nz = np.flatnonzero(dense)
        return visited, visited[nz // nv], visited[nz % nv], dense[nz]
    key = s[:-1] * n_states
    key += s[1:]
    key[cross] = -1
    keys, cnt = np.unique(key, return_counts=True)
    if keys.size and keys[0] == -1:
        keys, cnt = keys[1:], cnt[1:]
    return visited, keys // n_states, keys % n_states, cnt


#: the largest state grid (n_speed · n_accel) a TPM may have: its per-state arrays take about
#: :data:`BYTES_PER_STATE` each, so 10⁷ states are ~0.3 GB
MAX_TPM_STATES = 10_000_000
BYTES_PER_STATE = 32


def check_grid_size(n_speed: int, n_accel: int, speed_bin_kmh: float, accel_bin_mps2: float) -> int:
    """n_speed · n_accel, checked against :data:`MAX_TPM_STATES` before any array of that size is
    made; InputError with the memory it would take and the bin widths that fit otherwise."""
    n = int(n_speed) * int(n_accel)
    if n <= MAX_TPM_STATES:
        return n
    gib = n * BYTES_PER_STATE / 2**30
    scale = (n / MAX_TPM_STATES) ** 0.5
    raise InputError(f"build_tpm: a speed bin of {speed_bin_kmh:g} km/h and an acceleration bin of "
                     f"{accel_bin_mps2:g} m/s² make a grid of {n_speed:,} × {n_accel:,} = {n:,} states "
                     f"(≈ {gib:,.1f} GiB), above the cap of {MAX_TPM_STATES:,}; use wider bins (e.g. "
                     f"--speed-bin-kmh {speed_bin_kmh * scale:.3g} --accel-bin {accel_bin_mps2 * scale:.3g})",
                     where="build_tpm", n_states=n)


def build_tpm(drives: Iterable[np.ndarray], dt_s: float = 1.0, speed_bin_kmh: float = 1.0,
              accel_bin_mps2: float = 0.2, **meta: Any) -> TransitionMatrix:
    """Count every within-drive transition of the speed traces ``drives`` [m/s, one array per drive].

    dt_s : sample time of the traces. [s]
    speed_bin_kmh : speed bin width. [km/h]
    accel_bin_mps2 : acceleration bin width. [m/s²]
    meta : stored as ``meta`` (category, dataset_version, tpm_id…); n_drives, n_samples,
        n_transitions, n_states (= n_states_visited, states seen in the data; the grid size is the
        ``n_states`` property), n_states_live, bins and dead_end_policy are added.

    Vectorised: one concatenation, binning with one scratch buffer, then the transition keys
    (from, to) are counted with a dense ``np.bincount`` over the visited states (when
    visited² ≤ 2²⁵ cells) or a sort-based ``np.unique`` over int64 keys otherwise; the pairs
    crossing a drive boundary are masked out, never counted.
    """
    if not (np.isfinite(speed_bin_kmh) and speed_bin_kmh > 0 and np.isfinite(accel_bin_mps2) and accel_bin_mps2 > 0):
        raise InputError(f"build_tpm: bin widths must be positive (speed {speed_bin_kmh!r} km/h, "
                         f"accel {accel_bin_mps2!r} m/s²)", where="build_tpm")
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise InputError(f"build_tpm: sample time dt_s={dt_s!r} s must be positive", where="build_tpm")
    v, lengths = _concat(drives, "build_tpm")
    w = speed_bin_kmh * KMH
    ends = np.cumsum(lengths) - 1  # index of each drive's last sample
    s, n_speed, n_accel, m0 = _sample_states(v, ends, dt_s, w, accel_bin_mps2)
    n_states = check_grid_size(n_speed, n_accel, speed_bin_kmh, accel_bin_mps2)
    n_tr = int(v.size - lengths.size)
    visited, rows, cols, cnt = _count_transitions(s, n_states, ends[:-1])
    indptr = np.zeros(n_states + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n_states), out=indptr[1:])
    assert int(cnt.sum()) == n_tr
    info = dict(meta)
    info.update({
        "n_drives": int(lengths.size), "n_samples": int(v.size), "n_transitions": n_tr,
        "n_states": int(visited.size), "n_states_visited": int(visited.size), "n_states_live": int(np.count_nonzero(np.diff(indptr))),
        "speed_bin_kmh": float(speed_bin_kmh), "accel_bin_mps2": float(accel_bin_mps2), "dt_s": float(dt_s),
        "dead_end_policy": DEAD_END_POLICY, "accel_definition": "forward difference, last sample 0",
        "binning": "round to nearest: speed i*w, accel (m0+j)*b; speed bin 0 = standstill",
    })
    return TransitionMatrix(speed_bin_mps=float(w), accel_bin_mps2=float(accel_bin_mps2), n_speed=n_speed,
                            accel_min_mps2=float((m0 - 0.5) * accel_bin_mps2), n_accel=n_accel,
                            indptr=indptr, indices=cols.astype(np.int64), counts=cnt.astype(np.int64),
                            meta=info)


def build_tpm_chunked(chunks: Iterable[Sequence[np.ndarray]], dt_s: float = 1.0, speed_bin_kmh: float = 1.0,
                      accel_bin_mps2: float = 0.2, **meta: Any) -> TransitionMatrix:
    """:func:`build_tpm` of all the drives of ``chunks`` (an iterable of lists of drives), holding one
    chunk at a time: each chunk is counted on its own grid, then the counts are moved onto the
    common grid (the largest speed bin, the widest acceleration range) and added. Drives are never
    split across chunks, so every count, the grid and the metadata equal :func:`build_tpm` of all
    the drives at once (tested), while memory is bounded by the largest chunk."""
    parts: list[tuple[TransitionMatrix, IntArray]] = []
    for chunk in chunks:
        drives = [np.asarray(d, dtype=float).reshape(-1) for d in chunk]
        drives = [d for d in drives if d.size]
        if not drives:
            continue
        part = build_tpm(drives, dt_s=dt_s, speed_bin_kmh=speed_bin_kmh, accel_bin_mps2=accel_bin_mps2, **meta)
        src = np.repeat(np.arange(part.n_states, dtype=np.int64), np.diff(part.indptr))
        lone = [d for d in drives if d.size == 1]  # a one-sample drive is visited without any transition
        extra = np.atleast_1d(part.state_of(np.concatenate(lone), np.zeros(len(lone)))) if lone else np.zeros(0, np.int64)
        parts.append((part, np.unique(np.concatenate([src, part.indices, np.asarray(extra, np.int64)]))))
    if not parts:
        raise InputError("build_tpm: no drives (or only empty ones) to build a TPM from; check the category and "
                         "dataset version", where="build_tpm")
    if len(parts) == 1:
        return parts[0][0]
    b = float(accel_bin_mps2)
    m0s = [int(round(p.accel_min_mps2 / b + 0.5)) for p, _ in parts]
    m0 = min(m0s)
    n_accel = max(m + p.n_accel for (p, _), m in zip(parts, m0s)) - m0
    n_speed = max(p.n_speed for p, _ in parts)
    n_states = check_grid_size(n_speed, n_accel, parts[0][0].speed_bin_mps / KMH, b)

    def to_global(ids: IntArray, p: TransitionMatrix, m: int) -> IntArray:
        i, j = np.divmod(ids, p.n_accel)
        return i * n_accel + (j + m - m0)

    keys, counts, visited = [], [], []
    for (p, vis), m in zip(parts, m0s):
        src = np.repeat(np.arange(p.n_states, dtype=np.int64), np.diff(p.indptr))
        keys.append(to_global(src, p, m) * n_states + to_global(p.indices, p, m))
        counts.append(p.counts)
        visited.append(to_global(vis, p, m))
    uniq, inv = np.unique(np.concatenate(keys), return_inverse=True)
    cnt = np.bincount(inv, weights=np.concatenate(counts).astype(float)).astype(np.int64)
    rows, cols = uniq // n_states, uniq % n_states
    indptr = np.zeros(n_states + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n_states), out=indptr[1:])
    n_visited = int(np.unique(np.concatenate(visited)).size)
    info = dict(parts[0][0].meta)
    info.update({"n_drives": sum(int(p.meta["n_drives"]) for p, _ in parts),
                 "n_samples": sum(int(p.meta["n_samples"]) for p, _ in parts),
                 "n_transitions": sum(int(p.meta["n_transitions"]) for p, _ in parts),
                 "n_states": n_visited, "n_states_visited": n_visited,
                 "n_states_live": int(np.count_nonzero(np.diff(indptr)))})
    return TransitionMatrix(speed_bin_mps=parts[0][0].speed_bin_mps, accel_bin_mps2=b, n_speed=n_speed,
                            accel_min_mps2=float((m0 - 0.5) * b), n_accel=n_accel, indptr=indptr,
                            indices=cols.astype(np.int64), counts=cnt, meta=info)


def drive_states(tpm: TransitionMatrix, v: npt.ArrayLike, dt_s: float = 1.0, clip: bool = False) -> IntArray:
    """State sequence of one drive on the grid of ``tpm`` (same accel definition as :func:`build_tpm`)."""
    v = np.asarray(v, dtype=float)
    return np.atleast_1d(tpm.state_of(v, forward_accel(v, dt_s), clip=clip))

"""A category's transition counts (:class:`tasks.markov.tpm_counts.TransitionCounts`), stored so that the
next TPM adds its new drives' counts to them.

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
one-sample drive). The counting itself, in one process or on Dask workers, is
:mod:`tasks.markov.tpm_counts`'s; this module stores and reads the counts.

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
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from equicycle.errors import InputError
from schemas.stats import TPM_COUNTS_SCHEMA
from tasks.markov.tpm import file_exists, read_parquet, write_parquet
from tasks.markov.tpm_counts import TransitionCounts

META_KEY = b"equicycle.tpm_counts"
FORMAT_VERSION = 2


def counts_path(tpm_path: str) -> str:
    """The counts file beside the TPM file ``<id>.parquet``: ``<id>.counts.parquet``."""
    return tpm_path[: -len(".parquet")] + ".counts.parquet" if tpm_path.endswith(".parquet") else tpm_path + ".counts"


def _table(counts: TransitionCounts, header: dict[str, Any]) -> pa.Table:
    """One row per observed pair (from → to, count), then one row per visited state with a null "to"."""
    hdr = {"format_version": FORMAT_VERSION, "speed_bin_kmh": counts.speed_bin_kmh,
           "accel_bin_mps2": counts.accel_bin_mps2, "dt_s": counts.dt_s, "n_drives": counts.n_drives,
           "n_samples": counts.n_samples, "n_transitions": counts.n_transitions, **header}
    schema = TPM_COUNTS_SCHEMA.with_metadata({**(TPM_COUNTS_SCHEMA.metadata or {}),
                                              META_KEY: json.dumps(hdr, sort_keys=True).encode()})
    p, v = counts.pairs, counts.visited
    n_v = len(v)
    cols = [pa.array(np.concatenate([p[:, 0], v[:, 0]]), pa.int32()),
            pa.array(np.concatenate([p[:, 1], v[:, 1]]), pa.int32())]
    cols += [pa.concat_arrays([pa.array(p[:, c], pa.int32()), pa.nulls(n_v, pa.int32())]) for c in (2, 3)]
    cols.append(pa.array(np.concatenate([counts.counts, np.zeros(n_v, np.int64)]), pa.int64()))
    return pa.Table.from_arrays(cols, schema=schema)


def save_counts(path: str | Path, counts: TransitionCounts, header: dict[str, Any]) -> str:
    """Write ``counts`` (schema :data:`~schemas.stats.TPM_COUNTS_SCHEMA`; ``header`` — the TPM id,
    the members' hash — and the bins, sizes in the schema metadata) to a local path or a URI."""
    return write_parquet(_table(counts, header), path)


def load_counts(path: str | Path) -> tuple[TransitionCounts, dict[str, Any]]:
    """(counts, header) of a counts file; :class:`InputError` when it is missing or not one."""
    if not file_exists(path):
        raise InputError(f"no transition counts at {path}", where=str(path))
    try:
        tbl = read_parquet(path)
        hdr = json.loads(tbl.schema.metadata[META_KEY])
        if hdr.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"format version {hdr.get('format_version')}, this equicycle reads {FORMAT_VERSION}")
    except (KeyError, TypeError, ValueError, pa.ArrowException) as exc:
        raise InputError(f"{path} is not an equicycle transition-counts file ({exc})", where=str(path)) from None
    state = tbl["speed_bin_to"].is_null().to_numpy(zero_copy_only=False)
    cols = {n: tbl[n].fill_null(0).to_numpy().astype(np.int64)
            for n in ("speed_bin_from", "accel_bin_from", "speed_bin_to", "accel_bin_to", "count")}
    pairs = np.stack([cols[n][~state] for n in ("speed_bin_from", "accel_bin_from", "speed_bin_to", "accel_bin_to")],
                     axis=1)
    visited = np.stack([cols["speed_bin_from"][state], cols["accel_bin_from"][state]], axis=1)
    c = TransitionCounts(float(hdr["speed_bin_kmh"]), float(hdr["accel_bin_mps2"]), float(hdr["dt_s"]),
                         pairs, cols["count"][~state], visited, int(hdr["n_drives"]), int(hdr["n_samples"]),
                         int(hdr["n_transitions"]))
    return c, hdr

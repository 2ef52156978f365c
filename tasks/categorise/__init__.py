"""Categorise stage: drive statistics table, categories (built-in + user rules), TPM per category.

Step: :func:`tasks.categorise.step.stage_tpm` → :class:`~tasks.categorise.step.StagedTPM` (a
category's TPM, and grade chain, for a vehicle); its Prefect task is
:func:`tasks.categorise.prefect_tasks.stage_tpm_task`. ``equicycle categorise`` records the
memberships with :func:`~tasks.categorise.categories.categorise_and_store`.

Modules
-------
step         stage_tpm: the one way to a category's TPM and grade chain
stats        drive_stats Delta table: every measure of every drive, incremental
rules        built-in categories, the rules language (schemas/category_rules.json), evaluation
categories   categorise() a dataset version; record memberships in the ``categories`` table
tpm_store    TPM artifacts keyed by (category hash, dataset version, bins): get_or_build_tpm, load_tpm
plots        heat map of a TPM's state occupancy
"""

from tasks.categorise.categories import categorise, categorise_and_store, category_hashes
from tasks.categorise.rules import BUILTIN, SCHEMES, definitions, load_rules
from tasks.categorise.stats import compute_drive_stats, drive_stats_table
from tasks.categorise.step import StagedTPM, category_speed_accel_histogram, stage_tpm
from tasks.categorise.tpm_store import (
                                        cycle_histogram,
                                        get_or_build_tpm,
                                        load_tpm,
                                        tpm_index,
)

__all__ = ["BUILTIN", "SCHEMES", "StagedTPM", "categorise", "categorise_and_store", "category_hashes",
           "category_speed_accel_histogram", "compute_drive_stats", "cycle_histogram", "definitions",
           "drive_stats_table", "get_or_build_tpm", "load_rules", "load_tpm", "stage_tpm", "tpm_index"]

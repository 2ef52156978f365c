"""Where things are: the embedded data folders and the default warehouse location."""

from __future__ import annotations

import os
from pathlib import Path

#: repository / install root (the folder that holds ``data/``)
ROOT = Path(__file__).resolve().parent.parent
DATA_DIR = ROOT / "data"
CYCLES_DIR = DATA_DIR / "cycles"
SAMPLE_DIR = DATA_DIR / "sample"
SCHEMAS_DIR = ROOT / "schemas"


def default_warehouse() -> str:
    """The warehouse location: ``$EQUICYCLE_WAREHOUSE`` or ``data/warehouse``.

    May be a local folder or an object-store URI understood by ``deltalake``.
    """
    return os.environ.get("EQUICYCLE_WAREHOUSE", str(DATA_DIR / "warehouse"))

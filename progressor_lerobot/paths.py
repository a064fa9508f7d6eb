"""Where the project keeps its files: the repository root and the default data folder."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
RECIPES_DIR = PROJECT_ROOT / "datasets"


def data_root() -> Path:
    """Folder under which generated sim datasets live (``$PROGRESSOR_DATA`` or ``<repo>/data``)."""
    return Path(os.environ.get("PROGRESSOR_DATA", PROJECT_ROOT / "data"))

"""The user's cache folder, where what is the same from one run to the next is kept."""

from __future__ import annotations

import os
from pathlib import Path


def user_cache() -> Path:
    """``$AAMCLONE_CACHE``, else ``~/.cache/aamclone`` (not made here)."""
    return Path(os.environ.get("AAMCLONE_CACHE") or Path.home() / ".cache" / "aamclone")

"""Where the real third-party recordings are: ``../shared/data/public`` beside the project
(or ``$DRAKE_INHAND_PUBLIC_DATA``). They are used in place, never copied into the repo."""

import os
from pathlib import Path

import pytest

PUBLIC_DATA = Path(os.environ.get(
    "DRAKE_INHAND_PUBLIC_DATA",
    Path(__file__).resolve().parents[1].parent / "shared" / "data" / "public"))


def public_file(name: str) -> Path:
    """The file's path; skips the test, saying where it looked, when the data is absent."""
    path = PUBLIC_DATA / name
    if not path.is_file():
        pytest.skip(f"public recording {path} is not here (set DRAKE_INHAND_PUBLIC_DATA)")
    return path

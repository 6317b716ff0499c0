"""Locating the real evaluation meshes in ../shared/data (never copied into the repo)."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED_DATA = REPO.parent / "shared" / "data"


def shared_mesh_paths() -> list[Path]:
    if not SHARED_DATA.exists():
        return []
    return sorted(SHARED_DATA.glob("abc/*.stl")) + sorted(SHARED_DATA.glob("classic/*.obj"))


def require_shared_data():
    if not SHARED_DATA.exists():
        pytest.skip(f"real meshes absent: {SHARED_DATA} not found (see ../shared/data/README.md)")

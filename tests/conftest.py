"""Tests import the package directly from workflow/."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "workflow"))


@pytest.fixture(scope="session")
def small_base():
    """A small uncut two-surface base mesh (replicate 0), built once per session."""
    from umbrella.geometry import profiles
    from umbrella.mesh import build_base_mesh

    return build_base_mesh(profiles(None), 400, 7, 0)


@pytest.fixture(scope="session")
def small_linear30(small_base):
    from umbrella.mesh import apply_cut

    return apply_cut(small_base, "linear", 30.0)

"""Tests import the installed package (pip install -e . in setup.sh)."""
import pytest


@pytest.fixture(scope="session")
def square_grid():
    """``square_grid(k)``: a k x k vertex grid as 2 (k-1)^2 counter-clockwise triangles, and k*k."""
    import numpy as np

    def build(k):
        idx = np.arange(k * k).reshape(k, k)
        a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
        c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        return np.vstack([np.column_stack([a, b, d]), np.column_stack([a, d, c])]), k * k

    return build


@pytest.fixture(scope="session")
def small_base():
    """A small uncut two-surface base mesh (replicate 0), built once per session."""
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import build_base_mesh

    return build_base_mesh(profiles(None), 400, 7, 0)


@pytest.fixture(scope="session")
def small_linear30(small_base):
    from umbrella.model.mesh import apply_cut

    return apply_cut(small_base, "linear", 30.0)

"""The oracle's and the force distribution's fast paths against the numpy steps they replace."""

from __future__ import annotations

import numpy as np

from estimators.interface import gaussian_force_distribution
from estimators.oracle import _stacked


def _reference_distribution(force_n, location_mm, node_arc_mm, sigma_nodes=3.0) -> np.ndarray:
    """The implementation before the fast path (nan_to_num and the spacing every call)."""
    force = np.nan_to_num(np.asarray(force_n, dtype=np.float64))
    location = np.nan_to_num(np.asarray(location_mm, dtype=np.float64))
    sigma = sigma_nodes * float(np.mean(np.diff(node_arc_mm)))
    offset = node_arc_mm[None, :] - location[:, None]
    return force[:, None] * np.exp(-(offset**2) / (2.0 * sigma**2))


def test_gaussian_force_distribution_is_bitwise_the_reference() -> None:
    rng = np.random.default_rng(0)
    arcs = np.sort(rng.uniform(0.0, 120.0, 40))
    force = rng.uniform(0.0, 0.6, 7)
    location = rng.uniform(0.0, 120.0, 7)
    force[2], location[3], force[4], location[5] = np.nan, np.nan, np.inf, -np.inf
    for args in ((force, location, arcs), (force[:1], location[:1], arcs, 2.0)):
        with np.errstate(over="ignore", invalid="ignore"):  # the infinite force, both ways
            got, expected = gaussian_force_distribution(*args), _reference_distribution(*args)
        assert got.tobytes() == expected.tobytes()
    other = arcs * 1.5  # another layout: its own spacing, not the cached one
    with np.errstate(over="ignore", invalid="ignore"):
        got, expected = (
            gaussian_force_distribution(force, location, other),
            _reference_distribution(force, location, other),
        )
    assert got.tobytes() == expected.tobytes()


def test_stacked_is_np_stack() -> None:
    rng = np.random.default_rng(1)
    for arrays in ([rng.normal(size=(4, 3))], [rng.normal(size=5) for _ in range(3)]):
        got, expected = _stacked(arrays), np.stack(arrays)
        assert got.shape == expected.shape and got.tobytes() == expected.tobytes()
        assert got.flags.c_contiguous and got.flags.writeable
        assert not np.shares_memory(got, arrays[0])

"""The team cost's gradient with respect to each robot's position, from the cells' derivatives.

J = sum_(j, i) 1/2 m_i^j |p_i - c_i^j|^2 (eq. 9) depends on p_l twice: explicitly, through
robot l's own ``p_l`` in its cells' costs (``m (p_l - c)``, the pull Lloyd's step follows), and
through every cell's mass and centroid, which move with p_l (its own cells' edges, its Voronoi
neighbours' shared edges and, through the density, farther cells). docs/maths.md §5.1 gives
those derivatives and §5.4 the sum; `cell_gradient` is its second part. Pure functions on
arrays with any leading batch axes (a `Coverage` ``[j, i]`` or a `BatchCoverage` ``[e, j, i]``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["explicit_gradient", "cell_gradient"]


def explicit_gradient(member: np.ndarray, mass: np.ndarray, centroid: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(..., N, 2) ``sum_j m_i^j (p_i - c_i^j)``: dJ/dp_i with every cell held still.

    ``member``, ``mass`` (..., M, N), ``centroid`` (..., M, N, 2), ``positions`` (..., N, 2).
    """
    weight = np.where(member, mass, 0.0)
    offset = np.where(member[..., None], positions[..., None, :, :] - centroid, 0.0)
    return np.einsum("...ji,...jia->...ia", weight, offset)


def cell_gradient(
    member: np.ndarray,
    mass: np.ndarray,
    centroid: np.ndarray,
    positions: np.ndarray,
    dmass_dp_all: np.ndarray,
    dcentroid_dp_all: np.ndarray,
    neighbours: np.ndarray | None = None,
) -> np.ndarray:
    """(..., N, 2) the part of dJ/dp_l that comes through the cells' masses and centroids.

    Each cell (j, i) adds ``1/2 |p_i - c|^2 dm/dp_l - m (p_i - c)^T dc/dp_l`` (eq. 9 by the
    chain rule). ``dmass_dp_all`` (..., M, N, N, 2) and ``dcentroid_dp_all`` (..., M, N, N, 2, 2)
    are ``[j, i, l]`` = d/dp_l of cell (j, i) (`evaluate(..., pairwise=True)`). With
    ``neighbours`` (..., M, N, N) robot l sums only its own cells and its Voronoi neighbours'
    (what it can compute from its neighbourhood); None sums every cell. The whole gradient is
    this plus `explicit_gradient`.
    """
    weight = np.where(member, mass, 0.0)
    offset = np.where(member[..., None], positions[..., None, :, :] - centroid, 0.0)  # (..., M, N, 2)
    counted = np.broadcast_to(member[..., None], dmass_dp_all.shape[:-1])  # [j, i, l]: (j, i) in l's sum
    if neighbours is not None:
        counted = counted & (neighbours | np.eye(member.shape[-1], dtype=bool))
    dm = np.where(counted[..., None], dmass_dp_all, 0.0)
    dc = np.where(counted[..., None, None], dcentroid_dp_all, 0.0)
    grad = 0.5 * np.einsum("...ji,...jila->...la", np.sum(offset**2, axis=-1), dm)
    return grad - np.einsum("...ji,...jib,...jilba->...la", weight, offset, dc)

"""The position-dependent density phi_j of eqs. (6)-(8), evaluated in log space (docs/maths.md §3).

With ``A = Sigma^{-1} / sigma`` the quadratic ``q^T A q`` cancels between numerator and
denominator, leaving an affine function of q minus a log-sum-exp of affine functions of q::

    log phi_j(q) = b_j(q) - logsumexp_l y_l(q)
    b_j(q) = log dbar_j - mu_j^T A mu_j + 2 q^T A mu_j
    y_l(q) = log w_l    - p_l^T A p_l   + 2 q^T A p_l

Coordinates are taken relative to an origin (the region's centre) to keep the constants small.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "affine_terms",
    "kernel_terms",
    "log_density",
    "local_gradient_bound",
]

#: A robot whose kernel is below exp(-RELEVANCE_NATS) of another robot's everywhere on a
#: piece of the region has responsibility < 4e-18 there and cannot steer the gradient.
RELEVANCE_NATS = 40.0


def affine_terms(
    precision: np.ndarray,
    demand_location: np.ndarray,
    total_demand: float,
    sites: np.ndarray,
    weights: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of ``b(q) = [q, 1] @ base`` and ``y(q) = [q, 1] @ kernels`` (module doc).

    Args:
        precision: (2, 2) A = Sigma^{-1} / sigma.
        demand_location: (2,) mu_j (relative to the origin).
        total_demand: dbar_j > 0.
        sites: (n, 2) positions of the partition's robots (relative to the origin).
        weights: (n,) capacities w_l > 0.

    Returns:
        base (3,) and kernels (3, n).
    """
    a_mu = precision @ demand_location
    base = np.empty(3)
    base[:2] = 2.0 * a_mu
    base[2] = np.log(total_demand) - demand_location @ a_mu
    return base, kernel_terms(precision, sites, np.log(weights))


def kernel_terms(precision: np.ndarray, sites: np.ndarray, log_weights: np.ndarray) -> np.ndarray:
    """The robots' part of `affine_terms`: ``y_l(q) = [q, 1] @ kernels[..., l]``.

    Elementwise arithmetic only (no matrix product), so every entry is the same float64
    whether the sites come one partition at a time or as a padded batch of many: BLAS may
    fuse the multiply-adds of a matrix product differently for different shapes.

    Args:
        precision: (..., 2, 2) A = Sigma^{-1} / sigma (symmetric).
        sites: (..., n, 2) robot positions (relative to the origin).
        log_weights: (..., n) log w_l.

    Returns:
        (..., 3, n): rows 2 (A p_l), and log w_l - p_l^T A p_l.
    """
    a = np.asarray(precision)[..., None, :, :]  # broadcast over the sites
    x, y = sites[..., 0], sites[..., 1]
    a_px = x * a[..., 0, 0] + y * a[..., 1, 0]  # (p^T A)_x
    a_py = x * a[..., 0, 1] + y * a[..., 1, 1]
    return np.stack(np.broadcast_arrays(2.0 * a_px, 2.0 * a_py, log_weights - (x * a_px + y * a_py)), axis=-2)


def log_density(points: np.ndarray, base: np.ndarray, kernels: np.ndarray) -> np.ndarray:
    """log phi_j at the (P, 2) points (relative to the origin), from `affine_terms`.

    Kernels run along the first axis: numpy reduces fastest over a short leading axis, and a
    thin (P, 2) @ (2, n) matrix product is far slower than three broadcasts. The compiled
    twin, used at every quadrature point, is `supply_env.maths._compiled.loops._kernel_block`
    (tests/test_twins.py pins the two together).
    """
    x, y = points[:, 0], points[:, 1]
    e = np.multiply.outer(kernels[0], x)
    e += np.multiply.outer(kernels[1], y)
    e += kernels[2][:, None]
    y_max = e.max(axis=0)
    e -= y_max
    np.exp(e, out=e)
    total = e.sum(axis=0)
    return base[0] * x + base[1] * y + (base[2] - y_max - np.log(total))


def local_gradient_bound(
    corners: np.ndarray, kernels: np.ndarray, precision_norm: float, demand_location: np.ndarray, sites: np.ndarray
) -> np.ndarray:
    """A bound on |grad log phi_j| over each convex piece (triangle or segment) of the region.

    ``2 ||A|| max_l |mu_j - p_l|`` over the robots l that are relevant on the piece: ``y_l - y_k
    >= -RELEVANCE_NATS`` at some corner for the robot k best at its centroid (docs/maths.md §3.3).
    The compiled twin is `supply_env.maths._compiled.loops._piece_bound` (tests/test_twins.py).

    Args:
        corners: (T, k, 2) corners of T pieces (relative to the origin, like ``sites``).
        kernels, demand_location, sites: as in `affine_terms`.
        precision_norm: ||A||_2.

    Returns:
        (T,) bounds.
    """
    # y_l at every corner: (T, k, n), by broadcasting (a thin matmul is slower here)
    y = corners[..., :1] * kernels[0] + corners[..., 1:] * kernels[1] + kernels[2]
    ref = np.argmax(y.sum(axis=1), axis=1)  # the best robot at the piece's centroid
    y_ref = np.take_along_axis(y, ref[:, None, None], axis=2)
    gap = np.max(y - y_ref, axis=1)  # (T, n): max over the piece of y_l - y_ref
    reach = np.hypot(*(sites - demand_location).T)  # |mu - p_l|
    relevant_reach = np.where(gap >= -RELEVANCE_NATS, reach, 0.0)
    return 2.0 * precision_norm * relevant_reach.max(axis=1)

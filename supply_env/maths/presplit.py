"""The large-arena pre-split: fan triangles over which log phi changes a lot, split and pruned.

An item of the engine (one partition of one copy) whose fan triangles span more than
`PRESPLIT_NATS` gets `split` here first, in numpy, so that the work near each cell's density
peak grows like the log of log phi's range, not like its square (docs/maths.md §11.3,
docs/large_arenas.md). The result goes back to the same compiled integration as every item.
"""

from __future__ import annotations

import numpy as np

from supply_env.maths import density, quadrature
from supply_env.maths._compiled.loops import PartitionDensity, Triangles

__all__ = ["PRESPLIT_NATS", "REFINE_NATS", "MAX_NATS", "split", "refine", "prune", "check_sharpness"]

#: Fan triangles across which log phi may change by more than this many nats are first split
#: coarsely, and pieces whose density is below exp(-PRUNE_NATS) times the cell's peak are
#: dropped before the fine rule is applied (they hold < 1e-20 of the cell's mass).
PRESPLIT_NATS = 100.0
PRUNE_NATS = 60.0
PIECE_NATS = 25.0  # nats per piece of the coarse split
# Most coarse pieces one partition may need from the uniform split. Its inputs span at most
# REFINE_NATS nats each (see `refine`), so this holds ~300 of them near the cells' peaks.
MAX_PIECES = 2e6
#: Fan triangles across which log phi may change by more than this are first halved
#: recursively (`refine`) before the uniform split of `prune` (docs/maths.md §11.3).
REFINE_NATS = 2000.0
#: Largest change of log phi across one cell that the engine integrates (a 100 m square with
#: sigma = 0.12 has ~3.3e5). Beyond it the shared edges alone would need more than 1e6 / 12.5
#: = 8e4 Gauss sub-segments each; e.g. Sigma = 1e-10 I on the 2 m square would need ~1e10.
MAX_NATS = 1e6


def _too_sharp(worst: float, precision_norm: float, need: str) -> ValueError:
    """The one-line error of a density too sharp to integrate: ``need`` says what it would take."""
    return ValueError(
        f"the density of eqs. (6)-(8) is too sharp to integrate on this region: log phi may change "
        f"by {worst:.3g} nats across one cell (||Sigma^-1 / sigma||_2 = {precision_norm:.3g} per m^2); "
        f"the quadrature would need {need}. Use a larger sigma or Sigma, or a smaller region."
    )


def _longest_sides(triangles: np.ndarray) -> np.ndarray:
    """(T,) the longest side of each of the (T, 3, 2) triangles."""
    return np.max(np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=-1), axis=1)


def check_sharpness(bound, longest, precision_norm, span):
    """ValueError if log phi may change by more than MAX_NATS across one fan triangle."""
    with np.errstate(over="ignore", invalid="ignore"):
        worst = float(np.max(bound * longest, initial=0.0))
    if not worst <= MAX_NATS:  # (also catches inf and NaN)
        need = f"{worst / span:.3g} pieces along one cell edge (limit {MAX_NATS / span:.3g})"
        raise _too_sharp(worst, precision_norm, need)


def refine(corners, owner, bound, longest, n_cells, base, kernels, precision_norm, mu, sites):
    """Halve triangles over which log phi spans > REFINE_NATS into their 4 midpoint children,
    dropping those PRUNE_NATS below the cell's peak, until they span at most PIECE_NATS nats
    (docs/maths.md §11.3). Triangles in and out as `prune`'s.
    """
    big = bound * longest > REFINE_NATS
    if not np.any(big):
        return corners, owner, bound, longest
    peak = np.full(n_cells, -np.inf)
    np.maximum.at(peak, owner, density.log_density(corners.mean(axis=1), base, kernels))
    out = [(corners[~big], owner[~big], bound[~big], longest[~big], np.full(int(np.sum(~big)), np.inf))]
    active = (corners[big], owner[big])
    while len(active[0]):
        tri, tri_owner = active
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
        children = np.concatenate([np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (bc, ca, ab))])
        child_owner = np.repeat(tri_owner[None], 4, axis=0).reshape(-1)
        child_bound = density.local_gradient_bound(children, kernels, precision_norm, mu, sites)
        side = _longest_sides(children)
        value = density.log_density(children.mean(axis=1), base, kernels)
        np.maximum.at(peak, child_owner, value)
        upper = value + child_bound * side
        keep = upper >= peak[child_owner] - PRUNE_NATS
        # once refining, go on down to the uniform split's piece size: that is where it would end
        done = keep & (child_bound * side <= PIECE_NATS)
        out.append((children[done], child_owner[done], child_bound[done], side[done], upper[done]))
        more = keep & ~done
        if np.sum(more) > MAX_PIECES:
            raise ValueError(
                f"the density of eqs. (6)-(8) is too sharp to integrate on this region: the quadrature "
                f"would need {float(np.sum(more)):.3g} pieces near the cells' peaks (limit {MAX_PIECES:.0e})"
            )
        active = (children[more], child_owner[more])
    corners, owner, bound, longest, upper = (np.concatenate(parts) for parts in zip(*out))
    # the peak only grew: drop what the final estimate shows to be negligible
    keep = upper >= peak[owner] - PRUNE_NATS
    return corners[keep], owner[keep], bound[keep], longest[keep]


def prune(corners, owner, bound, longest, n_cells, base, kernels, precision_norm, mu, sites):
    """Split triangles over which log phi spans > PRESPLIT_NATS into pieces of PIECE_NATS and drop
    those whose upper bound (centroid value plus ``G h``) is PRUNE_NATS below the cell's peak
    (docs/maths.md §6). Takes and returns triangles as (T, 3, 2) corners, owner, bound, longest side.
    """
    big = bound * longest > PRESPLIT_NATS
    if not np.any(big):  # `refine` may have left nothing to split
        return corners, owner, bound, longest
    small = ~big
    n_float = np.ceil(bound[big] * longest[big] / PIECE_NATS)
    with np.errstate(over="ignore"):  # inf pieces are rejected just below
        pieces = float(np.sum(n_float * n_float))
    if not pieces <= MAX_PIECES:  # (also catches inf and NaN; after `refine` only ~300 triangles need splitting)
        raise _too_sharp(
            float(np.max(bound * longest)), precision_norm, f"{pieces:.3g} pieces (limit {MAX_PIECES:.0e})"
        )
    n_coarse = n_float.astype(np.int64)
    big_corners, big_owner = corners[big], owner[big]
    parts, part_owner = [], []
    for n in np.unique(n_coarse):
        sel = n_coarse == n
        ref = quadrature.subtriangles(int(n))  # (S, 3, 2)
        a = big_corners[sel, 0]
        e1, e2 = big_corners[sel, 1] - a, big_corners[sel, 2] - a
        sub = (
            a[:, None, None, :]
            + ref[None, :, :, :1] * e1[:, None, None, :]
            + ref[None, :, :, 1:] * e2[:, None, None, :]
        )
        parts.append(sub.reshape(-1, 3, 2))
        part_owner.append(np.repeat(big_owner[sel], len(ref)))
    pieces = np.concatenate(parts)
    piece_owner = np.concatenate(part_owner)
    piece_bound = density.local_gradient_bound(pieces, kernels, precision_norm, mu, sites)
    side = _longest_sides(pieces)
    slack = piece_bound * side
    # peak estimate per cell from the centroids of the pieces and of the small triangles
    values = density.log_density(np.concatenate([pieces.mean(axis=1), corners[small].mean(axis=1)]), base, kernels)
    peak = np.full(n_cells, -np.inf)
    np.maximum.at(peak, np.concatenate([piece_owner, owner[small]]), values)
    keep = values[: len(pieces)] + slack >= peak[piece_owner] - PRUNE_NATS
    return (
        np.concatenate([corners[small], pieces[keep]]),
        np.concatenate([owner[small], piece_owner[keep]]),
        np.concatenate([bound[small], piece_bound[keep]]),
        np.concatenate([longest[small], side[keep]]),
    )


def split(triangles: Triangles, n_cells: int, partition: PartitionDensity, mu: np.ndarray, span: float) -> Triangles:
    """The pre-split of one partition's fan triangles: `check_sharpness`, `refine`, `prune`.

    Args:
        triangles: the partition's fan triangles (`supply_env.maths._compiled.loops.partition_setup`).
        n_cells: its number of cells (robots).
        partition: its density (relative to the region's centre, as the triangles).
        mu: (2,) its demand location, likewise.
        span: nats per sub-triangle of the quadrature (`quadrature.piece_nats`), for the message.
    """
    corners, owner, bound, longest = triangles
    check_sharpness(bound, longest, partition.precision_norm, span)
    args = (n_cells, partition.base, partition.kernels, partition.precision_norm, mu, partition.sites)
    corners, owner, bound, longest = refine(corners, owner, bound, longest, *args)
    corners, owner, bound, longest = prune(corners, owner, bound, longest, *args)
    return Triangles(corners, owner.astype(np.int64, copy=False), bound, longest)

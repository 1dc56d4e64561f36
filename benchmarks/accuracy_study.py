"""Quadrature accuracy against cost, per component: the study behind `quadrature`'s rule and the taus.

For every quadrature scheme and accuracy ``tau`` it integrates the same states and prints, per
state family (paper scenarios 1 and 2 at their initial positions for ``--seeds`` draws each,
teams bunched in a corner, non-identity Sigma, the hardware arena), the area points per cell
and the worst error against a tight reference:

- ``m``: max relative error of the cell masses;
- ``dm/dp in``, ``dm/dp edge``, ``dc/dp in``, ``dc/dp edge``: the self derivatives split into
  their interior integral (the density's change) and their shared-edge integrals (the cell's
  change, docs/maths.md §5). The two parts cancel up to 20-fold, so each part's error is
  reported over the norm of the *whole* derivative (the parts' errors add up to the whole's).
  The edge part of ``dc/dp`` includes the area's error through ``1/m`` and ``c``;
- ``dm/dp``, ``dc/dp``, ``dJ/dp``: the whole derivatives' max relative error (``|err| / |ref|``
  per cell, Euclidean / Frobenius norms).

Schemes (``--schemes``; the compiled kernels of `coverage.evaluate`, with the sizing and rule
swapped):

- ``old``: the collapsed (Duffy) Gauss rule of order 10 (100 points, degree 19) on
  sub-triangles sized by the gradient bound ``G`` alone, ``1.25 tau`` nats each (the code
  before the degree-25 rule);
- ``xg25-G``: the Xiao-Gimbutas degree-25 rule (120 points), sized by ``G`` alone,
  ``1.5 tau`` nats;
- ``xg25``: the degree-25 rule sized by ``max(G, S)``, ``S`` the responsibilities' sharpness
  (the code before the wide rule);
- ``now``: as ``xg25``, except that a fan triangle that needs ``n >= 2`` sub-triangles per
  side may take the degree-29 wide rule (159 points) instead, each of its sub-triangles
  spanning ``--wide-factor`` times the nats, where that is fewer points
  (`loops.subdivisions`, what `evaluate` does).

Reference: the collapsed order-8 rule at ``tau = 1`` sized by ``max(G, S)``, edges with 4 x 16
Gauss-Legendre points per sub-segment (a different rule from every scheme measured).

    python benchmarks/accuracy_study.py [--seeds 16] [--taus 10 12 16 20 24] [--schemes old xg25-G xg25 now]
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from supply_env.maths import density, presplit, quadrature
from supply_env.maths._compiled import loops
from supply_env.maths.geometry import voronoi_tolerances
from supply_env.problem import scenarios


def _rows(points_weights) -> np.ndarray:
    points, weights = points_weights
    return np.ascontiguousarray(np.column_stack([points, weights]))


#: name -> (area rule (R, 3), nats per sub-triangle per unit tau, size by max(G, S) as well,
#: the wide rule for the triangles sized at n >= 2, or None)
SCHEMES = {
    "old": (_rows(quadrature.collapsed_gauss_rule(10)), 1.25, False, None),
    "xg25-G": (quadrature.area_rule(), quadrature.PIECE_NATS_PER_TAU, False, None),
    "xg25": (quadrature.area_rule(), quadrature.PIECE_NATS_PER_TAU, True, None),
    "now": (quadrature.area_rule(), quadrature.PIECE_NATS_PER_TAU, True, quadrature.wide_rule()),
}
REFERENCE = (_rows(quadrature.collapsed_gauss_rule(8)), 1.0, True, None)
REFERENCE_TAU = 1.0


def states(seeds: int):
    """(family, scenario, positions) of the states integrated: the families issue 14 names."""
    out = []
    for seed in range(seeds):
        for k in (1, 2):
            sc = scenarios.paper(k, seed=seed)
            out.append(("paper", sc, sc.positions))
    sc = scenarios.paper(1, seed=7)
    rng = np.random.default_rng(42)
    out.append(("bunched", sc, -0.97 + 0.15 * rng.random((sc.num_robots, 2))))
    out.append(("bunched", sc, -0.9 + 0.1 * np.random.default_rng(1).random((sc.num_robots, 2))))
    for seed in (3, 7):
        s = scenarios.paper(1, seed=seed).replace(Sigma=np.array([[1.5, 0.4], [0.4, 0.7]]))
        out.append(("Sigma != I", s, s.positions))
    hw = scenarios.hardware(1)
    out.append(("hardware", hw, hw.positions))
    out.append(("hardware", hw, np.array([[2.5, 1.2], [4.0, 2.0], [5.5, 1.0], [6.5, 2.2], [3.2, 0.6]])))
    return out


def integrate(scenario, positions, tau: float, scheme, edge_rule) -> list[dict]:
    """Masses, points and the interior and edge parts of every cell's dm/dp_i, dc/dp_i.

    Runs the compiled steps of `coverage.evaluate` (cells, area moments, edge moments,
    assembly) with the scheme's rule and sizing, and assembles twice: without the edges (the
    interior part) and with them. One dict per partition.
    """
    rule, nats_per_tau, sharp, wide_rule = scheme
    p = np.asarray(positions, dtype=np.float64)
    origin = scenario.region.mean(axis=0)
    region = scenario.region - origin
    precision = scenario.precision
    precision_norm = float(np.linalg.norm(precision, 2))
    two_a = 2.0 * precision
    nodes, weights = edge_rule
    span = nats_per_tau * tau  # nats per sub-triangle and per edge sub-segment, as evaluate
    relevance = density.RELEVANCE_NATS
    local = np.full(scenario.num_robots, -1, dtype=np.int64)
    out = []
    for j in range(scenario.num_demands):
        idx = np.flatnonzero(scenario.membership[j])
        if idx.size == 0:
            continue
        n = len(idx)
        local[:] = -1
        local[idx] = np.arange(n)
        sites = np.ascontiguousarray(p[idx] - origin)
        mu = scenario.demand_locations[j] - origin
        base, kernels = density.affine_terms(
            precision, mu, scenario.total_demand[j], sites, scenario.kernel_weights[j, idx]
        )
        reach = np.hypot(*(sites - mu).T)
        part = loops.PartitionDensity(base, kernels, sites, reach, precision_norm, two_a)
        tolerances = np.array(voronoi_tolerances(scenario.diameter))
        cells, triangles = loops.partition_setup(region, sites, idx, local, tolerances, part, relevance)
        corners, owner, bound, longest = triangles
        if np.any(bound * longest > presplit.PRESPLIT_NATS):
            triangles = loops.Triangles(
                *presplit.prune(corners, owner, bound, longest, n, base, kernels, precision_norm, mu, sites)
            )
        second_rule = rule if wide_rule is None else wide_rule
        wide_span = span if wide_rule is None else quadrature.WIDE_SPAN_FACTOR * span
        rules = loops.Quadrature(rule, second_rule, nodes, weights, span, wide_span, relevance)
        if sharp:  # the plan of evaluate; without a wide rule it never wins (same span, same points)
            n_sub, wide = loops.subdivisions(triangles, kernels, rules)
        else:
            n_sub = np.maximum(1, np.ceil(triangles.bound * triangles.longest / span)).astype(np.int64)
            wide = np.zeros(len(triangles.bound), dtype=np.bool_)
        still, none = np.zeros((n, 2)), np.zeros((n, n), dtype=np.bool_)
        corners, owner = triangles.corners, triangles.owner
        area = loops.AreaMoments(
            *loops.area_moments(
                corners, owner, n_sub, wide, n, rule, second_rule, base, kernels, sites, still, none, True, False
            )
        )
        shift, moments, points = area.shift, area.moments, area.num_points
        edges = loops.edge_moments(cells, part, rules, shift)
        dead = cells.degenerate | ~(moments[:, 0] > 0)
        e_cell = edges.cell

        def assemble(upto):  # the derivatives from the area moments and the first `upto` edges
            first = loops.EdgeMoments(*(field[:upto] for field in edges))
            return loops.assemble(area, first, part, still, dead, False, False)[:2]

        dm_in, dc_in = assemble(0)
        dm, dc = assemble(len(e_cell))
        # log-mass: masses span many decades; their relative error is what the table reports
        log_mass = np.log(np.where(dead, 1.0, moments[:, 0])) + shift
        centroid = moments[:, 1:] / np.where(dead, 1.0, moments[:, 0])[:, None]
        mass = np.exp(log_mass)
        # dJ/dp_i = m (p - c)^T (I - dc/dp_i) + 1/2 |p - c|^2 dm/dp_i
        offset = sites - centroid
        dj = mass[:, None] * (offset - np.einsum("na,nab->nb", offset, dc)) + 0.5 * np.sum(offset**2, 1)[:, None] * dm
        out.append(
            dict(
                live=~dead,
                log_mass=log_mass,
                points=points,
                dm_interior=dm_in,
                dm_edges=dm - dm_in,
                dm=dm,
                dc_interior=dc_in,
                dc_edges=dc - dc_in,
                dc=dc,
                dj=dj,
            )
        )
    return out


COLUMNS = ["pts/cell", "m", "dm/dp in", "dm/dp edge", "dc/dp in", "dc/dp edge", "dm/dp", "dc/dp", "dJ/dp"]


def _norm(x, axes):
    return np.sqrt(np.sum(x**2, axis=axes))


def cell_errors(c: dict, r: dict) -> list[float]:
    """The worst error of each COLUMNS entry (after pts/cell) over one partition's live cells."""
    live = r["live"]
    row = [np.max(np.abs(np.expm1(c["log_mass"] - r["log_mass"]))[live], initial=0.0)]
    for key, axes in (("dm", -1), ("dc", (-2, -1))):
        whole = _norm(r[key], axes)
        for part in ("interior", "edges"):
            err = _norm(c[f"{key}_{part}"] - r[f"{key}_{part}"], axes)
            row.append(np.max((err / whole)[live], initial=0.0))
    for key, axes in (("dm", -1), ("dc", (-2, -1)), ("dj", -1)):
        err = _norm(c[key] - r[key], axes)
        row.append(np.max((err / _norm(r[key], axes))[live], initial=0.0))
    return row


def table(cases, taus, scheme_names, edge_order: int) -> None:
    edge_rule = quadrature.segment_rule(quadrature.EDGE_PIECES, edge_order)
    refs = [
        integrate(sc, p, REFERENCE_TAU, REFERENCE, quadrature.segment_rule(4, 16))
        for _, sc, p in tqdm(cases, desc="reference", leave=False)
    ]
    families = list(dict.fromkeys(f for f, _, _ in cases))
    print(
        f"{len(cases)} states; reference: collapsed order 8, tau = 1, sized by max(G, S), edges 4 x 16 points; "
        f"edges {quadrature.EDGE_PIECES} x {edge_order} points; derivative parts' errors over |whole derivative|"
    )
    print(f"{'family':<11} {'scheme':<7} {'tau':>4} " + " ".join(f"{c:>10}" for c in COLUMNS))
    for name in scheme_names:
        for tau in taus:
            worst = {f: np.zeros(len(COLUMNS) - 1) for f in families}
            points = {f: [0, 0] for f in families}
            for (family, sc, p), ref in zip(cases, refs):
                for c, r in zip(integrate(sc, p, tau, SCHEMES[name], edge_rule), ref):
                    worst[family] = np.maximum(worst[family], cell_errors(c, r))
                    points[family][0] += int(c["points"][r["live"]].sum())
                    points[family][1] += int(r["live"].sum())
            for family in families:
                per_cell = points[family][0] / max(points[family][1], 1)
                print(
                    f"{family:<11} {name:<7} {tau:>4g} {per_cell:>10.0f} "
                    + " ".join(f"{e:>10.1e}" for e in worst[family]),
                    flush=True,
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16, help="draws per paper scenario")
    parser.add_argument("--taus", type=float, nargs="+", default=[10, 12, 16, 20, 24])
    parser.add_argument("--schemes", nargs="+", default=list(SCHEMES), choices=list(SCHEMES))
    parser.add_argument(
        "--wide-factor",
        type=float,
        default=quadrature.WIDE_SPAN_FACTOR,
        help="nats of one wide-rule sub-triangle over the area rule's (scheme now)",
    )
    parser.add_argument(
        "--edge-order", type=int, default=quadrature.EDGE_ORDER, help="Gauss-Legendre points per edge piece"
    )
    args = parser.parse_args()
    if args.seeds < 1 or any(t <= 0 for t in args.taus) or args.edge_order < 1:
        parser.error("--seeds and --edge-order must be >= 1 and every --taus value > 0")
    if args.wide_factor <= 0:
        parser.error(f"--wide-factor must be > 0, got {args.wide_factor}")
    quadrature.WIDE_SPAN_FACTOR = args.wide_factor
    table(states(args.seeds), args.taus, args.schemes, args.edge_order)


if __name__ == "__main__":
    main()

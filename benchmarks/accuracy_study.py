"""Quadrature accuracy against cost: the study behind `quadrature.AREA_ORDER`, `EDGE_ORDER`, the taus.

Two tables.

1. Masses, centroids, costs (``--orders``, ``--taus``). For every collapsed-Gauss order and
   accuracy ``tau``, integrates the same states (paper scenarios 1 and 2 at their initial
   positions for a few seeds, plus a scenario-1 team bunched in a corner, where adaptive
   subdivision matters most) and prints the area points per cell and the worst error against
   a tight reference (order 8, ``tau = 2``):

   - ``m``: max relative error of the cell masses; ``c``: max centroid error over the diameter;
   - ``J``: max relative error of the total cost (the env's reward must stay within 1e-4);
   - ``dJ/dp``: max error of the controller's gradient over its own norm (plus 1e-3 J_i, so
     cells with a vanishing gradient do not dominate).

2. Derivatives by component (``--deriv-taus``, ``--edge-orders``). The self derivatives
   ``dm/dp_i`` and ``dc/dp_i`` are an interior integral (the density's change) plus one
   integral per shared edge (the cell's change, docs/maths.md §5); the two parts cancel to a few
   percent, so each part's error is reported over the norm of the *whole* derivative, per
   state family (paper scenarios, bunched team, non-identity Sigma, hardware arena), against
   a tight reference (``tau = 1``, edges with 4 x 16 Gauss-Legendre points per sub-segment).
   ``dm/dp``, ``dc/dp``, ``dJ/dp``: the whole derivatives' max relative error (``|err| / |ref|``
   per cell, Euclidean / Frobenius norms). The edge part's error includes the area's through
   ``1/m`` and ``c``, so it never drops below the interior's.

Pick, for each target error, the cheapest row: `evaluate`'s default (``DEFAULT_TAU = 10``),
the env's (``env.DEFAULT_TAU = 16``) and ``EDGE_ORDER`` come from these tables.

    python benchmarks/accuracy_study.py [--orders 4 6 8] [--taus 6 8 12 16 24] [--seeds 4]
                                        [--deriv-taus 4 10 16] [--edge-orders 6 12]
                                        [--deriv-orders 8 10] [--skip-area]
"""

from __future__ import annotations

import argparse

import numpy as np

from supply_env import _kernels, coverage, density, quadrature, scenarios
from supply_env.coverage import evaluate
from supply_env.geometry import voronoi_tolerances


def cases(seeds: int):
    """(name, scenario, positions) of the states integrated."""
    out = []
    for seed in range(seeds):
        for k in (1, 2):
            sc = scenarios.paper(k, seed=seed)
            out.append((f"paper{k} seed {seed}", sc, sc.positions))
    sc = scenarios.paper(1, seed=7)
    bunched = -0.9 + 0.1 * np.random.default_rng(1).random((sc.num_robots, 2))
    out.append(("paper1 bunched in a corner", sc, bunched))
    return out


def derivative_cases(seeds: int):
    """(family, scenario, positions) for the derivative table: the families the issue names."""
    out = [("paper", sc, p) for name, sc, p in cases(seeds) if not name.endswith("corner")]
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


def errors(coverage, reference, scenario) -> tuple[float, float, float, float]:
    member = reference.member
    m = np.max(np.abs(coverage.mass - reference.mass)[member] / reference.mass[member])
    c = np.max(np.abs(coverage.centroid - reference.centroid)[member]) / scenario.diameter
    j = abs(coverage.total_cost - reference.total_cost) / reference.total_cost
    norm = np.linalg.norm(reference.dcost_dp, axis=-1) + 1e-3 * np.abs(reference.cost)
    g = np.linalg.norm(coverage.dcost_dp - reference.dcost_dp, axis=-1)[member] / norm[member]
    return float(m), float(c), float(j), float(np.max(g))


def derivative_parts(scenario, positions, tau: float, edge_rule: tuple[np.ndarray, np.ndarray]) -> list[dict]:
    """Interior and edge parts of every cell's dm/dp_i and dc/dp_i, partition by partition.

    Runs the same compiled steps as `coverage.evaluate` (cells, area moments, edge moments,
    assembly) and assembles twice: without the edges (the interior part) and with them.
    """
    p = np.asarray(positions, dtype=np.float64)
    origin = scenario.region.mean(axis=0)
    region = scenario.region - origin
    precision = scenario.precision
    precision_norm = float(np.linalg.norm(precision, 2))
    two_a = 2.0 * precision
    rule = coverage._area_rule()
    nodes, weights = edge_rule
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
        relevance = density.RELEVANCE_NATS
        vertices, tags, counts, degenerate, _, corners, owner, bound, longest = _kernels.partition_setup(
            region, sites, idx, local, *voronoi_tolerances(scenario.diameter), kernels, reach, precision_norm, relevance
        )
        if np.any(bound * longest > coverage._PRUNE_RANGE):
            corners, owner, bound, longest = coverage._prune(
                corners, owner, bound, longest, n, base, kernels, precision_norm, mu, sites
            )
        span = quadrature.piece_nats(tau)  # as evaluate: nats per sub-triangle and edge sub-segment
        n_sub = np.maximum(1, np.ceil(bound * longest / span)).astype(np.int64)
        still, none = np.zeros((n, 2)), np.zeros((n, n), dtype=np.bool_)
        shift, moments, self_moments, time_moments, pair_moments, _ = _kernels.area_moments(
            corners, owner, n_sub, n, rule, base, kernels, sites, still, none, True, False
        )
        edges = _kernels.edge_moments(
            vertices,
            counts,
            tags,
            local,
            sites,
            base,
            kernels,
            reach,
            precision_norm,
            relevance,
            tau,
            shift,
            nodes,
            weights,
        )
        dead = degenerate | ~(moments[:, 0] > 0)
        area = (moments, self_moments, time_moments, pair_moments, shift, sites, two_a)
        no_edges = tuple(e[:0] for e in edges)
        dm_in, dc_in, *_ = _kernels.assemble(*area, *no_edges, still, dead, False, False)
        dm, dc, *_ = _kernels.assemble(*area, *edges, still, dead, False, False)
        mass = moments[:, 0] * np.exp(shift)
        centroid = moments[:, 1:] / np.where(dead, 1.0, moments[:, 0])[:, None]
        # dJ/dp_i = m (p - c)^T (I - dc/dp_i) + 1/2 |p - c|^2 dm/dp_i
        offset = sites - centroid
        dj = mass[:, None] * (offset - np.einsum("na,nab->nb", offset, dc)) + 0.5 * np.sum(offset**2, 1)[:, None] * dm
        out.append(
            dict(
                live=~dead,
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


def derivative_table(states, taus, edge_orders, area_orders) -> None:
    """Print the derivative table (module docstring, 2)."""
    tight = quadrature.segment_rule(4, 16)
    default_order = quadrature.AREA_ORDER
    try:
        quadrature.AREA_ORDER = 8
        refs = [derivative_parts(sc, p, 1.0, tight) for _, sc, p in states]
        for order in area_orders:
            quadrature.AREA_ORDER = order
            _derivative_rows(states, refs, taus, edge_orders, order)
    finally:
        quadrature.AREA_ORDER = default_order


def _derivative_rows(states, refs, taus, edge_orders, area_order) -> None:
    families = list(dict.fromkeys(f for f, _, _ in states))
    print(
        f"\n{len(states)} states; area order {area_order}; reference: order 8, tau = 1, edges 4 x 16 points; "
        "errors over |whole derivative|"
    )
    columns = ["dm/dp in", "dm/dp edge", "dc/dp in", "dc/dp edge", "dm/dp", "dc/dp", "dJ/dp"]
    print(f"{'family':<11} {'tau':>4} {'edge':>4} " + " ".join(f"{c:>10}" for c in columns))
    for tau in taus:
        for order in edge_orders:
            rule = quadrature.segment_rule(quadrature.EDGE_PIECES, order)
            worst = {f: np.zeros(len(columns)) for f in families}
            for (family, sc, p), ref in zip(states, refs):
                for r, c in zip(ref, derivative_parts(sc, p, tau, rule)):
                    live = r["live"]
                    row = []
                    for key, axes in (("dm", -1), ("dc", (-2, -1))):
                        whole = np.sqrt(np.sum(r[key] ** 2, axis=axes))
                        for part in ("interior", "edges"):
                            err = np.sqrt(np.sum((c[f"{key}_{part}"] - r[f"{key}_{part}"]) ** 2, axis=axes))
                            row.append(np.max((err / whole)[live], initial=0.0))
                    for key, axes in (("dm", -1), ("dc", (-2, -1)), ("dj", -1)):
                        err = np.sqrt(np.sum((c[key] - r[key]) ** 2, axis=axes))
                        row.append(np.max((err / np.sqrt(np.sum(r[key] ** 2, axis=axes)))[live], initial=0.0))
                    worst[family] = np.maximum(worst[family], row)
            for family in families:
                print(
                    f"{family:<11} {tau:>4g} {order:>4} " + " ".join(f"{e:>10.1e}" for e in worst[family]), flush=True
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--orders", type=int, nargs="+", default=[4, 6, 8])
    parser.add_argument("--taus", type=float, nargs="+", default=[6, 8, 12, 16, 24])
    parser.add_argument("--seeds", type=int, default=4, help="scenario draws per paper scenario")
    parser.add_argument("--deriv-taus", type=float, nargs="+", default=[4, 10, 16], help="taus of the derivative table")
    parser.add_argument(
        "--edge-orders", type=int, nargs="+", default=[6, 12], help="edge orders of the derivative table"
    )
    parser.add_argument(
        "--deriv-orders", type=int, nargs="+", default=[8, 10], help="area orders of the derivative table"
    )
    parser.add_argument("--skip-area", action="store_true", help="print only the derivative table")
    args = parser.parse_args()

    if not args.skip_area:
        states = cases(args.seeds)
        default_order = quadrature.AREA_ORDER
        try:
            quadrature.AREA_ORDER = 8
            refs = [evaluate(sc, p, derivatives=True, tau=2.0) for _, sc, p in states]
            print(
                f"{len(states)} states; reference: order 8, tau = 2 "
                f"({np.mean([r.num_points[r.member].mean() for r in refs]):.0f} points per cell)"
            )
            print(f"{'order':>5} {'tau':>5} {'pts/cell':>9} {'m':>9} {'c/diam':>9} {'J':>9} {'dJ/dp':>9}")
            for order in args.orders:
                quadrature.AREA_ORDER = order
                for tau in args.taus:
                    worst = np.zeros(4)
                    points, cells = 0, 0
                    for (_, sc, p), ref in zip(states, refs):
                        cov = evaluate(sc, p, derivatives=True, tau=tau)
                        worst = np.maximum(worst, errors(cov, ref, sc))
                        points += int(cov.num_points[ref.member].sum())
                        cells += int(ref.member.sum())
                    print(
                        f"{order:>5} {tau:>5g} {points / cells:>9.0f} " + " ".join(f"{e:>9.1e}" for e in worst),
                        flush=True,
                    )
        finally:
            quadrature.AREA_ORDER = default_order
    derivative_table(derivative_cases(args.seeds), args.deriv_taus, args.edge_orders, args.deriv_orders)


if __name__ == "__main__":
    main()

"""Quadrature accuracy against cost: the study behind `quadrature.AREA_ORDER` and the taus.

For every collapsed-Gauss order and accuracy ``tau`` asked for, integrates the same states
(paper scenarios 1 and 2 at their initial positions for a few seeds, plus a scenario-1 team
bunched in a corner, where adaptive subdivision matters most) and prints the area points per
cell and the worst error against a tight reference (order 8, ``tau = 2``):

- ``m``: max relative error of the cell masses; ``c``: max centroid error over the diameter;
- ``J``: max relative error of the total cost (the env's reward must stay within 1e-4);
- ``dJ/dp``: max error of the controller's gradient over its own norm (plus 1e-3 J_i, so
  cells with a vanishing gradient do not dominate).

Pick, for each target error, the cheapest (order, tau) row: `evaluate`'s default
(``DEFAULT_TAU = 10``) and the env's (``env.DEFAULT_TAU = 16``) come from this table.

    python benchmarks/accuracy_study.py [--orders 4 6 8] [--taus 6 8 12 16 24] [--seeds 4]
"""

from __future__ import annotations

import argparse

import numpy as np

from supply_env import quadrature, scenarios
from supply_env.coverage import evaluate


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


def errors(coverage, reference, scenario) -> tuple[float, float, float, float]:
    member = reference.member
    m = np.max(np.abs(coverage.mass - reference.mass)[member] / reference.mass[member])
    c = np.max(np.abs(coverage.centroid - reference.centroid)[member]) / scenario.diameter
    j = abs(coverage.total_cost - reference.total_cost) / reference.total_cost
    norm = np.linalg.norm(reference.dcost_dp, axis=-1) + 1e-3 * np.abs(reference.cost)
    g = np.linalg.norm(coverage.dcost_dp - reference.dcost_dp, axis=-1)[member] / norm[member]
    return float(m), float(c), float(j), float(np.max(g))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--orders", type=int, nargs="+", default=[4, 6, 8])
    parser.add_argument("--taus", type=float, nargs="+", default=[6, 8, 12, 16, 24])
    parser.add_argument("--seeds", type=int, default=4, help="scenario draws per paper scenario")
    args = parser.parse_args()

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
                    f"{order:>5} {tau:>5g} {points / cells:>9.0f} " + " ".join(f"{e:>9.1e}" for e in worst), flush=True
                )
    finally:
        quadrature.AREA_ORDER = default_order


if __name__ == "__main__":
    main()

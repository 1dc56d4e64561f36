"""How far below Lloyd's end point the team cost J goes: is "below Lloyd" (issue 24) reachable?

On the held-out episodes of ``supply-env evaluate`` (the env's draws for seeds 10000, 10001, ...;
500 steps at ``tau = 16``), per episode:

- ``lloyd``: `LloydController`'s final J;
- ``local min``: J minimised over all positions at once (L-BFGS-B on J(p), finite-difference
  gradients, ``tau = 12``), started from Lloyd's end point: a centralised lower bound on what
  can be gained near it, with how far the robots had to move;
- ``descent``: J's own gradient descended from the start, every robot moving along
  ``-dJ/dp_i`` (all cells' costs, not only its own; docs/maths.md §5) over its total mass;
- ``lloyd+descent``: Lloyd for ``--switch`` steps, then the same descent;
- ``lloyd+local``: as ``lloyd+descent``, with robot i's gradient summed over its own cells and
  its Voronoi neighbours' only (the cells a robot can compute from what it observes; the
  density's pull on farther cells is left out).

The descents use every cell's derivative with respect to every robot (``pairwise=True``);
``lloyd+descent`` uses the whole team's, so it asks whether some controller beats Lloyd, and
``lloyd+local`` whether one that acts on its neighbourhood does.

    python benchmarks/beyond_lloyd.py [--scenario paper1] [--episodes 8] [--switch 300] [--gain 2]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import minimize

import supply_env
from supply_env.control.controllers import Controller, ControlOutput, LloydController
from supply_env.control.qp import limit_speed
from supply_env.control.simulation import simulate
from supply_env.maths.cost_gradient import cell_gradient, explicit_gradient
from supply_env.maths.coverage import Coverage, evaluate
from supply_env.problem.scenario import Scenario

STEPS = 500
TAU = 16.0


def team_gradient(cov: Coverage, positions: np.ndarray, local: bool = False) -> np.ndarray:
    """(N, 2) dJ/dp_l of the team cost (eq. 9), `supply_env.maths.cost_gradient`'s two parts;
    with ``local``, robot l sums only its own cells and its Voronoi neighbours'."""
    assert cov.dmass_dp_all is not None and cov.dcentroid_dp_all is not None
    cells = cell_gradient(
        cov.member,
        cov.mass,
        cov.centroid,
        positions,
        cov.dmass_dp_all,
        cov.dcentroid_dp_all,
        cov.neighbours if local else None,
    )
    return cells + explicit_gradient(cov.member, cov.mass, cov.centroid, positions)


class TeamDescent(Controller):
    """``u_i = -gain dJ/dp_i / sum_j m_i^j``, speed-limited: with only the own cell's term this is
    a proportional move to the centroid at ``gain`` (1/s)."""

    def __init__(self, gain: float, tau: float = TAU, local: bool = False) -> None:
        self.gain, self.tau, self.local = gain, tau, local

    def compute(self, scenario: Scenario, positions, previous_velocities=None) -> ControlOutput:
        p = np.asarray(positions, dtype=np.float64)
        cov = evaluate(scenario, p, derivatives=True, pairwise=True, tau=self.tau)
        mass = np.where(cov.member, cov.mass, 0.0).sum(axis=0)
        u = -self.gain * team_gradient(cov, p, self.local) / np.where(mass > 0, mass, 1.0)[:, None]
        return ControlOutput(velocities=limit_speed(u, scenario.v_max), coverage=cov, tau=self.tau)


def gradient_check(scenario: Scenario, tau: float = 8.0, step: float = 1e-6) -> float:
    """Largest |team_gradient - central differences of J| over the largest entry, at the start."""
    p = np.asarray(scenario.positions, dtype=np.float64)
    grad = team_gradient(evaluate(scenario, p, derivatives=True, pairwise=True, tau=tau), p)
    numeric = np.zeros_like(p)
    for index in np.ndindex(*p.shape):
        up, down = p.copy(), p.copy()
        up[index] += step
        down[index] -= step
        numeric[index] = (evaluate(scenario, up, tau=tau).total_cost - evaluate(scenario, down, tau=tau).total_cost) / (
            2 * step
        )
    return float(np.max(np.abs(grad - numeric)) / np.max(np.abs(numeric)))


def local_minimum(scenario: Scenario, start: np.ndarray) -> tuple[float, float]:
    """(J at the L-BFGS-B minimum from ``start``, the largest distance a robot moved)."""
    n = start.shape[0]
    low, high = scenario.region.min(axis=0), scenario.region.max(axis=0)
    margin = 1e-6 * scenario.diameter
    bounds = [(low[k % 2] + margin, high[k % 2] - margin) for k in range(2 * n)]

    def cost(x: np.ndarray) -> float:
        p = x.reshape(n, 2)
        return evaluate(scenario, p, tau=12.0).total_cost if scenario.contains(p).all() else np.inf

    res = minimize(cost, start.ravel(), method="L-BFGS-B", bounds=bounds, options=dict(maxiter=300, eps=1e-6))
    return float(res.fun), float(np.max(np.hypot(*(res.x.reshape(n, 2) - start).T)))


def episode(scenario: Scenario, switch: int, gain: float) -> dict[str, float]:
    lloyd = simulate(scenario, LloydController(tau=TAU), STEPS, tau=TAU, cost_every=STEPS)
    lloyd_end = np.asarray(lloyd.positions[-1])
    j_min, moved = local_minimum(scenario, lloyd_end)
    descent = simulate(scenario, TeamDescent(gain), STEPS, tau=TAU, cost_every=STEPS)
    middle = scenario.replace(positions=np.asarray(lloyd.positions[switch]))
    hybrid = simulate(middle, TeamDescent(gain), STEPS - switch, tau=TAU, cost_every=STEPS)
    local = simulate(middle, TeamDescent(gain, local=True), STEPS - switch, tau=TAU, cost_every=STEPS)
    return {
        "lloyd": lloyd.final_cost,
        "local min": j_min,
        "descent": descent.final_cost,
        "lloyd+descent": hybrid.final_cost,
        "lloyd+local": local.final_cost,
        "moved": moved,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenario", default="paper1", help="a registered scenario name")
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--seed", type=int, default=10000, help="seed of the first episode")
    parser.add_argument("--switch", type=int, default=300, help="Lloyd steps before the descent")
    parser.add_argument("--gain", type=float, default=2.0, help="descent gain (1/s)")
    args = parser.parse_args()
    if args.episodes < 1 or not 0 <= args.switch <= STEPS or not args.gain > 0:
        parser.error(f"need --episodes >= 1, 0 <= --switch <= {STEPS} and --gain > 0")
    env = supply_env.parallel_env(scenario=args.scenario, max_cycles=STEPS, tau=TAU)
    rows = []
    header = f"{'seed':>6} {'N':>3} {'lloyd':>10} {'local min':>10} {'descent':>10} {'lloyd+descent':>14} {'lloyd+local':>12} {'moved (m)':>9}"
    for k in range(args.episodes):
        env.reset(seed=args.seed + k)
        scenario = env.scenario
        if k == 0:
            print(f"team_gradient against central differences of J (tau 8): {gradient_check(scenario):.1e} relative")
            print(header)
        row = episode(scenario, args.switch, args.gain)
        rows.append(row)
        print(
            f"{args.seed + k:>6} {scenario.num_robots:>3} {row['lloyd']:>10.3e} {row['local min']:>10.3e} "
            f"{row['descent']:>10.3e} {row['lloyd+descent']:>14.3e} {row['lloyd+local']:>12.3e} {row['moved']:>9.3f}",
            flush=True,
        )
    lloyd = np.array([r["lloyd"] for r in rows])
    for key in ("local min", "descent", "lloyd+descent", "lloyd+local"):
        value = np.array([r[key] for r in rows])
        print(
            f"{key}: median {np.median(value):.3e}, {np.median(value) / np.median(lloyd):.2f}x Lloyd's median; "
            f"median ratio {np.median(value / lloyd):.2f}; below Lloyd in {np.mean(value < lloyd):.0%} of episodes"
        )


if __name__ == "__main__":
    main()

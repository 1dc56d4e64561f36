"""The QP controller's velocity error at a quadrature tau, against tau = 2, in units of v_max.

The 32 states of docs/accuracy.md ("The controller at the env's tau"): paper scenarios 1 and 2,
seeds 0-3, steps 0, 10, 33 and 100 of a 100-step QP run at the tau measured; at each state the
known- and hidden-capacity QP velocities at that tau are compared with the same controller at
tau = 2 (itself within ~1e-9 v_max of tau = 1).

    python benchmarks/qp_accuracy.py [--taus 24 20 16] [--wide-factor 1.25]
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from supply_env.control.controllers import QPController
from supply_env.control.simulation import simulate
from supply_env.maths import quadrature
from supply_env.problem import scenarios

STEPS = (0, 10, 33, 100)


def velocity_errors(tau: float) -> dict[bool, list[float]]:
    """Max |u(tau) - u(2)| / v_max per state, for known (False) and hidden (True) capacities."""
    errors: dict[bool, list[float]] = {False: [], True: []}
    for k in (1, 2):
        for seed in range(4):
            sc = scenarios.paper(k, seed=seed)
            traj = simulate(sc, QPController(tau=tau), max(STEPS), tau=tau)
            for step in STEPS:
                p = traj.positions[step]
                prev = traj.velocities[step - 1] if step > 0 else np.zeros((sc.num_robots, 2))
                for hidden in (False, True):
                    coarse = QPController(hidden_capacity=hidden, tau=tau).velocities(sc, p, prev)
                    tight = QPController(hidden_capacity=hidden, tau=2.0).velocities(sc, p, prev)
                    errors[hidden].append(float(np.abs(coarse - tight).max()) / sc.v_max)
    return errors


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--taus", type=float, nargs="+", default=[24.0, 20.0, 16.0])
    parser.add_argument(
        "--wide-factor",
        type=float,
        default=quadrature.WIDE_SPAN_FACTOR,
        help="quadrature.WIDE_SPAN_FACTOR for this run (1 turns the wide rule off)",
    )
    args = parser.parse_args()
    if any(t <= 0 for t in args.taus) or args.wide_factor <= 0:
        parser.error("every --taus value and --wide-factor must be > 0")
    quadrature.WIDE_SPAN_FACTOR = args.wide_factor
    print(f"wide factor {args.wide_factor:g}; error of the QP velocities against tau = 2, units of v_max")
    for tau in tqdm(args.taus, desc="taus", leave=False):
        errors = velocity_errors(tau)
        both = errors[False] + errors[True]
        print(
            f"tau {tau:g}: max known {max(errors[False]):.1e}, hidden {max(errors[True]):.1e}; "
            f"median {np.median(both):.1e} ({len(both)} evaluations)",
            flush=True,
        )


if __name__ == "__main__":
    main()

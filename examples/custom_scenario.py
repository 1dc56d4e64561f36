"""A scenario of your own: a corridor with two demands, evaluated and simulated.

Run:  python examples/custom_scenario.py [out.png]
Builds a `Scenario` (validated on construction), evaluates the paper's cost and its derivatives
once, simulates the QP controller and Lloyd for 200 steps each and plots the final cells.
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from supply_env import Scenario, simulate  # noqa: E402
from supply_env.control.controllers import LloydController, QPController  # noqa: E402
from supply_env.maths.coverage import evaluate  # noqa: E402
from supply_env.viz.plotting import draw_configuration  # noqa: E402

corridor = Scenario(
    region=[[0, 0], [4, 0], [4, 1.5], [0, 1.5]],  # counter-clockwise convex polygon (m)
    demand_locations=[[0.5, 0.75], [3.5, 0.75]],  # two demands ...
    demands=[[10.0, 0.0], [5.0, 5.0]],  # ... asking for resources 0 and 1
    supplies=[[4.0, 0.0], [2.0, 3.0], [0.0, 6.0]],  # three robots' supplies
    positions=[[1.8, 0.5], [2.0, 1.0], [2.2, 0.5]],  # their start
    sigma=0.5,
)

coverage = evaluate(corridor, corridor.positions, derivatives=True)
print(f"J at the start: {coverage.total_cost:.4g}; cell masses per demand:\n{coverage.mass}")

for name, controller in (("QP (eq. 10)", QPController()), ("Lloyd", LloydController())):
    trajectory = simulate(corridor, controller, steps=200)
    print(f"{name:12s} J: {trajectory.total_cost[0]:.4g} -> {trajectory.total_cost[-1]:.4g}")
    assert trajectory.total_cost[-1] < trajectory.total_cost[0]

figure, ax = plt.subplots(figsize=(8, 3.5))
draw_configuration(ax, corridor, trajectory.positions[-1], title="Lloyd after 200 steps")
out = sys.argv[1] if len(sys.argv) > 1 else "custom_scenario.png"
figure.savefig(out, dpi=80)
plt.close(figure)
print(f"final cells (Lloyd) drawn in {out}")

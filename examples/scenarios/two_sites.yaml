# Two delivery sites on a 2 m x 1.5 m field, three resource types (say medicine, blood, water).
# Site 0 at (0.5, 0.5) asks for 20 medicine and 10 blood, site 1 at (1.5, 1.0) for 5 blood and
# 25 water; six robots start along the far walls. Format: docs/scenario_files.md (lengths in m,
# v_max in m/s, dt in s). Use it with, e.g.,
#   supply-env evaluate --scenario examples/scenarios/two_sites.yaml --policies qp qp-hidden lloyd
name: two_sites
region:
- [0.0, 0.0]
- [2.0, 0.0]
- [2.0, 1.5]
- [0.0, 1.5]
demand_locations:
- [0.5, 0.5]
- [1.5, 1.0]
demands:
- [20.0, 10.0, 0.0]
- [0.0, 5.0, 25.0]
supplies:
- [12.0, 0.0, 0.0]
- [10.0, 4.0, 0.0]
- [8.0, 8.0, 0.0]
- [0.0, 5.0, 15.0]
- [0.0, 0.0, 20.0]
- [0.0, 0.0, 12.0]
positions:
- [0.3, 1.2]
- [0.6, 1.3]
- [0.9, 1.2]
- [1.1, 0.3]
- [1.4, 0.2]
- [1.7, 0.3]
sigma: 0.12
Sigma:
- [1.0, 0.0]
- [0.0, 1.0]
v_max: 0.1
dt: 0.1

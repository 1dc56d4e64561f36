"""Voronoi cells: tiling, edge tags, degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest

from supply_env import Scenario
from supply_env.maths.geometry import BOUNDARY, polygon_area, voronoi_cells
from supply_env.problem import scenarios
from tests.cases import PENTAGON


def _check_tiling(region, positions, cells):
    area = polygon_area(region)
    assert sum(polygon_area(c.vertices) for c in cells) == pytest.approx(area, rel=1e-9)
    for c in cells:
        if len(c.vertices):
            assert polygon_area(c.vertices) > 0  # counter-clockwise
    # every vertex of a cell is at least as close to its site as to any other site
    for c in cells:
        d = np.linalg.norm(c.vertices[:, None, :] - positions[None], axis=-1)
        own = d[:, c.robot]
        assert np.all(own <= d.min(axis=1) + 1e-9)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("region", [scenarios.SQUARE, PENTAGON], ids=["square", "pentagon"])
def test_cells_tile_and_tags_are_consistent(seed, region):
    rng = np.random.default_rng(seed)
    n = 12
    # sample inside the region by rejection
    lo, hi = region.min(0), region.max(0)
    sc = Scenario(
        region=region, demand_locations=[[0.0, 0.0]], demands=[[1.0]], supplies=[[1.0]], positions=[[0.0, 0.0]]
    )
    pts = []
    while len(pts) < n:
        q = rng.uniform(lo, hi)
        if sc.contains(q[None])[0]:
            pts.append(q)
    positions = np.array(pts)
    cells = voronoi_cells(sc.region, positions, np.arange(n))
    _check_tiling(sc.region, positions, cells)
    for c in cells:
        for k, tag in enumerate(c.tags):
            a, b = c.vertices[k], c.vertices[(k + 1) % len(c.vertices)]
            mid = (a + b) / 2
            if tag == BOUNDARY:
                # on the region's boundary: the largest signed distance to its edge lines is 0
                e = np.roll(sc.region, -1, 0) - sc.region
                nrm = np.stack([e[:, 1], -e[:, 0]], 1) / np.hypot(*e.T)[:, None]
                assert np.max(np.einsum("vk,vk->v", mid - sc.region, nrm)) == pytest.approx(0, abs=1e-9)
            else:
                # on the bisector of the site and the tagged neighbour
                assert np.linalg.norm(mid - positions[c.robot]) == pytest.approx(
                    np.linalg.norm(mid - positions[tag]), abs=1e-9
                )
                assert c.robot in cells[tag].tags


def test_single_robot_cell_is_the_region():
    cells = voronoi_cells(PENTAGON, np.array([[0.0, 0.0]]), np.array([0]))
    assert polygon_area(cells[0].vertices) == pytest.approx(polygon_area(PENTAGON), rel=1e-12)
    assert np.all(cells[0].tags == BOUNDARY)


def test_coincident_robots_split_the_cell_deterministically():
    positions = np.array([[0.2, 0.1], [0.2, 0.1], [-0.5, 0.5]])
    a = voronoi_cells(scenarios.SQUARE, positions, np.arange(3))
    b = voronoi_cells(scenarios.SQUARE, positions, np.arange(3))
    _check_tiling(scenarios.SQUARE, positions, a)
    assert a[0].degenerate and a[1].degenerate and not a[2].degenerate
    assert polygon_area(a[0].vertices) > 0 and polygon_area(a[1].vertices) > 0
    np.testing.assert_array_equal(a[0].vertices, b[0].vertices)


def test_collinear_and_boundary_robots():
    positions = np.array([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])  # collinear, on edges and a vertex
    cells = voronoi_cells(scenarios.SQUARE, positions, np.arange(4))
    _check_tiling(scenarios.SQUARE, positions, cells)


def test_subset_of_members_uses_global_indices():
    positions = np.array([[-0.5, 0.0], [0.9, 0.9], [0.5, 0.0]])
    cells = voronoi_cells(scenarios.SQUARE, positions, np.array([0, 2]))
    assert [c.robot for c in cells] == [0, 2]
    assert set(cells[0].tags[cells[0].tags != BOUNDARY]) == {2}
    assert polygon_area(cells[0].vertices) == pytest.approx(2.0)

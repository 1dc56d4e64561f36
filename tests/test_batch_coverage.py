"""Copy independence of the one engine: copy e's results do not depend on E or on the other copies.

`coverage.evaluate` is the engine run on a batch of one copy, so "alone" below is that; the
batch runs the same compiled code on every item in parallel, hence equal bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from supply_env.maths import density, presplit
from supply_env.maths.coverage import ScenarioBatch, evaluate, evaluate_batch
from supply_env.problem import scenarios
from tests.cases import maths_cases

_FIELDS = ("member", "mass", "centroid", "cost", "degenerate", "num_points", "log_mass", "log_cost")
_DERIVATIVES = (
    "dmass_dp",
    "dcentroid_dp",
    "dcost_dp",
    "dmass_dt",
    "dcentroid_dt",
    "dcost_dt",
    "dlog_mass_dp",
    "dlog_mass_dt",
    "dcost_dp_over_mass",
    "dcost_dt_over_mass",
)
_PAIRWISE = ("dmass_dp_all", "dcentroid_dp_all")


def _assert_copy_equals_evaluate(batch_cov, e, scenario, positions, velocities, **kwargs):
    """Copy e of ``batch_cov`` holds what `evaluate` (the engine on that copy alone) gives."""
    n, m = scenario.num_robots, scenario.num_demands
    cov = evaluate(scenario, positions, velocities, **kwargs)
    names = _FIELDS + (_DERIVATIVES if kwargs.get("derivatives") else ())
    for name in names:
        got, want = getattr(batch_cov, name)[e, :m, :n], getattr(cov, name)
        assert np.array_equal(got, want), f"copy {e}: {name} differs by {np.max(np.abs(got - want))}"
    for name in _PAIRWISE if kwargs.get("pairwise") else ():
        got, want = getattr(batch_cov, name)[e, :m, :n, :n], getattr(cov, name)
        assert np.array_equal(got, want), f"copy {e}: {name} differs"
    assert np.array_equal(batch_cov.neighbours[e, :m, :n, :n], cov.neighbours)
    assert batch_cov.total_cost[e] == cov.total_cost
    assert batch_cov.log_total_cost[e] == cov.log_total_cost
    # padding: nothing outside the copy's own block
    assert not batch_cov.member[e, m:].any() and not batch_cov.member[e, :, n:].any()
    assert np.all(batch_cov.cost[e, m:] == 0.0) and np.all(batch_cov.cost[e, :, n:] == 0.0)


def _inside_positions(scenario, rng):
    lo, hi = scenario.region.min(axis=0), scenario.region.max(axis=0)
    pts = rng.uniform(lo, hi, size=(4 * scenario.num_robots, 2))
    return pts[scenario.contains(pts)][: scenario.num_robots]


@pytest.mark.parametrize("derivatives", [False, True])
@pytest.mark.parametrize("time_mode", ["paper", "full"])
def test_every_copy_independent_of_the_others(derivatives, time_mode):
    # variable teams (paper 1: N in 5..15) and variable M (paper 2: 2..4) in one batch, plus
    # the maths cases (pentagon, non-identity Sigma, bunched, on the boundary, a robot in no
    # partition, a single-robot partition) padded to the largest
    cases = [c for name, c in maths_cases().items() if name != "hardware"]
    scs = cases + [scenarios.paper(1, seed=s) for s in range(6)] + [scenarios.paper(2, seed=s) for s in range(6)]
    batch = ScenarioBatch(scs)
    rng = np.random.default_rng(0)
    for start in (True, False):
        p = np.zeros((len(scs), batch.max_robots, 2))
        v = np.zeros_like(p)
        for e, sc in enumerate(scs):
            p[e, : sc.num_robots] = sc.positions if start else _inside_positions(sc, rng)
            v[e, : sc.num_robots] = 0.1 * rng.normal(size=(sc.num_robots, 2))
        kwargs = dict(derivatives=derivatives, time_mode=time_mode, tau=16.0)
        cov = evaluate_batch(batch, p, v, **kwargs)
        for e, sc in enumerate(scs):
            n = sc.num_robots
            _assert_copy_equals_evaluate(cov, e, sc, p[e, :n], v[e, :n], **kwargs)


def test_thread_count_does_not_change_results():
    scs = [scenarios.paper(2, seed=s) for s in range(5)]
    batch = ScenarioBatch(scs)
    p = np.stack([sc.positions for sc in scs])
    one = evaluate_batch(batch, p, num_threads=1)
    two = evaluate_batch(batch, p, num_threads=2) if _max_threads() >= 2 else one
    for name in _FIELDS:
        assert np.array_equal(getattr(one, name), getattr(two, name))


def _max_threads():
    import numba

    return numba.config.NUMBA_NUM_THREADS


def test_copies_do_not_depend_on_the_batch_size_or_order():
    """Copy e's block is the same in batches of 1, 3 and 7 copies, padded more or less, and in
    any order (`ScenarioBatch.take`)."""
    scs = [scenarios.paper(2, seed=s) for s in range(3)] + [scenarios.paper(1, seed=s) for s in range(4)]
    rng = np.random.default_rng(4)
    big = ScenarioBatch(scs, max_robots=16, max_demands=5)
    p = np.zeros((len(scs), 16, 2))
    v = np.zeros_like(p)
    for e, sc in enumerate(scs):
        p[e, : sc.num_robots] = sc.positions
        v[e, : sc.num_robots] = 0.1 * rng.normal(size=(sc.num_robots, 2))
    kwargs = dict(derivatives=True, time_mode="full", pairwise=True)
    full = evaluate_batch(big, p, v, **kwargs)
    order = np.array([6, 0, 3])
    part = evaluate_batch(big.take(order), p[order], v[order], **kwargs)
    for k, e in enumerate(order):
        n, m = scs[e].num_robots, scs[e].num_demands
        one = evaluate_batch(ScenarioBatch([scs[e]]), p[e : e + 1, :n], v[e : e + 1, :n], **kwargs)
        for name in _FIELDS + _DERIVATIVES:
            want = getattr(one, name)[0]
            assert np.array_equal(getattr(full, name)[e, :m, :n], want), name
            assert np.array_equal(getattr(part, name)[k, :m, :n], want), name
        for name in _PAIRWISE:
            want = getattr(one, name)[0]
            assert np.array_equal(getattr(full, name)[e, :m, :n, :n], want), name
            assert np.array_equal(getattr(part, name)[k, :m, :n, :n], want), name
        assert full.total_cost[e] == part.total_cost[k] == one.total_cost[0]
        assert full.log_total_cost[e] == part.log_total_cost[k] == one.log_total_cost[0]


def test_pairwise_cells_and_cell_positions_as_evaluate():
    """Everything `evaluate` offers, per copy: the pairwise derivatives, the domain-fixed cells
    of ``cell_positions`` and the cell polygons."""
    scs = [maths_cases()["pentagon"], scenarios.paper(1, seed=5), scenarios.paper(2, seed=1)]
    batch = ScenarioBatch(scs)
    rng = np.random.default_rng(8)
    p = np.zeros((3, batch.max_robots, 2))
    for e, sc in enumerate(scs):
        p[e, : sc.num_robots] = sc.positions
    shifted = p + np.where(np.arange(batch.max_robots)[None, :, None] < batch.num_robots[:, None, None], 1e-3, 0.0)
    for e, sc in enumerate(scs):
        inside = sc.contains(shifted[e, : sc.num_robots])
        shifted[e, : sc.num_robots][~inside] = p[e, : sc.num_robots][~inside]
    v = 0.05 * rng.normal(size=p.shape)
    kwargs = dict(derivatives=True, time_mode="paper", pairwise=True)
    cov = evaluate_batch(batch, p, v, cell_positions=shifted, cells=True, **kwargs)
    for e, sc in enumerate(scs):
        n = sc.num_robots
        _assert_copy_equals_evaluate(cov, e, sc, p[e, :n], v[e, :n], cell_positions=shifted[e, :n], **kwargs)
        alone = evaluate(sc, p[e, :n], v[e, :n], cell_positions=shifted[e, :n], **kwargs)
        assert len(cov.cells[e]) == len(alone.cells) == sc.num_demands
        for row, want in zip(cov.cells[e], alone.cells, strict=True):
            assert len(row) == len(want) == n
            for got, poly in zip(row, want, strict=True):
                assert (got is None) == (poly is None)
                if poly is not None:
                    assert np.array_equal(got, poly) and not got.flags.writeable
    assert evaluate_batch(batch, p).cells is None  # only when asked


def test_the_pre_split_is_per_item(monkeypatch):
    """Only the hardware arena's partitions (fan triangles spanning > `presplit.PRESPLIT_NATS`)
    are split in numpy, one call per (copy, partition) item, beside untouched paper copies; each
    copy still gets what it gets alone."""
    calls = []
    split = presplit.split

    def spy(triangles, n_cells, partition, mu, span):
        calls.append(n_cells)
        return split(triangles, n_cells, partition, mu, span)

    monkeypatch.setattr(presplit, "split", spy)
    hw = maths_cases()["hardware"]
    scs = [scenarios.paper(1, seed=1), hw, scenarios.paper(1, seed=2)]
    batch = ScenarioBatch(scs)
    p = np.zeros((3, batch.max_robots, 2))
    for e, sc in enumerate(scs):
        p[e, : sc.num_robots] = sc.positions
    cov = evaluate_batch(batch, p, derivatives=True)
    members = hw.membership.sum(axis=1)
    assert 0 < len(calls) <= hw.num_demands and all(n in members for n in calls)
    for e, sc in enumerate(scs):
        _assert_copy_equals_evaluate(cov, e, sc, sc.positions, None, derivatives=True)


def test_set_replaces_one_copy():
    scs = [scenarios.paper(1, seed=s) for s in range(3)]
    batch = ScenarioBatch(scs, max_robots=15)
    new = scenarios.paper(1, seed=11)
    batch.set(1, new)
    p = np.zeros((3, 15, 2))
    for e, sc in enumerate(batch.scenarios):
        p[e, : sc.num_robots] = sc.positions
    cov = evaluate_batch(batch, p)
    assert batch.scenarios[1] is new
    for e, sc in enumerate(batch.scenarios):
        _assert_copy_equals_evaluate(cov, e, sc, sc.positions, None)


def test_kernel_terms_batched_equal_one_partition_at_a_time():
    rng = np.random.default_rng(3)
    precision = np.array([[9.0, 2.5], [2.5, 4.0]])
    sites = rng.uniform(-1, 1, size=(4, 3, 7, 2))
    log_w = rng.normal(size=(4, 3, 7))
    batched = density.kernel_terms(precision, sites, log_w)
    assert batched.shape == (4, 3, 3, 7)
    for a in range(4):
        for b in range(3):
            assert np.array_equal(batched[a, b], density.kernel_terms(precision, sites[a, b], log_w[a, b]))
    # and it is y_l(q) = log w_l - (q - p_l)^T A (q - p_l) + q^T A q, eq. (8)'s exponent
    q = np.array([0.3, -0.2])
    y = batched[0, 0, 0] * q[0] + batched[0, 0, 1] * q[1] + batched[0, 0, 2]
    d = q - sites[0, 0]
    want = log_w[0, 0] - np.einsum("lk,kc,lc->l", d, precision, d) + q @ precision @ q
    np.testing.assert_allclose(y, want, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize(
    "call, error, match",
    [
        (lambda b, p: evaluate_batch(b, p[:, :3]), ValueError, "positions must have shape"),
        (lambda b, p: evaluate_batch(b, "x"), TypeError, "positions must be a numeric array"),
        (
            lambda b, p: evaluate_batch(b, np.where(np.arange(15)[None, :, None] == 0, np.nan, p)),
            ValueError,
            r"positions\[0, 0\]",
        ),
        (lambda b, p: evaluate_batch(b, p + 5.0), ValueError, "outside copy 0's region"),
        (lambda b, p: evaluate_batch(b, p, tau=0.0), ValueError, "tau must be"),
        (lambda b, p: evaluate_batch(b, p, time_mode="x"), ValueError, "time_mode must be"),
        (lambda b, p: evaluate_batch(b, p, num_threads=0), ValueError, "num_threads must be in"),
        (lambda b, p: evaluate_batch(b, p, num_threads=1.5), TypeError, "num_threads must be an int"),
        (lambda b, p: evaluate_batch(b, p, pairwise=True), ValueError, "pairwise=True needs derivatives=True"),
        (lambda b, p: evaluate_batch(b, p, cells=1), TypeError, "cells must be a bool"),
        (lambda b, p: evaluate_batch(b, p, cell_positions=p[:1]), ValueError, "cell_positions must have shape"),
        (lambda b, p: evaluate_batch("b", p), TypeError, "batch must be"),
        (lambda b, p: b.set(0, "s"), TypeError, "scenario must be"),
        (lambda b, p: ScenarioBatch([]), ValueError, "at least one"),
        (lambda b, p: ScenarioBatch([scenarios.paper(1, seed=0)], max_robots=2), ValueError, "padded for 2"),
    ],
)
def test_bad_input_is_named(call, error, match):
    scs = [scenarios.paper(1, seed=s) for s in range(2)]
    batch = ScenarioBatch(scs, max_robots=15)
    p = np.zeros((2, 15, 2))
    for e, sc in enumerate(scs):
        p[e, : sc.num_robots] = sc.positions
    with pytest.raises(error, match=match):
        call(batch, p)

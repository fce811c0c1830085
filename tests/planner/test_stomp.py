"""STOMP: 100 random cell-to-cell traversals around a person's arm, pinned endpoints, limits, seeds."""
from __future__ import annotations

import numpy as np

from studies.traversal import free_traversal_cells, traversal_queries
from services.planner.collision import World, human_obstacles
from services.planner.stomp import Stomp, StompConfig, quintic_seed
from shared.workcell import arm
from services.planner.person import points_of
from tests.planner.conftest import reaching_person


def test_stomp_solves_100_random_traversals_around_a_persons_arm(goals):
    world = World(table_z=0.0).with_obstacles(*human_obstacles(points_of(reaching_person()), 0.03))
    assert len(free_traversal_cells(goals, world)) < 50  # the arm really blocks some cells' traversal poses
    stomp = Stomp(StompConfig(time_budget_s=None), seed=1)
    seeds_in_collision = 0
    vmax = arm.MAX_VELOCITY * (1 + 1e-9)
    for _, _, q0, qg in traversal_queries(goals, world, n=100, seed=0):
        seed = quintic_seed(q0, qg, 32, 1.0)
        seeds_in_collision += not world.path_valid(seed)
        res = stomp.solve(world, q0, qg)
        assert res.collision_free
        assert world.path_valid(res.path, resolution=0.005, min_clearance=0.0)  # a finer, independent check
        np.testing.assert_array_equal(res.path[0], q0)
        np.testing.assert_array_equal(res.path[-1], qg)
        assert np.all(res.path >= arm.LOWER) and np.all(res.path <= arm.UPPER)
        speed = np.abs(np.diff(res.path, axis=0)) / np.diff(res.times)[:, None]
        assert np.all(speed <= vmax)
    # the test is about optimisation, not about seeds that happen to be free already
    assert seeds_in_collision >= 25, seeds_in_collision


def test_a_valid_seed_is_returned_as_is(goals):
    world = World(table_z=0.0)
    q0, qg = goals.goal("traverse", (0, 0)), goals.goal("traverse", (4, 9))
    res = Stomp(StompConfig(), seed=0).solve(world, q0, qg)
    assert res.seed_valid and res.collision_free and res.iterations == 0
    np.testing.assert_allclose(res.path, quintic_seed(q0, qg, 32, res.duration))


def test_start_and_goal_stay_pinned_and_start_velocity_is_kept(goals):
    world = World(table_z=0.0).with_obstacles(*human_obstacles(points_of(reaching_person()), 0.03))
    q0, qg = goals.goal("traverse", (4, 0)), goals.goal("traverse", (4, 9))
    v0 = 0.3 * np.sign(qg - q0) * arm.MAX_VELOCITY * 0.5
    res = Stomp(StompConfig(time_budget_s=None), seed=2).solve(world, q0, qg, v0=v0)
    assert res.collision_free
    np.testing.assert_array_equal(res.path[0], q0)
    np.testing.assert_array_equal(res.path[-1], qg)
    dt = res.duration / (len(res.path) - 1)
    v_first = (res.path[1] - res.path[0]) / dt
    np.testing.assert_allclose(v_first, v0, atol=0.05 * np.abs(v0).max() + 0.02)
    np.testing.assert_allclose(res.path[-2], qg, atol=0.02)  # comes to rest at the goal


def test_noise_is_smooth_and_the_update_never_raises_the_cost(goals):
    stomp = Stomp(StompConfig(time_budget_s=None, max_iterations=15), seed=3)
    # exploration noise from R^-1 is smooth: its second differences are small next to its size
    z = np.random.default_rng(0).standard_normal((len(stomp.free), 200))
    eps = stomp.noise_chol @ z
    assert np.abs(np.diff(eps, 2, axis=0)).mean() < 0.3 * np.abs(eps).mean()  # white noise: ~2.4
    world = World(table_z=0.0).with_obstacles(*human_obstacles(points_of(reaching_person()), 0.03))
    res = stomp.solve(world, goals.goal("traverse", (4, 0)), goals.goal("traverse", (4, 9)))
    assert all(b <= a for a, b in zip(res.history, res.history[1:]))

"""Scenarios by name: a scenario is one function in `layout.SCENARIOS`, and the config, the layout,
the scene and the env take it from the registry."""

import typing

import jax
import mujoco
import numpy as np
import pytest

from commq_mjx import geometry, layout
from commq_mjx.config import RunConfig, ScenarioConfig, schema, validate
from commq_mjx.env import CommqNavEnv


def swap(cfg) -> layout.Regions:
    """Rows cross the arena west to east in reversed order (row j ends in row K-1-j), round one
    sphere at the centre."""
    k, L = cfg.num_communities, cfg.arena
    ys = L * (np.arange(k) + 0.5) / k
    return layout.Regions(deploy=np.stack([np.full(k, 0.15 * L), ys], 1),
                          goal=np.stack([np.full(k, 0.85 * L), ys[::-1]], 1),
                          half=min(cfg.region_half, L / (2 * k) - 2 * cfg.robot_radius),
                          obstacles=(("sphere", (L / 2, L / 2), (0.05 * L,)),))


def test_the_config_offers_the_registry():
    assert typing.get_args(schema.ScenarioName) == tuple(layout.SCENARIOS) == geometry.scenario_names()
    for name, build in layout.SCENARIOS.items():
        cfg = ScenarioConfig(name=name, num_robots=30, num_communities=3)
        layout.check_fits(cfg)
        regions = build(cfg)
        assert [(o.kind, o.center, o.size) for o in cfg.obstacle_set] == [
            (kind, tuple(map(float, c)), tuple(map(float, s))) for kind, c, s in regions.obstacles]


def test_a_new_scenario_is_one_function_and_one_line():
    layout.SCENARIOS["swap"] = swap  # the one line
    try:
        cfg = ScenarioConfig(name="swap", num_robots=6, num_communities=3, episode_steps=20)
        validate(RunConfig(scenario=cfg))  # a known name whose layout fits
        lay = layout.scenario_layout(cfg)
        want = swap(cfg)
        np.testing.assert_array_equal(lay.deploy_centers, want.deploy)
        np.testing.assert_array_equal(lay.goal_centers, want.goal)
        np.testing.assert_allclose(lay.travel_heading, np.arctan2(*(want.goal - want.deploy).T[::-1]))
        assert cfg.obstacle_set == (geometry.Obstacle("sphere", (25.0, 25.0), (2.5,)),)

        env = CommqNavEnv(cfg)
        sphere = mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "obstacle0")
        assert env.mj_model.geom_type[sphere] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert env.mj_model.geom_size[sphere][0] == pytest.approx(2.5)
        world = jax.jit(env.reset)(jax.random.PRNGKey(3)).info["world"]
        pos, goal, labels = np.asarray(world.pos), np.asarray(world.goal), cfg.assigned_labels
        assert np.all(np.abs(pos - lay.deploy_centers[labels]) <= lay.deploy_half[labels] + 1e-4)
        for k in range(3):  # each community's goal places are its formation, centred on its goal centre
            np.testing.assert_allclose(goal[labels == k].mean(0), want.goal[k], atol=1e-4)
        assert layout.obstacle_clearance(goal, cfg.obstacle_set).min() > cfg.robot_radius
    finally:
        layout.SCENARIOS.pop("swap")
    with pytest.raises(ValueError, match=r"name='swap' is invalid: allowed one of \('formation', 'crossing'"):
        ScenarioConfig(name="swap")

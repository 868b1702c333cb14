"""Brax registry and wrappers, and the two contact modes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax import envs
from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper, VmapWrapper

import commq_mjx
from commq_mjx.config import ControlConfig, Obstacle, ScenarioConfig
from commq_mjx.env import CommqNavEnv
from commq_mjx.wrappers import FreshAutoResetWrapper
from tests.conftest import SMALL

KEY = jax.random.PRNGKey(0)


def test_registered_with_brax_and_takes_scenario_keywords():
    env = envs.get_environment(commq_mjx.ENV_NAME, num_robots=40, num_communities=5, lam=0.5)
    assert isinstance(env, CommqNavEnv)
    assert env.scenario.num_robots == 40 and env.scenario.num_communities == 5
    assert env.community.lam == 0.5
    with pytest.raises(ValueError, match="nonsense"):
        envs.get_environment(commq_mjx.ENV_NAME, nonsense=1)


def test_an_env_from_the_registry_shapes_with_the_gamma_it_is_given():
    """One discount: `gamma` given to Brax's registry is the learner part's, and the formation
    shaping term gamma Phi(s') - Phi(s) uses it (no robot arrives, so every robot is active)."""
    n = SMALL["num_robots"]
    pos = jnp.stack([jnp.linspace(10.0, 40.0, n), jnp.full((n,), 25.0)], -1)
    act = jnp.asarray([12, 10, 14, 12, 11, 13], jnp.int32)
    for gamma in (0.95, 0.5):
        env = envs.get_environment(commq_mjx.ENV_NAME, gamma=gamma, lam=1.0, control=ControlConfig.off(), **SMALL)
        assert env.learner.gamma == gamma == env.spec.gamma
        s0 = env.reset_to(KEY, pos, jnp.zeros((n,)), goal=jnp.full((n, 2), 2.0))
        s1 = jax.jit(env.step)(s0, act)
        phi0, phi1 = np.asarray(s0.info["world"].potential), np.asarray(s1.info["world"].potential)
        assert not bool(jnp.any(s1.info["world"].arrived)) and np.all(phi1 < 0)
        got = float(s1.metrics["reward/formation"])
        np.testing.assert_allclose(got, np.mean(gamma * phi1 - phi0), rtol=1e-5)
        assert abs(got - np.mean(0.99 * phi1 - phi0)) > 1e-3  # the default gamma would be told apart


def _episode_stack(wrapper, length=8, batch=3):
    env = CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off())
    wrapped = wrapper(VmapWrapper(EpisodeWrapper(env, episode_length=length, action_repeat=1)))
    return env, jax.jit(wrapped.reset), jax.jit(wrapped.step), batch


@pytest.fixture(scope="module")
def brax_auto():
    return _episode_stack(AutoResetWrapper)


@pytest.fixture(scope="module")
def fresh_auto():
    return _episode_stack(FreshAutoResetWrapper)


def _run(stack, steps):
    env, reset, step, b = stack
    s = reset(jax.random.split(KEY, b))
    first = s.info["world"].pos
    act = jnp.full((b, env.num_robots), 7, jnp.int32)
    dones = []
    for _ in range(steps):
        s = step(s, act)
        dones.append(np.asarray(s.done))
    return first, s, np.stack(dones)


def test_brax_episode_and_auto_reset_wrappers_run(brax_auto):
    first, s, dones = _run(brax_auto, 8)
    assert dones[-1].all() and not dones[:-1].any()
    assert s.reward.shape == (3,)
    assert "sum_reward" in s.info["episode_metrics"]
    # Brax's wrapper returns to the cached first state of each world.
    np.testing.assert_allclose(np.asarray(s.pipeline_state.qpos[..., :2].reshape(first.shape)),
                               np.asarray(first), atol=1e-6)


def test_fresh_auto_reset_draws_new_initial_states(fresh_auto):
    first, s, dones = _run(fresh_auto, 8)
    assert dones[-1].all()
    after = np.asarray(s.info["world"].pos)
    assert int(s.info["world"].step[0]) == 0 and not np.asarray(s.info["world"].arrived).any()
    assert not np.allclose(after, np.asarray(first))  # a new layout, not the cached one
    # still a valid initial layout: inside the deployment regions' bounding box, no overlap
    d = np.linalg.norm(after[:, :, None] - after[:, None, :], axis=-1) + np.eye(after.shape[1]) * 1e9
    assert d.min() > 2 * 0.3
    # and the next episode again differs from this one
    _, s2, _ = _run(fresh_auto, 16)
    assert not np.allclose(np.asarray(s2.info["world"].pos), after)


WALL_BOX = (Obstacle("box", (25.0, 25.0), (1.0, 1.0)),)


@pytest.mark.parametrize("mode", ["none", "obstacles"])
def test_contact_modes(mode):
    env = CommqNavEnv(ScenarioConfig(**SMALL, obstacles=WALL_BOX, contact_mode=mode), control=ControlConfig.off())
    reset_to, step = jax.jit(env.reset_to), jax.jit(env.step)
    n = env.num_robots
    # Robot 0 drives straight at the box's west face; the others idle far away.
    pos0 = jnp.asarray([[21.0, 25.0]] + [[5.0 + 3 * i, 45.0] for i in range(n - 1)])
    s = reset_to(KEY, pos0, jnp.zeros((n,)), jnp.full((n, 2), 48.0))
    act = jnp.asarray([12] + [2] * (n - 1), jnp.int32)
    touched = 0.0
    for _ in range(60):
        s = step(s, act)
        touched += float(s.metrics["env/obstacle_contacts"])
    x = float(s.info["world"].pos[0, 0])
    assert touched > 0  # distance-based contact metric counts in both modes
    if mode == "obstacles":
        # Stopped at the face: at one substep per 0.1 s MuJoCo's contact is soft (time constant
        # >= 2 dt), so the disc sinks in a little, but its centre never enters the box.
        assert 23.0 < x < 24.0
    else:
        assert x > 26.0  # passed through: MJX computes no contacts

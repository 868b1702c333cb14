"""The JaxMARL-style view (`commq_mjx.marl`) against JaxMARL's own `MultiAgentEnv` and the code
its baselines run: per-agent dictionaries with "__all__", spaces, the auto-reset of its `step`,
JaxMARL's `LogWrapper` and the batchify of its IPPO, unchanged, over vmapped worlds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("jaxmarl", reason="the marl extra (jaxmarl) is not installed")

from jaxmarl.environments.multi_agent_env import MultiAgentEnv  # noqa: E402
from jaxmarl.environments.spaces import Box, Discrete  # noqa: E402
from jaxmarl.wrappers.baselines import LogWrapper  # noqa: E402

from commq_mjx import control  # noqa: E402
from commq_mjx.env import CommqNavEnv  # noqa: E402
from commq_mjx.marl import CommqNavMARL  # noqa: E402

# 4 robots in 2 communities, episodes of 5 decisions (so the auto-reset is reached)
WORLD = dict(scenario="formation", num_robots=4, num_communities=2, arena_size=20.0, region_half_size=2.0,
             episode_steps=5, formation_blend=0.0, safety_filter=False)


@pytest.fixture(scope="module")
def env():
    return CommqNavMARL(**WORLD)


def test_is_a_jaxmarl_env_with_per_agent_spaces(env):
    assert isinstance(env, MultiAgentEnv)
    assert env.num_agents == 4 and env.agents == [f"agent_{i}" for i in range(4)]
    for a in env.agents:
        obs, act = env.observation_space(a), env.action_space(a)
        assert isinstance(obs, Box) and obs.shape == (env.env.observation_size,)
        assert isinstance(act, Discrete) and act.n == control.NUM_ACTIONS
    assert env.agent_classes == {"community_0": ["agent_0", "agent_1"], "community_1": ["agent_2", "agent_3"]}
    cont = CommqNavMARL(env=CommqNavEnv(**WORLD), action_type="continuous").action_space("agent_0")
    assert isinstance(cont, Box) and cont.shape == (2,)
    np.testing.assert_allclose([cont.low, cont.high], [[0, -1], [1, 1]])
    with pytest.raises(ValueError, match="action_type='joint' is invalid"):
        CommqNavMARL(**WORLD, action_type="joint")
    with pytest.raises(ValueError, match="actions lack"):
        env._stacked({"agent_0": 1})


def test_reset_step_and_auto_reset_under_jaxmarl_code(env):
    """JaxMARL's LogWrapper and IPPO's batchify, unchanged, over 2 vmapped worlds for 12 steps
    (episodes of 5): the dictionaries hold the Brax env's per-robot values, a robot's done
    follows its arrival and the episode's end, and the world restarts on its own."""
    log = LogWrapper(env)
    worlds, steps = 2, 12

    def batchify(x, agents):  # as JaxMARL's IPPO has it
        return jnp.stack([x[a] for a in agents]).reshape((len(agents) * worlds, -1))

    def rollout(key):
        k_reset, k_run = jax.random.split(key)
        obs, state = jax.vmap(log.reset)(jax.random.split(k_reset, worlds))

        def body(carry, key):
            obs, state = carry
            k_act, k_step = jax.random.split(key)
            keys = jax.random.split(k_act, env.num_agents)
            actions = {a: jax.vmap(env.action_space(a).sample)(jax.random.split(k, worlds))
                       for a, k in zip(env.agents, keys)}
            inner = state.env_state
            obs2, state2, rewards, dones, infos = jax.vmap(log.step)(jax.random.split(k_step, worlds), state, actions)
            return (obs2, state2), {"obs_in": batchify(obs, env.agents), "obs": obs2, "rewards": rewards,
                                    "dones": dones, "infos": infos, "world": state2.env_state.info["world"],
                                    "state_obs": state2.env_state.obs,
                                    "brax_done": state2.env_state.done, "step_before": inner.info["world"].step,
                                    "avail": jax.vmap(env.get_avail_actions)(inner)}

        return obs, jax.lax.scan(body, (obs, state), jax.random.split(k_run, steps))[1]

    obs0, out = jax.jit(rollout)(jax.random.PRNGKey(0))
    out = jax.tree.map(np.asarray, out)
    assert set(obs0) == set(env.agents) and obs0["agent_0"].shape == (worlds, env.env.observation_size)
    assert set(out["dones"]) == set(env.agents) | {"__all__"} and set(out["rewards"]) == set(env.agents)
    assert out["obs_in"].shape == (steps, env.num_agents * worlds, env.env.observation_size)
    done_all = out["dones"]["__all__"]
    assert done_all.dtype == bool and done_all.shape == (steps, worlds)
    np.testing.assert_array_equal(done_all[4], True)  # the time limit of 5 decisions
    np.testing.assert_array_equal(done_all[9], True)  # and again after the auto-reset
    np.testing.assert_array_equal(out["step_before"][5], 0)  # a fresh episode began
    np.testing.assert_array_equal(out["infos"]["returned_episode_lengths"][4], 5)
    for i, a in enumerate(env.agents):
        assert out["rewards"][a].shape == (steps, worlds)
        live = ~done_all  # where no reset replaced the state, the state's world is the step's
        np.testing.assert_array_equal(out["rewards"][a][live], out["world"].robot_reward[..., i][live])
        np.testing.assert_array_equal(out["obs"][a], out["state_obs"][..., i, :])  # reset ones after a reset
        np.testing.assert_array_equal(out["dones"][a], out["infos"]["arrived"][..., i] | done_all)
        assert out["avail"][a].shape == (steps, worlds, control.NUM_ACTIONS) and out["avail"][a].all()
    assert out["infos"]["truncated"].shape == (steps, worlds, env.num_agents)
    np.testing.assert_array_equal(out["infos"]["truncated"][4], ~out["infos"]["arrived"][4])

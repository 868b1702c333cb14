"""Learners behind one interface (`training.Agent`): pure init / act / update functions."""

from __future__ import annotations

from commq_mjx.agents import tabular
from commq_mjx.training import Agent

TABULAR_AGENTS = ("community", "baseline")


def make_tabular_agent(cfg: tabular.TabularConfig, env) -> Agent:
    """Tabular Q-learning on the env's discretized state (community-aware or baseline per env)."""
    name = "community" if env.community.aware else "baseline"
    return Agent(
        name=name,
        init=lambda key: tabular.init(cfg, env.num_states, env.num_actions, env.num_robots),
        act=lambda ts, es, key, greedy: tabular.act(cfg, ts, es.info["state_index"], key, greedy),
        update=lambda ts, tr: tabular.update(cfg, ts, tr.s, tr.a, tr.r, tr.next_s, tr.terminal, tr.mask),
        epsilon=lambda ts: tabular.epsilon(cfg, ts.step),
    )


def make_dqn_agent(cfg, env) -> Agent:
    """Deep Q-learning on the env's continuous observation (community-aware or baseline per env)."""
    from commq_mjx.agents import dqn

    name = "dqn" if env.community.aware else "dqn-baseline"
    a = env.num_actions
    return Agent(
        name=name,
        init=lambda key: dqn.init(cfg, env.observation_size, a, key),
        act=lambda ts, es, key, greedy: dqn.act(cfg, ts, es.obs, key, a, greedy),
        update=lambda ts, tr: dqn.update(cfg, ts, tr.obs, tr.a, tr.r, tr.next_obs, tr.terminal, tr.mask, a),
        epsilon=lambda ts: dqn.epsilon(cfg, ts.step),
    )

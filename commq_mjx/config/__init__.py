"""The run configuration, by job: `schema` (the frozen dataclasses, their Literals and own-field
checks; the learner config made of the learners' own parts), `validation` (a whole run: parts, layout, devices,
memory) and `loading` (dicts, files, presets, env keywords, a run's identity). Import from here."""

from commq_mjx.agents.dqn import DQNConfig
from commq_mjx.agents.ippo import IPPOConfig
from commq_mjx.agents.pqn import PQNConfig
from commq_mjx.agents.tabular import STEP_SIZES, TABLE_MODES, TabularConfig
from commq_mjx.checks import deferred_checks
from commq_mjx.config.loading import (ENV_PARTS, RECORDING, RESUMABLE, differing, dump_yaml, env_field_names,
                                      flatten, from_dict, identity, load_file, read_file, resolve, split_overrides,
                                      to_dict)
from commq_mjx.config.schema import (AUTO_GRID_FROM, CONTACT_MODES, FORMATION_SHAPES, FULL_CONTROL, INT32_MAX, LABEL_SOURCES,
                                     LEARNER_PARTS, LEARNERS, MAX_ROBOTS, MJX_LAYOUTS, NEIGHBOR_MODES, PARTS, SCENARIOS,
                                     STATES, CommunityConfig, ControlConfig, DiscretizerConfig, LearnerConfig,
                                     LearnerSettings, LoopConfig, Obstacle, RunConfig, ScenarioConfig, apply_overrides)
from commq_mjx.config.validation import (DQN_BYTES_PER_WIDTH, EPISODE_BYTES_PER_STEP, MEMORY_MARGIN,
                                         TRAJECTORY_BYTES_PER_ROBOT_STEP, WORLD_BYTES_PER_PAIR,
                                         WORLD_BYTES_PER_ROBOT, check_control_against, check_eval_memory,
                                         check_memory, episode_bytes, validate, world_bytes)

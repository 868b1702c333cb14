"""The run configuration, by job: `parts` (the world's frozen parts: scenario, community, control,
discretizer, their Literals and own-field checks), `schema` (the learner config made of the learners'
own parts, the loop, `RunConfig`, dotted overrides), `validation` (a whole run: parts, layout, devices,
memory) and `loading` (dicts, files, presets, env keywords, a run's identity). Import from here."""

from commq_mjx.agents.dqn import DQNConfig
from commq_mjx.agents.ippo import IPPOConfig
from commq_mjx.agents.pqn import PQNConfig
from commq_mjx.agents.tabular import STEP_SIZES, TABLE_MODES, TabularConfig
from commq_mjx.checks import deferred_checks
from commq_mjx.config.loading import (
    ENV_PARTS,
    PRESETS_DIR,
    RECORDING,
    RESUMABLE,
    differing,
    dump_yaml,
    env_field_names,
    flatten,
    from_dict,
    identity,
    load_file,
    preset_path,
    presets,
    read_file,
    resolve,
    split_overrides,
    to_dict,
)
from commq_mjx.config.parts import (
    AUTO_GRID_FROM,
    CONTACT_MODES,
    FORMATION_SHAPES,
    INT32_MAX,
    LABEL_SOURCES,
    MAX_ROBOTS,
    MJX_LAYOUTS,
    NEIGHBOR_MODES,
    SCENARIOS,
    CommunityConfig,
    ControlConfig,
    DiscretizerConfig,
    ScenarioConfig,
)
from commq_mjx.config.schema import (
    FULL_CONTROL,
    LEARNER_PARTS,
    LEARNERS,
    PARTS,
    STATES,
    LearnerConfig,
    LearnerSettings,
    LoopConfig,
    RunConfig,
    apply_overrides,
)
from commq_mjx.config.validation import (
    DQN_BYTES_PER_WIDTH,
    EPISODE_BYTES_PER_STEP,
    MEMORY_MARGIN,
    TRAJECTORY_BYTES_PER_ROBOT_STEP,
    WORLD_BYTES_PER_PAIR,
    WORLD_BYTES_PER_ROBOT,
    check_control_against,
    check_eval_memory,
    check_memory,
    episode_bytes,
    validate,
    world_bytes,
)
from commq_mjx.geometry import Obstacle

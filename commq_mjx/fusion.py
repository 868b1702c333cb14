"""Which arms run as one program (`driver.train_arms`), and the config its env is built from."""

from __future__ import annotations

from commq_mjx.config import RunConfig, differing, identity
from commq_mjx.runs import RunError

# What the arms of one fused program may differ in (`stages.world_spec.Variant`): everything else of their
# configs is the same, so they share one env, one learner and one compiled chunk. The env holds the
# control code any arm uses (`program_run`); each lane selects by its own variant.
FUSED_FIELDS = ("learner.state", "control.formation_blend", "control.exchange")


def fusable(a: RunConfig, b: RunConfig) -> bool:
    """Whether two arms can run as one program (their configs differ in `FUSED_FIELDS` alone, and
    the program's env finds each arm's pairs as the arm's own does)."""
    return not differing(identity(a), b, ignore=FUSED_FIELDS) and not _other_pairs([a, b])


def program_run(runs: list[RunConfig]) -> RunConfig:
    """The config the env of the arms' one program is built from: the first arm's, with the
    control code any arm uses (`world_spec.fused_control`); each arm's run directory keeps its own."""
    from commq_mjx.stages.world_spec import fused_control

    control = fused_control([r.control for r in runs])
    return runs[0] if control == runs[0].control else runs[0].replace(control=control)


def _other_pairs(runs: list[RunConfig]) -> list[str]:
    """The arms whose own env would look for pairs on other grids than the program's (the
    formation term's repulsion widens the near grid): a lane must find its pairs as alone."""
    from commq_mjx.stages.world_spec import fused_control, neighbourhood

    union = fused_control([r.control for r in runs])
    return [r.learner.agent for r in runs if neighbourhood(r.scenario, r.control) != neighbourhood(r.scenario, union)]


def check_fusable(runs: list[RunConfig]) -> None:
    """Arms fuse when their configs differ in `FUSED_FIELDS` alone and every arm finds its pairs
    in the program as alone."""
    for r in runs[1:]:
        diff = differing(identity(runs[0]), r, ignore=FUSED_FIELDS)
        if diff:
            detail = ", ".join(f"{k}: {a!r} vs {b!r}" for k, a, b in diff)
            raise RunError(f"arms {runs[0].learner.agent!r} and {r.learner.agent!r} cannot run as one program: they "
                           f"differ in {detail}; allowed differences: {', '.join(FUSED_FIELDS)}")
    other = _other_pairs(runs)
    if other:
        raise RunError(f"arms {', '.join(map(repr, other))} cannot run in one program with the others: the formation "
                       f"term of another arm widens the grid the program looks for pairs on; train them apart")

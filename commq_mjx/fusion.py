"""Which arms run as one program (`driver.train_arms`), and the config its env is built from."""

from __future__ import annotations

from typing import TYPE_CHECKING

from commq_mjx.config import RunConfig, differing, identity
from commq_mjx.runs import RunError

if TYPE_CHECKING:
    from commq_mjx.neighbors import Neighbourhood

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


def _other_pairs(runs: list[RunConfig]) -> list[tuple[RunConfig, Neighbourhood, Neighbourhood]]:
    """(arm, its neighbourhood alone, the program's) of every arm whose own env would look for
    pairs on other grids than the program's (the formation term's repulsion widens the near
    grid): a lane must find its pairs as alone."""
    from commq_mjx.stages.world_spec import fused_control, neighbourhood

    union = fused_control([r.control for r in runs])
    found = [(r, neighbourhood(r.scenario, r.control), neighbourhood(r.scenario, union)) for r in runs]
    return [(r, own, program) for r, own, program in found if own != program]


def _grids(own: Neighbourhood, program: Neighbourhood) -> str:
    """The grids of an arm's own neighbourhood and the program's that differ, for an error."""
    pairs = (("near", own.near_grid, program.near_grid), ("far", own.far_grid, program.far_grid))
    return "; ".join(f"{k} cells {p.size:.3g} m wide in the program, {o.size:.3g} m alone"
                     for k, o, p in pairs if o != p and o and p)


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
        first, own, program = other[0]
        c = first.control
        names = ", ".join(repr(x.learner.agent) for x, _, _ in other)
        blend = max(x.control.formation_blend for x in runs)
        raise RunError(f"arms {names} cannot run in one program with the others: the formation term of another arm "
                       f"(control.formation_blend {blend:g} in the program, {c.formation_blend:g} alone; "
                       f"control.formation_repulsion {c.formation_repulsion:g}, control.repulsion_range "
                       f"{c.repulsion_range:g}) widens the grid the program looks for pairs on "
                       f"({_grids(own, program)}); train them apart")

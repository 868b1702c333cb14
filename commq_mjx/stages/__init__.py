"""The stages of one world's step, each a module of pure functions over the static `WorldSpec` and
the typed state (`state`), composed in this order by `commq_mjx.env.CommqNavEnv`:

    start     placement, goals, the blank world (reset)
    drive     action -> (v, omega) -> formation blend -> parking -> wall guard -> steering, filter
    physics   MJX substeps in lax.scan; kinematics read back
    sensing   graph and communities -> exchange -> percepts, observation, tabular state
    events    contacts and conflicts, their onsets, what each robot went through
    (reward)  Formula 2, `commq_mjx.reward`
    episode   arrivals, time limit, path length; the metrics a world reports

Every pairwise quantity goes through the neighbour structure (`commq_mjx.neighbors`).
"""

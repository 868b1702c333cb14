"""`mujoco.mjx` (and brax, which imports it), imported without the two "Failed to import warp"
lines MJX prints to stdout on every machine without NVIDIA Warp (this project uses MJX's JAX
implementation only), and with XLA's own Cholesky factorisation and triangular solve on the CPU
(`cpu_linear_algebra_without_lapack`). Import this module before brax."""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
    import brax.envs  # noqa: F401
    from mujoco import mjx  # noqa: F401


def cpu_linear_algebra_without_lapack() -> None:
    """MJX factorises and solves every robot's 3x3 mass matrix each step (cho_factor / cho_solve,
    in two independent chains: its smooth dynamics and its implicit integrator). jaxlib 0.10.0
    to 0.11.0 lower them on the CPU to LAPACK kernels that split a batch of 200 000 flop or more
    (22 223 matrices, one per robot of every world and seed: 741 worlds of 30 robots) over XLA's
    intra-op thread pool and block a pool thread until the pieces are done. Two such kernels at
    once hold both threads of a 2-core machine's pool, nothing runs the pieces, and training
    sleeps at 0 % CPU forever. XLA's own Cholesky and triangular solve (JAX's lowering on every
    other backend) never wait on the pool; a chunk compiles and runs as fast with them but rounds
    differently, each form deterministic (the speed and how far the values move: docs/BENCHMARKS.md,
    "the CPU's Cholesky without LAPACK"). Checkpoints trained before it evaluate on slightly other
    trajectories. No XLA or JAX flag turns the splitting off (nor sizes the pool); jax-ml/jax
    commit 859992407d (after jax 0.11.0) turns it off in open-source builds, and with such a
    jaxlib this override is merely harmless.

    The generic rules are read from `jax.interpreters.mlir._lowerings`, which is private: if it
    is gone from a jax up to 0.11.0 (whose jaxlib splits), this fails at import rather than let
    training hang; a later jax, taken to hold that commit, goes without the override."""
    import jax
    from jax.interpreters import mlir
    from jax.lax import linalg

    prims = (linalg.cholesky_p, linalg.triangular_solve_p)
    generic = getattr(mlir, "_lowerings", None)
    rules = [generic.get(p) if isinstance(generic, dict) else None for p in prims]
    if any(getattr(r, "rule", None) is None or not hasattr(r, "inline") for r in rules):
        if tuple(int(x) for x in jax.__version__.split(".")[:3] if x.isdigit()) > (0, 11, 0):
            return  # its jaxlib no longer splits the batch: nothing to override
        raise RuntimeError(
            f"commq_mjx: jax {jax.__version__} no longer has the generic lowering of cholesky and "
            "triangular_solve in jax.interpreters.mlir._lowerings; without it MJX uses jaxlib's batched "
            "LAPACK kernels on the CPU, which can deadlock XLA's thread pool (from 741 worlds on 2 cores). "
            "Install a jax of pyproject.toml's range, or update commq_mjx/_mjx.py for this one.")
    for p, r in zip(prims, rules):
        mlir.register_lowering(p, r.rule, platform="cpu", inline=r.inline)  # the CPU only; GPU rules stay


cpu_linear_algebra_without_lapack()

"""`mujoco.mjx` (and brax, which imports it), imported without the two "Failed to import warp"
lines MJX prints to stdout on every machine without NVIDIA Warp (this project uses MJX's JAX
implementation only). Import this module before brax."""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
    import brax.envs  # noqa: F401
    from mujoco import mjx  # noqa: F401

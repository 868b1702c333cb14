"""How to start the project's commands, in the form the running one was started: `python -m
train.train` in a checkout, `commq-train` (or `python -m commq_mjx.train.train`) where installed.
Messages that suggest a command use it, so that what they say runs where the user is."""

from __future__ import annotations

import os
import sys

# module in a checkout -> console script of the installed package (pyproject's [project.scripts])
SCRIPTS = {"train.train": "commq-train", "eval.evaluate": "commq-eval", "eval.compare": "commq-compare",
           "bench": "commq-bench"}
INSTALLED = "commq_mjx."  # where the wheel puts train/, eval/ and bench/


def command_name() -> str | None:
    """How the running command was started: `python -m eval.evaluate` (not the file's path, which
    is what tyro would show), `python -m commq_mjx.eval.evaluate`, or the script `commq-eval`;
    None when it is none of the project's."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    name = spec.name.removesuffix(".__main__") if spec is not None else ""
    if name.removeprefix(INSTALLED).split(".")[0] in ("train", "eval", "bench"):
        return f"python -m {name}"
    script = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return script if script in SCRIPTS.values() else None


def suggest(module: str) -> str:
    """The command line that starts `module` ('train.train', 'eval.evaluate', ...) the way this
    one was started; the checkout's `python -m` form when that is unknown."""
    running = command_name() or ""
    if running in SCRIPTS.values() and module in SCRIPTS:
        return SCRIPTS[module]
    if running.startswith("python -m " + INSTALLED) or running in SCRIPTS.values():  # installed: no checkout names
        return f"python -m {INSTALLED}{module}"
    return f"python -m {module}"

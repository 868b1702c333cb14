"""The project's version, declared once (pyproject.toml reads it from here), and the line every
command prints for `--version` and every checkpoint records: `commq_mjx X.Y.Z`, with the git
commit when the package is a checkout's."""

from __future__ import annotations

import os
import subprocess

__version__ = "0.2.0"

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the checkout, when the package is one's


def git_commit() -> str | None:
    """The short commit of the checkout the package is imported from; None when it is installed
    (no .git beside it) or git cannot say."""
    if not os.path.exists(os.path.join(ROOT, ".git")):  # a folder, or a file in a git worktree
        return None
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT,
                             timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    sha = out.stdout.strip()
    return sha if out.returncode == 0 and sha else None


def code_version() -> str:
    """`commq_mjx X.Y.Z`, and ` (commit)` in a checkout."""
    sha = git_commit()
    return f"commq_mjx {__version__}" + (f" ({sha})" if sha else "")

"""What a project ships beside its code: the license, the changelog, the version (declared once,
printed by every command's --version), the typing marker in the package, and the extras."""

import importlib
import os
import re
import shlex
import subprocess
import sys
import tomllib

import pytest

import commq_mjx
from bench import bench
from commq_mjx import version
from tests.conftest import ROOT
from train import train

COMMANDS = ("train.train", "eval.evaluate", "eval.compare", "eval.controller", "eval.tabular_diagnosis", "bench.bench")


def _pyproject() -> dict:
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        return tomllib.load(f)


@pytest.mark.parametrize("module", COMMANDS)
def test_every_command_prints_its_version_and_exits_0(module, capsys):
    main = importlib.import_module(module).main
    for argv in [["--version"]] + ([["--num-robots", "40", "--version"]] if module == "train.train" else []):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
        out = capsys.readouterr().out
        assert re.fullmatch(rf"commq_mjx {re.escape(commq_mjx.__version__)}( \([0-9a-f]{{4,}}\))?\n", out), out


def test_version_flag_is_in_the_help_and_works_after_a_subcommand(capsys):
    with pytest.raises(SystemExit):
        train.main(["--help"])
    assert "--version prints the version" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        bench.main(["env", "--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("commq_mjx ")


def test_version_is_declared_once_and_the_package_is_licensed_and_typed():
    meta = _pyproject()
    assert "version" not in meta["project"] and "version" in meta["project"]["dynamic"]
    assert meta["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "commq_mjx.version.__version__"}
    assert commq_mjx.__version__ == version.__version__ and re.fullmatch(r"\d+\.\d+\.\d+", version.__version__)
    assert meta["project"]["license"] == "Apache-2.0" and meta["project"]["license-files"] == ["LICENSE"]
    with open(os.path.join(ROOT, "LICENSE")) as f:
        assert "Apache License" in f.readline() + f.readline() and "Version 2.0" in f.read(200)
    assert "py.typed" in meta["tool"]["setuptools"]["package-data"]["commq_mjx"]
    assert os.path.isfile(os.path.join(ROOT, "commq_mjx", "py.typed"))
    with open(os.path.join(ROOT, "CHANGELOG.md")) as f:
        changelog = f.read()
    assert f"## {version.__version__} " in changelog  # the version in use has its entry


def test_extras_hold_tensorboard_the_notebook_and_jaxmarl():
    extras = _pyproject()["project"]["optional-dependencies"]
    names = {k: {re.split(r"[<>=!~ ;\[]", d)[0] for d in v} for k, v in extras.items()}
    assert "tensorboard" in names["tensorboard"]
    assert {"nbclient", "ipykernel"} <= names["notebook"] and names["marl"] == {"jaxmarl"}
    assert {"pytest", "nbclient", "ipykernel", "jaxmarl"} <= names["test"]  # CI runs the notebook and the JaxMARL view


def test_the_wheel_ships_every_package_folder_under_commq_mjx_alone():
    """`packages` is a list (the command folders install inside commq_mjx): a folder added to the
    package and not to it would be missing from the wheel; the console scripts start what is shipped."""
    tool = _pyproject()["tool"]["setuptools"]
    mapped = {"commq_mjx": "commq_mjx", **tool["package-dir"]}
    assert set(tool["package-dir"]) == {"commq_mjx.train", "commq_mjx.eval", "commq_mjx.bench"}
    on_disk = set()
    for name, folder in mapped.items():
        for root, dirs, files in os.walk(os.path.join(ROOT, folder)):
            dirs[:] = [d for d in dirs if not d.startswith((".", "__"))]
            if any(f.endswith((".py", ".yaml")) for f in files):
                rel = os.path.relpath(root, os.path.join(ROOT, folder))
                on_disk.add(name if rel == "." else name + "." + rel.replace(os.sep, "."))
    assert set(tool["packages"]) == on_disk and all(p.split(".")[0] == "commq_mjx" for p in tool["packages"])
    for script, target in _pyproject()["project"]["scripts"].items():
        module, _, func = target.partition(":")
        local = module.removeprefix("commq_mjx.")
        assert module.startswith("commq_mjx.") and callable(getattr(importlib.import_module(local), func)), script


def test_the_brax_name_is_declared_once_and_registers_the_env():
    import ast

    from brax import envs

    from commq_mjx.env import CommqNavEnv

    declared = []
    for root, _, files in os.walk(os.path.join(ROOT, "commq_mjx")):
        for f in files:
            if f.endswith(".py"):
                with open(os.path.join(root, f)) as src:
                    tree = ast.parse(src.read())
                declared += [f for node in tree.body if isinstance(node, ast.Assign)
                             for t in node.targets if getattr(t, "id", None) == "ENV_NAME"]
    assert declared == ["__init__.py"]
    assert isinstance(envs.get_environment(commq_mjx.ENV_NAME, num_robots=4, num_communities=2), CommqNavEnv)


def _closed_stdout(argv: list[str]) -> subprocess.CompletedProcess:
    """The command run with the reader of its stdout gone before it writes (as `| head` after its
    first line, without the race)."""
    r, w = os.pipe()
    os.close(r)
    try:
        return subprocess.run([sys.executable, "-m", *argv], stdout=w, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                              env={**os.environ, "JAX_PLATFORMS": "cpu"}, timeout=300)
    finally:
        os.close(w)


@pytest.mark.parametrize("module", COMMANDS)
def test_every_command_exits_quietly_on_a_closed_stdout(module):
    """--help into a pipe whose reader has gone: status 0 and nothing on stderr (it was "error:
    [Errno 32] Broken pipe" and status 2)."""
    done = _closed_stdout([module, "--help"])
    assert (done.returncode, done.stderr) == (0, "")
    if module == "train.train":
        done = _closed_stdout([module, "--version"])
        assert (done.returncode, done.stderr) == (0, "")
        done = _closed_stdout([module, "--print-config"])  # not an answer to --help: its output was cut
        assert (done.returncode, done.stderr) == (1, "")
        piped = subprocess.run(f"set -o pipefail; {shlex.quote(sys.executable)} -m {module} --help | head -1",
                               shell=True, executable="bash", capture_output=True, text=True, cwd=ROOT,
                               env={**os.environ, "JAX_PLATFORMS": "cpu"}, timeout=300)
        assert piped.returncode == 0 and piped.stderr == "" and piped.stdout.startswith("usage: "), piped

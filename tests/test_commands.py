"""What the commands' --help says and how a run talks while its progress bar is up (issue 31, item 9)."""

import json
import re
import sys
import types

import pytest

from commq_mjx import launch
from commq_mjx.run_evaluation import EvalArgs, evaluate
from eval import evaluate as ev
from train import train as train_cli

TINY_FLAGS = ["--formation-blend", "0", "--safety-filter", "False", "--scenario", "formation",
              "--num-robots", "4", "--num-communities", "2", "--arena-size", "20", "--region-half-size", "2",
              "--episode-steps", "100", "--num-worlds", "4", "--chunk", "50", "--checkpoint-every", "50",
              "--eval-every", "0", "--no-tensorboard"]


def _help(main, argv, capsys) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(argv + ["--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _option(text: str, flag: str) -> str:
    """The help entry of `flag`: its option lines and the description lines under them, joined."""
    lines = [ln.strip("│").rstrip(" │") for ln in text.splitlines()]
    entry = [len(ln) - len(ln.lstrip()) <= 2 and ln.lstrip().startswith("-") for ln in lines]
    start = next(i for i, ln in enumerate(lines) if entry[i] and re.match(re.escape(flag) + r"(,| [{A-Z]|$)",
                                                                            ln.lstrip()))
    end = next((j for j in range(start + 1, len(lines)) if entry[j] and not lines[j - 1].endswith(",")), len(lines))
    return " ".join(" ".join(lines[start:end]).split())


@pytest.fixture(scope="module")
def four_robot_run(four_world_run):
    """The session's 4-world, 50-step tiny run (conftest.four_world_run), only read here."""
    return four_world_run


@pytest.mark.xdist_group("four_robot_run")  # one worker trains the module's run
def test_evaluate_help_shows_the_runs_values_not_the_training_defaults(four_robot_run, capsys):
    bare = _help(ev.main, [], capsys)
    assert "RUN_DIR" in bare.splitlines()[0] and "STR" not in bare.splitlines()[0]
    assert "(default: 30)" not in bare  # scenario.num_robots' training default is not the evaluation's
    assert _option(bare, "--num-robots").endswith("(default: the run's value)")
    assert _option(bare, "--lam").endswith("(default: the run's value)")
    assert _option(bare, "--episodes").endswith("(default: 8)")  # the evaluation's own options keep theirs
    assert _option(bare, "--device").startswith("--device {auto,cpu,gpu}") and "(default: auto)" in _option(
        bare, "--device")
    of_run = _help(ev.main, [four_robot_run], capsys)
    assert _option(of_run, "--num-robots").endswith("(default: the run's, 4)")
    assert _option(of_run, "--scenario").endswith("(default: the run's, formation)")
    assert _option(of_run, "--safety-filter").endswith("(default: the run's, False)")


def test_train_help_offers_the_agents_and_not_none(capsys):
    text = _help(train_cli.main, [], capsys)
    agent = _option(text, "--agent")
    choices = agent.split("}")[0]
    assert "None" not in choices and "controller" in choices and "ippo-baseline" in choices
    assert "'controller' (scripted: a fixed policy" in agent and "'ippo' (ippo, community state and reward)" in agent


def test_a_fixed_policy_trains_one_chunk_and_lines_stay_off_the_progress_bar(tmp_path, capsys):
    out = tmp_path / "ctl"
    capsys.readouterr()
    assert train_cli.main(["--agent", "controller", "--steps", "200", "--out", str(out)] + TINY_FLAGS) == 0
    err = capsys.readouterr().err
    assert "scripted learns nothing: training it for one chunk (50 steps)" in err
    assert "a fixed policy (nothing learned)" in err and "eps=" not in err.split("\r")[-1]  # it does not explore
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["train/env_steps"] for r in rows] == [50]
    # the bar redraws itself with '\r'; a line said while it is up must start a line of its own
    for line in ("training from step 0", "first training chunk done"):
        said = [seg.split("\r")[-1] for seg in err.split("\n") if line in seg]
        assert len(said) == 1 and said[0].startswith(line), err[-800:]


@pytest.mark.xdist_group("four_robot_run")
def test_several_layout_seeds_give_their_mean_and_an_interval(four_robot_run, tmp_path):
    one = [evaluate(EvalArgs(four_robot_run, episodes=2, seed=s, figures=False, out=str(tmp_path / f"s{s}")))
           for s in (5, 6)]
    both = evaluate(EvalArgs(four_robot_run, episodes=2, seed=5, eval_seeds=2, figures=False,
                             out=str(tmp_path / "both")))
    assert both["eval_seeds"] == [5, 6] and len(both["per_eval_seed"]) == 2
    for name in ("robot_arrival_rate", "path_efficiency", "individual_return"):
        assert [e[name] for e in both["per_eval_seed"]] == pytest.approx([r[name] for r in one])
        assert both[name] == pytest.approx((one[0][name] + one[1][name]) / 2)
        low, high = both["interval_95"][name]
        assert low <= both[name] <= high
    assert one[0]["individual_return"] != one[1]["individual_return"]  # the seeds are other layouts
    assert "interval_95" not in one[0]


@pytest.mark.parametrize("main_module, argv0, running, resume, evaluate", [
    ("train.train", "/src/train/train.py", "python -m train.train", "python -m train.train", "python -m eval.evaluate"),
    ("commq_mjx.train.train", "/site/commq_mjx/train/train.py", "python -m commq_mjx.train.train",
     "python -m commq_mjx.train.train", "python -m commq_mjx.eval.evaluate"),
    (None, "/venv/bin/commq-train", "commq-train", "commq-train", "commq-eval"),
    ("bench.__main__", "/src/bench/__main__.py", "python -m bench", "python -m train.train", "python -m eval.evaluate"),
    ("pytest.__main__", "/venv/bin/pytest", None, "python -m train.train", "python -m eval.evaluate"),
])
def test_messages_suggest_commands_in_the_form_the_running_one_was_started(monkeypatch, main_module, argv0, running,
                                                                           resume, evaluate):
    spec = None if main_module is None else types.SimpleNamespace(name=main_module)
    monkeypatch.setitem(sys.modules, "__main__", types.SimpleNamespace(__spec__=spec))
    monkeypatch.setattr(sys, "argv", [argv0])
    assert launch.command_name() == running
    assert launch.suggest("train.train") == resume and launch.suggest("eval.evaluate") == evaluate
    if running == "commq-train":  # installed, a module without a script of its own
        assert launch.suggest("eval.tabular_diagnosis") == "python -m commq_mjx.eval.tabular_diagnosis"


@pytest.mark.parametrize("command", ["train", "compare"])
def test_help_opens_with_examples_and_the_everyday_options(command, capsys):
    """Issue 37 item 12: --help was 533 (train) and 555 (compare) lines with no examples, and
    --steps, --seed, --num-worlds and --num-seeds came after ~440 lines of reward weights."""
    from eval import compare

    text = _help(train_cli.main if command == "train" else compare.main, [], capsys)
    head = text[:text.index("--version prints")]  # the description, before the groups of options
    assert head.count(f"python -m {'train.train' if command == 'train' else 'eval.compare'}") >= 3, head
    for flag in ("--steps N", "--seed N", "--num-worlds N", "--num-seeds N", "--out DIR", "--config FILE",
                 "--agent NAME" if command == "train" else "--arms NAME"):
        assert f"    {flag} " in head, flag
    if command == "train":
        assert "default learner is PQN (`--agent pqn`)" in " ".join(head.split())
        assert "--agent NAME    the learner (default pqn;" in head


def test_tabular_diagnosis_names_its_positional(capsys):
    from eval import tabular_diagnosis

    text = _help(tabular_diagnosis.main, [], capsys)
    usage = text.splitlines()[0]
    assert "[-h] RUN_DIR [--episodes" in usage, usage  # was "[-h] STR [--episodes"

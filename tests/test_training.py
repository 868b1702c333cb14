"""Training loop, checkpoints, resume, seeds in one program, sharding, and the CLI's handling of
bad input."""

import json
import os
import re
import shlex
import shutil
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest
import yaml

from commq_mjx import driver, training
from commq_mjx.agents import tabular
from commq_mjx.checkpoint import CheckpointError, RunCheckpoints
from commq_mjx.config import RESUMABLE, RunConfig, identity, load_file, resolve
from commq_mjx.runs import RunError
from eval import evaluate as ev
from tests.conftest import ROOT, TINY100, restore_final, returns, rows, snapshot, tiny_run, train_tiny, with_xla_flags
from train import train as train_cli

LEARNING_MARGIN = {"baseline": 5.0, "community": 5.0}  # observed: 14 and 15


def test_short_training_improves_over_first_chunk(tmp_path, monkeypatch):
    """The community learner improves the mean episode return, and ends well above the same
    learner with its update switched off (whose greedy policy, from an all-zero table, spins in
    place and so also "improves" on random exploration by avoiding penalties). The independent
    state's learning is test_dqn's (the DQN baseline beats its broken form)."""
    kw = {"loop.num_worlds": 64, "loop.steps": 1600, "loop.chunk": 100, "loop.checkpoint_every": 1600}
    train_tiny(tmp_path / "community", "community", **kw)
    first, last = returns(tmp_path / "community")
    monkeypatch.setattr(tabular, "update", lambda cfg, ts, *a: (ts.replace(step=ts.step + 1), {}))
    train_tiny(tmp_path / "broken", "community", **kw)
    broken = returns(tmp_path / "broken")
    print("\n(first, last) episode return:", (first, last), "broken:", broken)
    assert last - first > 10.0
    assert last > broken[1] + LEARNING_MARGIN["community"]


def test_resume_equals_uninterrupted(tmp_path, tiny100):
    """A 100-step run (the session's, copied) resumed to 200 steps is the 200-step run."""
    full, _ = train_tiny(tmp_path / "full")
    shutil.copytree(tiny100, str(tmp_path / "part"))
    part = tiny_run(**TINY100)
    driver.train(part.replace(**{"loop.steps": 200}), str(tmp_path / "part"), resume=True, progress=False)
    a, ma = restore_final(full, tmp_path / "full")
    b, mb = restore_final(full, tmp_path / "part")
    assert ma["step"] == mb["step"] == 200
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    ra, rb = rows(tmp_path / "full"), rows(tmp_path / "part")
    assert [r["train/env_steps"] for r in rb] == [50, 100, 150, 200]
    assert ra == rb


def test_flat_stop_rule_ends_the_run_where_every_seed_flattened_and_resume_goes_on(tmp_path):
    """loop.stop flat ends the run at the first greedy evaluation, from the end of exploration on,
    at which every seed's last flat_evals evaluations agree (a tolerance of 1.0 accepts any two),
    saves a checkpoint there (not a multiple of checkpoint_every) and says so in summary.json; a
    comparison takes it as finished; resumed with the budget rule it goes on to loop.steps."""
    from commq_mjx.experiment.pipeline import _finished

    out = tmp_path / "flat"
    run, _ = train_tiny(out, **{"loop.num_seeds": 2, "loop.steps": 300, "loop.eval_every": 50,
                                "loop.eval_episodes": 2, "learner.eps_decay_steps": 120, "loop.stop": "flat",
                                "loop.flat_evals": 2, "loop.flat_tol": 1.0})
    stop = driver.read_summary(str(out))["stop"]
    assert stop == {"rule": "flat", "ended_by": "flat", "at_step": 150, "max_steps": 300}
    with RunCheckpoints(str(out), create=False) as ck:
        assert ck.latest_step() == 150
    assert max(r["train/env_steps"] for r in rows(out)) == 150 and _finished(run, str(out))
    assert not _finished(run.replace(**{"loop.stop": "budget"}), str(out))  # a budget run of 300 is not done
    driver.train(run.replace(**{"loop.stop": "budget"}), str(out), resume=True, progress=False)
    assert driver.read_summary(str(out))["stop"] == {"rule": "budget", "ended_by": "budget", "at_step": 300,
                                                     "max_steps": 300}


def test_a_run_shorter_than_eval_every_is_evaluated_at_its_last_step(tmp_path):
    """The greedy curve has the last step too: a run of 100 steps with --eval-every 1000 ended on
    the untrained policy ("greedy success ... at step 0"). With stop flat, an evaluation at the
    last step ends the run by its budget, not by the flat rule."""
    out = tmp_path / "short"
    train_tiny(out, **{"loop.steps": 100, "loop.checkpoint_every": 100, "loop.eval_every": 1000,
                       "loop.eval_episodes": 1, "loop.stop": "flat", "loop.flat_evals": 2, "loop.flat_tol": 1.0,
                       "learner.eps_decay_steps": 50})
    curve = [json.loads(x)["train/env_steps"] for x in (out / "curve.jsonl").read_text().splitlines()]
    assert curve == [0, 100]
    s = driver.read_summary(str(out))
    assert s["seeds"][0]["greedy_at_step"] == 100 and "at step 100" in driver.summary_table(s)
    assert s["stop"]["ended_by"] == "budget" and s["stop"]["at_step"] == 100


def test_flat_rule_needs_agreeing_evaluations_near_the_best():
    from commq_mjx.metrics import flattened

    assert flattened([0.0, 0.9, 0.92, 0.91], 3, 0.05) and not flattened([0.9, 0.92], 3, 0.05)
    assert not flattened([0.0, 0.5, 0.7, 0.9], 3, 0.05)  # still rising
    assert not flattened([1.0, 0.8, 0.8, 0.8], 3, 0.05)  # flat, but below its best: it forgot
    assert not flattened([0.9, None, 0.9, 0.9], 3, 0.05)
    with pytest.raises(ValueError, match="loop.stop='flat' is invalid"):
        tiny_run(**{"loop.stop": "flat", "loop.eval_every": 0})


@pytest.mark.parametrize("agent", ["community", "dqn"])
def test_seed_k_of_a_multi_seed_program_is_the_run_of_seed_k_alone(tmp_path, agent):
    """Three seeds in one compiled program; seed 1 of it equals a one-seed run with seed 1 (to
    float rounding: the two are different XLA programs, fused differently on some CPUs), and
    the seeds differ from each other."""
    kw = {"loop.steps": 50, "loop.checkpoint_every": 50, "loop.num_worlds": 8}
    run3, _ = train_tiny(tmp_path / "three", agent, **{"loop.num_seeds": 3, **kw})
    run1, _ = train_tiny(tmp_path / "one", agent, **{"loop.seed": 1, **kw})
    many, meta = restore_final(run3, tmp_path / "three")
    one, _ = restore_final(run1, tmp_path / "one")
    assert meta["num_seeds"] == 3
    for x, y in zip(jax.tree.leaves((many["agent"], many["env"])), jax.tree.leaves((one["agent"], one["env"]))):
        x, y = np.asarray(x)[1], np.asarray(y)[0]
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
        else:
            np.testing.assert_array_equal(x, y)
    q = np.asarray(jax.tree.leaves(many["agent"])[0])
    assert np.abs(q[0] - q[1]).max() > 1e-3 and np.abs(q[1] - q[2]).max() > 1e-3
    r3 = {(r["seed"], r["train/env_steps"]): r for r in rows(tmp_path / "three")}
    for r in rows(tmp_path / "one"):
        other = r3[(1, r["train/env_steps"])]
        assert other.keys() == r.keys()
        for k, v in r.items():
            if isinstance(v, float):
                assert v == pytest.approx(other[k], rel=1e-5, abs=1e-6), k
            else:
                assert v == other[k], k


def test_save_restore_round_trip_and_contents(tmp_path, tiny100):
    run = tiny_run(**TINY100)  # the session's 100-step run, only read here
    state, meta = restore_final(run, tiny100)
    assert meta["run"]["scenario"]["num_robots"] == 4 and meta["agent"] == "community" and meta["format"] == 2
    assert meta["code_version"].startswith("commq_mjx")
    assert {"agent", "env", "key", "env_steps"} <= set(state)
    assert int(state["env_steps"]) == 100 and int(state["agent"].step[0]) == 100
    assert open(os.path.join(tiny100, "run.yaml")).read().startswith("scenario:")
    # round trip of a live carry is exact
    env, agent = training.build(run)
    carry = training.init_carry(env, agent, run.loop.num_worlds, training.seed_keys(3, 1))
    with RunCheckpoints(str(tmp_path / "rt"), keep=2) as ck:
        host = training.to_host(training.pack(env, carry))
        ck.save(7, host, {"note": "x"})
        back, _ = ck.restore(host)
    for x, y in zip(jax.tree.leaves(host), jax.tree.leaves(back)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert type(back["agent"]) is type(host["agent"])


SHORT = {"loop.steps": 50, "loop.checkpoint_every": 50}


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """One 50-step tiny run, trained once for the tests below: each copies it into its own
    tmp_path (a run directory of its own, as training it there would make) before using it."""
    d = tmp_path_factory.mktemp("short") / "run"
    train_tiny(d, **SHORT)
    return str(d)


def copy_short_run(short_run, to):
    """A copy of the shared 50-step run at `to` (file times kept), and its run config."""
    shutil.copytree(short_run, str(to))
    return tiny_run(**SHORT)


@pytest.mark.xdist_group("short_run")  # one worker trains the shared run once
def test_existing_run_dir_is_never_overwritten_unasked(tmp_path, short_run):
    run = copy_short_run(short_run, tmp_path / "run")
    before = snapshot(tmp_path / "run")
    with pytest.raises(RunError, match="already exists"):
        driver.train(run, str(tmp_path / "run"), progress=False)
    assert snapshot(tmp_path / "run") == before
    with pytest.raises(RunError, match="no run to resume"):
        driver.train(run, str(tmp_path / "nothing"), resume=True, progress=False)
    # --overwrite never replaces a folder that is not a run directory
    other = tmp_path / "results"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(RunError, match="not a run directory"):
        driver.train(run, str(other), overwrite=True, progress=False)
    assert (other / "notes.txt").read_text() == "mine"


@pytest.mark.xdist_group("short_run")  # one worker trains the shared run once
def test_overwrite_swaps_the_new_run_in_only_once_it_has_saved(tmp_path, monkeypatch, short_run):
    """A replacing run that fails before its first checkpoint leaves the old run as it was and
    no staging folder behind; one that saves replaces it."""
    run = copy_short_run(short_run, tmp_path / "run")
    before = snapshot(tmp_path / "run")

    def broken(*a, **k):
        raise RuntimeError("compile failed")

    monkeypatch.setattr(training, "make_chunk", broken)
    with pytest.raises(RuntimeError, match="compile failed"):
        driver.train(run, str(tmp_path / "run"), overwrite=True, progress=False)
    assert snapshot(tmp_path / "run") == before
    assert sorted(os.listdir(tmp_path)) == ["run"]
    monkeypatch.undo()
    # greedy evaluations before and after the swap (at steps 50 and 100) land in the new run
    new = run.replace(**{"loop.steps": 100, "loop.eval_every": 50, "loop.eval_episodes": 1})
    driver.train(new, str(tmp_path / "run"), overwrite=True, progress=False, tensorboard=True)
    assert [r["train/env_steps"] for r in rows(tmp_path / "run")] == [50, 100]
    curve = (tmp_path / "run" / "curve.jsonl").read_text().splitlines()
    assert [json.loads(x)["train/env_steps"] for x in curve] == [0, 50, 100]
    assert os.listdir(tmp_path / "run" / "tb" / "seed0")
    assert sorted(os.listdir(tmp_path)) == ["run"]


@pytest.mark.xdist_group("short_run")  # one worker trains the shared run once
def test_corrupted_or_mismatched_checkpoint_raises_and_writes_nothing(tmp_path, short_run):
    run = copy_short_run(short_run, tmp_path / "run")
    d = str(tmp_path / "run")
    before = snapshot(d)
    with pytest.raises(RunError, match="num_robots"):
        driver.train(run.replace(**{"scenario.num_robots": 6, "loop.steps": 100}), d, resume=True, progress=False)
    assert snapshot(d) == before
    env, agent = training.build(run.replace(**{"scenario.num_robots": 6}))
    other = training.to_host(training.pack(env, training.init_carry(env, agent, 16, training.seed_keys(0, 1))))
    with pytest.raises(CheckpointError):
        RunCheckpoints(d, create=False).restore(other)
    state_dir = os.path.join(d, "latest", "50", "state")
    for root, _, files in os.walk(state_dir):
        for f in files:
            if f not in ("_METADATA", "commit_success.txt", "_sharding", "manifest.ocdbt"):
                with open(os.path.join(root, f), "r+b") as fh:
                    fh.truncate(8)
    before = snapshot(d)
    with pytest.raises(CheckpointError):
        driver.train(run.replace(**{"loop.steps": 100}), d, resume=True, progress=False)
    assert snapshot(d) == before
    with pytest.raises(CheckpointError, match="no checkpoints"):
        RunCheckpoints(str(tmp_path / "missing"), create=False)


def _tiny_flags(out):
    return ["--agent", "community", "--formation-blend", "0", "--safety-filter", "False", "--scenario", "formation",
            "--num-robots", "4", "--num-communities", "2", "--arena-size", "20",
            "--region-half-size", "2", "--episode-steps", "200", "--num-worlds", "16", "--steps", "100",
            "--chunk", "50", "--checkpoint-every", "50", "--eval-every", "0", "--out", str(out), "--no-progress",
            "--no-tensorboard"]


def test_cli_rejects_bad_values_with_one_line(capsys, tmp_path):
    assert train_cli.main(["--num-robots", "1", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: scenario.num_robots=1 is invalid: allowed"), err
    assert train_cli.main(["--steps", "130", "--chunk", "50", "--out", str(tmp_path / "y")]) == 2
    assert "steps=130" in capsys.readouterr().err
    assert train_cli.main(["--agent", "nonsense"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nonsense" in err[0] and "'baseline'" in err[0], err
    assert not os.path.exists(tmp_path / "x") and not os.path.exists(tmp_path / "y")


BAD_OPTIONS = (["--num-worlds", "0"], ["--steps", "130"], ["--num-robots", "1"], ["--lam", "-1"],
               ["--control.safety-filter", "--control.sensing-range", "0.5"], ["--learner.name", "sarsa"],
               ["--control.barrier-rate", "0.9"], ["--discretizer.goal-dist-edges", "3", "1"], ["--resume"],
               ["--num-seeds", "0"], ["--eval-every", "30"])


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """The run of _tiny_flags, trained once by the command for the two tests below: each copies
    it into its own tmp_path (file times kept) before using it."""
    d = tmp_path_factory.mktemp("cli") / "run"
    assert train_cli.main(_tiny_flags(d)) == 0
    return str(d)


@pytest.mark.xdist_group("cli_run")  # one worker trains the shared run once
def test_overwrite_with_any_invalid_option_touches_nothing(tmp_path, capsys, cli_run):
    """Every check runs before the run directory is touched: --overwrite with a bad option
    leaves the existing run exactly as it was."""
    out = tmp_path / "run"
    shutil.copytree(cli_run, str(out))  # the command's run of _tiny_flags(out)
    before = snapshot(out)
    for bad in BAD_OPTIONS:
        capsys.readouterr()
        assert train_cli.main(_tiny_flags(out) + ["--overwrite"] + bad) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:"), (bad, err)
        assert snapshot(out) == before, bad
        assert sorted(os.listdir(tmp_path)) == ["run"], bad


def test_config_file_and_flags_give_the_same_run(tmp_path, capsys):
    """--print-config shows nested flags; the same values read from YAML or TOML give the same
    run identity; flags override the file."""
    argv = ["--community.collision-penalty", "2", "--control.safety-filter", "--print-config"]
    assert train_cli.main(argv) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["community"]["collision_penalty"] == 2.0 and printed["control"]["safety_filter"] is True
    (tmp_path / "run.yaml").write_text("community:\n  collision_penalty: 2\ncontrol:\n  safety_filter: true\n")
    (tmp_path / "run.toml").write_text("[community]\ncollision_penalty = 2\n[control]\nsafety_filter = true\n")
    for f in ("run.yaml", "run.toml"):
        assert identity(load_file(str(tmp_path / f))) == identity(train_cli._parse(argv[:-1]).run)
        assert train_cli.main(["--config", str(tmp_path / f), "--print-config"]) == 0
        assert yaml.safe_load(capsys.readouterr().out) == printed
    assert train_cli.main(["--config", str(tmp_path / "run.yaml"), "--lam", "0.6", "--print-config"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["community"]["lam"] == 0.6
    (tmp_path / "bad.yaml").write_text("community:\n  collision_penalty: 2\n  nonsense: 1\n")
    assert train_cli.main(["--config", str(tmp_path / "bad.yaml"), "--print-config"]) == 2
    assert "nonsense" in capsys.readouterr().err


@pytest.mark.xdist_group("cli_run")  # one worker trains the shared run once
def test_resume_reads_the_options_from_the_run(tmp_path, cli_run):
    out = tmp_path / "run"
    shutil.copytree(cli_run, str(out))  # the command's run of _tiny_flags(out)
    assert train_cli.main(["--out", str(out), "--resume", "--steps", "150", "--no-progress", "--no-tensorboard"]) == 0
    assert [r["train/env_steps"] for r in rows(out)] == [50, 100, 150]
    assert train_cli.main(["--out", str(out), "--resume", "--steps", "200", "--num-robots", "6"]) == 2


def test_resume_without_out_to_more_steps_continues_the_default_run_directory(monkeypatch):
    """`--steps 8000 --resume` found the default run, then trained into another folder: the stored
    run's epsilon schedule, resolved from its first loop.steps, differs from the one a longer
    run resolves, so the folder named from it got a -c<hash> ("no run to resume at ...")."""
    stored = resolve(RunConfig())  # what a default run stores
    asked = []

    def stored_run(run_dir, *a, **k):
        asked.append(run_dir)
        return stored, {"step": 5000, "run": {}}

    monkeypatch.setattr(train_cli, "stored_run", stored_run)
    args = train_cli._parse(["--steps", "8000", "--resume"])
    assert asked == ["checkpoints/pqn-crossing-n30-k3-s0"] and args.out == asked[0], (asked, args.out)
    assert args.run.loop.steps == 8000 and args.run.learner.eps_decay_steps == stored.learner.eps_decay_steps
    assert driver.default_run_dir(args.run) != asked[0]  # why the folder found must be kept


def test_the_readme_run_configuration_block_runs_in_order(tmp_path, monkeypatch, capsys):
    """After the set-up run, `--config my.yaml --lam 0.6`, `--config table1` and `--formation-blend 0
    --safety-filter False` all stopped on "run directory ... already exists": each command of the
    README's block, taken in order after the set-up run, gets a run directory of its own (the
    documented default ones unchanged), and each --resume there continues a run made before it
    with nothing but RESUMABLE fields given."""
    text = open(os.path.join(ROOT, "docs", "GUIDE.md")).read()
    block = re.search(r"## One run configuration.*?```bash\n(.*?)```", text, flags=re.S)[1]
    monkeypatch.chdir(tmp_path)
    made = {"checkpoints/pqn-crossing-n30-k3-s0": "python -m train.train"}  # the set-up run
    assert driver.default_run_dir(train_cli._parse([]).run) in made
    resumable = {"--" + f.split(".")[1].replace("_", "-") for f in RESUMABLE} | {"--out", "--resume"}
    for line in block.strip().splitlines():
        argv = shlex.split(line, comments=True)[3:]
        if ">" in argv:  # --print-config > my.yaml
            capsys.readouterr()
            assert train_cli.main(argv[:argv.index(">")]) == 0
            (tmp_path / argv[argv.index(">") + 1]).write_text(capsys.readouterr().out)
            continue
        out = argv[argv.index("--out") + 1] if "--out" in argv else None
        if "--resume" in argv:
            assert out in made and set(argv[::2]) <= resumable, line
            continue
        run_dir = out or driver.default_run_dir(train_cli._parse(argv).run)
        assert run_dir not in made, (line, "would stop on the run directory of", made.get(run_dir))
        made[run_dir] = line
    assert "checkpoints/community-crossing-n30-k3-s0" in made  # the README's evaluation example
    assert f"`--lam 0.6` gives\n`{driver.default_run_dir(train_cli._parse(['--lam', '0.6']).run)}`" in text
    assert len(made) == 10, made  # the set-up run and the nine in the block


@pytest.mark.xdist_group("short_run")  # one worker trains the shared run once
def test_old_format_checkpoint_fails_in_one_line(tmp_path, capsys, short_run):
    out = tmp_path / "run"
    copy_short_run(short_run, out)
    meta_path = out / "latest" / "50" / "meta" / "metadata"
    meta = json.loads(meta_path.read_text())
    old = {k: v for k, v in meta.items() if k != "run"}
    meta_path.write_text(json.dumps({**old, "format": 1, "train_args": {"agent": "community"}}))
    capsys.readouterr()
    assert ev.main([str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "format 1" in err[0] and "retrain" in err[0], err


_SHARD_SCRIPT = """
import json, sys, numpy as np
sys.path.insert(0, {root!r})
import jax
from tests.conftest import tiny_run, restore_final
from commq_mjx.driver import train
out = {{"devices": jax.device_count()}}
for seeds in (1, 2):
    run = tiny_run(**{{"loop.num_worlds": 8, "loop.num_seeds": seeds, "loop.steps": 100, "loop.checkpoint_every": 100,
                      "loop.eval_every": 0}})
    d = {out!r} + f"-s{{seeds}}"
    rows = train(run, d, progress=False)
    state, _ = restore_final(run, d)
    np.save(d + ".q.npy", np.asarray(state["agent"].q))
    out[seeds] = rows[0]["train/mean_reward"]
print(json.dumps(out))
"""


def _run_sharded(tmp_path, n):
    out = str(tmp_path / f"dev{n}")
    env = with_xla_flags(f"--xla_force_host_platform_device_count={n}")
    p = subprocess.run([sys.executable, "-c", _SHARD_SCRIPT.format(root=ROOT, out=out)], env=env,
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    return res, np.load(out + "-s1.q.npy"), np.load(out + "-s2.q.npy")


def test_two_devices_give_the_same_result_as_one(tmp_path):
    """Worlds split over two devices (one seed), and two seeds split over two devices."""
    r1, q1, q1s = _run_sharded(tmp_path, 1)
    r2, q2, q2s = _run_sharded(tmp_path, 2)
    assert r1["devices"] == 1 and r2["devices"] == 2
    np.testing.assert_allclose(q2, q1, rtol=1e-5, atol=1e-6)
    assert abs(r1["1"] - r2["1"]) < 1e-5
    np.testing.assert_array_equal(q2s, q1s)  # whole seeds per device: nothing is reduced across devices
    np.testing.assert_array_equal(q1s[0], q1[0])


_MP_SCRIPT = """
import sys
sys.path.insert(0, {root!r})
from train.train import main
sys.exit(main({argv!r}))
"""


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_learn_what_one_process_with_four_devices_learns(tmp_path):
    """--distributed, really run: two processes on this machine (coordinator on 127.0.0.1, two
    forced CPU devices each) train the same run as one process with four devices."""
    flags = ["--agent", "community", "--formation-blend", "0", "--safety-filter", "False",
             "--scenario", "formation", "--num-robots", "4", "--num-communities", "2", "--arena-size", "20",
             "--region-half-size", "2", "--episode-steps", "200", "--num-worlds", "8", "--steps", "100",
             "--chunk", "50", "--checkpoint-every", "50", "--eval-every", "50", "--no-progress", "--no-tensorboard"]
    port = _free_port()
    procs = []
    for pid in range(2):
        argv = flags + ["--out", str(tmp_path / "two"), "--distributed", "--coordinator", f"127.0.0.1:{port}",
                        "--num-processes", "2", "--process-id", str(pid)]
        procs.append(subprocess.Popen([sys.executable, "-c", _MP_SCRIPT.format(root=ROOT, argv=argv)], cwd=ROOT,
                                      env=with_xla_flags("--xla_force_host_platform_device_count=2"),
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    try:
        outs = [p.communicate(timeout=600) for p in procs]
    finally:
        for p in procs:
            p.kill()
    script = _MP_SCRIPT.format(root=ROOT, argv=flags + ["--out", str(tmp_path / "one")])
    one = subprocess.run([sys.executable, "-c", script],
                         cwd=ROOT, env=with_xla_flags("--xla_force_host_platform_device_count=4"),
                         capture_output=True, text=True, timeout=600)
    assert one.returncode == 0, one.stderr[-2000:]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    assert sorted(os.listdir(tmp_path)) == ["one", "two"]  # the second process wrote nothing of its own
    run = tiny_run(**{"loop.num_worlds": 8, "loop.steps": 100, "loop.checkpoint_every": 50, "loop.eval_every": 50})
    a, ma = restore_final(run, tmp_path / "two")
    b, mb = restore_final(run, tmp_path / "one")
    assert len(ma["devices"]) == len(mb["devices"]) == 4
    np.testing.assert_allclose(np.asarray(a["agent"].q), np.asarray(b["agent"].q), rtol=1e-5, atol=1e-6)
    r2, r1 = rows(tmp_path / "two"), rows(tmp_path / "one")
    assert [r["train/env_steps"] for r in r2] == [r["train/env_steps"] for r in r1] == [50, 100]
    for x, y in zip(r2, r1):
        assert abs(x["train/mean_reward"] - y["train/mean_reward"]) < 1e-5
    c2, c1 = ([json.loads(x) for x in (tmp_path / d / "curve.jsonl").read_text().splitlines()] for d in ("two", "one"))
    assert [r["train/env_steps"] for r in c2] == [r["train/env_steps"] for r in c1] == [0, 50, 100]
    for x, y in zip(c2, c1):  # the greedy evaluations ran across both processes, to the same result
        for k in ("eval/success_rate", "eval/robot_arrival_rate", "eval/formation_error", "eval/individual_return"):
            assert x[k] == pytest.approx(y[k], rel=1e-4, abs=1e-5), k


def test_lanes_initialise_one_after_another_with_no_batched_lapack_kernel():
    """The agents of S lanes start from `training.agent_init_program`: IPPO's orthogonal initialisation
    is a QR, and a vmapped one is a batched LAPACK kernel on the CPU, which can hang a 2-core
    machine's pool (the function's docstring). Every LAPACK call of the program is on one
    matrix, and each lane's state is the vmapped one's to the bit."""
    _, agent = training.build(tiny_run("ippo"))
    keys = training.seed_keys(0, 4)
    first_operand = r"custom_call @lapack_\w+\([^)]*\)[^\n]*: \(tensor<([0-9x]+)xf32>"
    shapes = re.findall(first_operand, training.agent_init_program(agent).lower(keys).as_text())
    assert shapes and all(s.count("x") == 1 for s in shapes), shapes  # QRs of single (rows x cols) matrices
    vmapped = re.findall(first_operand, jax.jit(jax.vmap(agent.init)).lower(keys).as_text())
    assert vmapped and all(s.startswith("4x") for s in vmapped)  # what it avoids: the 4 lanes' batch
    mapped, batched = training.agent_init_program(agent)(keys), jax.vmap(agent.init)(keys)
    for x, y in zip(jax.tree.leaves(mapped), jax.tree.leaves(batched)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

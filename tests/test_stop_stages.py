"""Ctrl-C at every stage of a training run before its first checkpoint: one line, exit status
130, and no run folder (nor staging folder) left behind; a run it was to replace as it was.
Issue 37 item 6: once in seven tries an interrupt left run.yaml, metrics, tb/ and empty latest/
and best/ behind with the generic "output was not written" line. Also what a SIGKILLed
`--overwrite` run leaves beside its folder, which the next run reports and removes.

The world is tiny, and the chunk is compiled once for every run of this file (the runs share
one config, so the compiled program is the same)."""

import os
import shutil
import signal

import pytest

from commq_mjx import driver, runs, training
from commq_mjx.checkpoint import RunCheckpoints
from tests.conftest import snapshot
from train import train as train_cli

BASE = ["--agent", "community", "--formation-blend", "0", "--safety-filter", "False", "--scenario", "formation",
        "--num-robots", "4", "--num-communities", "2", "--arena-size", "20", "--region-half-size", "2",
        "--episode-steps", "100", "--num-worlds", "4", "--steps", "50", "--chunk", "50", "--checkpoint-every", "50",
        "--eval-every", "0", "--no-progress"]  # TensorBoard on: its folder is one more thing to remove

# (stage, where the signal comes, once the call has run ("after") or instead of it ("instead")).
# Calls marked * run in a helper thread (`call_interruptibly`): the signal is heard in the main one.
STAGES = [
    ("the run folder's lock taken", driver.RunLock, "acquire", "after"),
    ("env and learner built", training, "build", "after"),
    ("initial state made*", training, "init_carry", "after"),
    ("run folder opened", driver, "RunDir", "after"),
    ("checkpoint folders made", driver, "RunCheckpoints", "after"),
    ("run.yaml written", driver, "write_text_atomic", "after"),
    ("state sharded*", training, "shard_carry", "after"),
    ("chunk built", training, "make_chunk", "after"),
    ("while compiling*", training, "compile_chunk", "instead"),
    ("just after compilation*", training, "compile_chunk", "after"),
    ("TensorBoard opened", driver, "TensorBoard", "after"),
    ("first chunk ran*", training, "step_count", "instead"),
    ("metrics fetched*", training, "to_host", "after"),
    ("metrics logged", driver._Trainer, "_log", "after"),
    ("while saving the first checkpoint", RunCheckpoints, "save", "instead"),
    ("first checkpoint saved, not committed", RunCheckpoints, "save", "after"),
]
REPLACING = [s for s in STAGES if STAGES.index(s) >= 3]  # from the staging folder on
SWAP = ("old run about to be swapped out", runs, "swap_in", "instead")


@pytest.fixture(scope="module")
def compiled_once():
    """training.compile_chunk that compiles the first time and returns that program after."""
    real, kept = training.compile_chunk, []

    def compile_chunk(*a, **k):
        if not kept:
            kept.append(real(*a, **k))
        return kept[0]

    return compile_chunk


def _stop_at(monkeypatch, owner, name, when):
    real = getattr(owner, name)

    def at_stage(*a, **k):
        if when == "instead":  # the stage under way; in a helper thread it goes on, as it would
            signal.raise_signal(signal.SIGINT)
            return real(*a, **k)
        out = real(*a, **k)
        signal.raise_signal(signal.SIGINT)
        return out

    monkeypatch.setattr(owner, name, at_stage)


def _train(argv, capsys):
    capsys.readouterr()
    try:
        code = train_cli.main(argv)
    except KeyboardInterrupt:  # not handled: it would end the test session
        code = "KeyboardInterrupt raised"
    return code, [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]


@pytest.fixture(scope="module")
def old_run(tmp_path_factory, compiled_once):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(training, "compile_chunk", compiled_once)
        d = tmp_path_factory.mktemp("stages") / "old"
        assert train_cli.main(BASE + ["--out", str(d)]) == 0
    return d


@pytest.mark.parametrize("replacing", [False, True], ids=["new run", "--overwrite"])
def test_ctrl_c_at_every_stage_before_the_first_checkpoint(tmp_path, monkeypatch, capsys, compiled_once, old_run,
                                                          replacing):
    monkeypatch.setattr(training, "compile_chunk", compiled_once)
    old = tmp_path / "old"
    shutil.copytree(old_run, old)
    before = snapshot(old)
    out = old if replacing else tmp_path / "new"
    argv = BASE + ["--out", str(out)] + (["--overwrite"] if replacing else [])
    kept = f"the run in {out} is as it was" if replacing else f"nothing was kept in {out}"
    for stage, owner, name, when in (REPLACING + [SWAP] if replacing else STAGES):
        with monkeypatch.context() as mp:
            _stop_at(mp, owner, name, when)
            code, err = _train(argv, capsys)
        assert code == 130 and len(err) == 1, (stage, code, err)
        assert err[0].startswith("error: interrupted (Ctrl-C) at step ") and f": {kept}; " in err[0], (stage, err)
        assert sorted(os.listdir(tmp_path)) == ["old"], (stage, os.listdir(tmp_path))
        assert snapshot(old) == before, stage
    assert _train(argv, capsys) == (0, [])  # the same command, once not interrupted, runs


def test_the_next_run_removes_what_a_killed_overwrite_left(tmp_path, monkeypatch, capsys, compiled_once, old_run):
    """A SIGKILLed --overwrite run left runs/.NAME.new-* (its staging folder) forever, and the next
    run neither mentioned nor removed it; one killed while it swapped in leaves .NAME.old-*."""
    monkeypatch.setattr(training, "compile_chunk", compiled_once)
    out = tmp_path / "old"
    shutil.copytree(old_run, out)
    staged = tmp_path / ".old.new-k1ll3d00"  # as RunDir names it
    shutil.copytree(old_run, staged / "partial")
    replaced = tmp_path / ".old.old-k1ll3d00"  # as swap_in names it
    shutil.copytree(old_run, replaced)
    other = tmp_path / ".other.new-k1ll3d00"  # another run's: not this one's to touch
    other.mkdir()
    capsys.readouterr()
    assert train_cli.main(BASE + ["--out", str(out), "--overwrite"]) == 0
    err = capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == [".other.new-k1ll3d00", "old"]
    for left in (staged, replaced):
        assert f"note: removed {str(left)!r}: " in err, err

"""docs/gpu_run.sh against a stub trainer: every step writes under $OUT only names the device
returns (letters, digits, '-', '_', '.'), and the archives are there. The stub is a `python`
first on PATH that writes small plausible files; the wheel install is skipped by its stamp."""

import hashlib
import os
import re
import shutil
import subprocess
import sys
import tarfile
import textwrap

import pytest

SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "gpu_run.sh")
SAFE = re.compile(r"^[A-Za-z0-9._-]+$")
WHEEL = "commq_mjx-0-py3-none-any.whl"

# `python -m bench ... --out X` writes X; `python -m eval.compare` writes its report folder (and a
# run's curve beside it), or prints call K's items for `--call K`.
STUB = textwrap.dedent("""\
    import json, os, sys
    args = sys.argv[1:]
    def opt(name):
        return args[args.index(name) + 1] if name in args else None
    module = args[1] if args[:1] == ["-m"] else None
    if module == "bench":
        json.dump({"stub": args}, open(opt("--out"), "w"))
        print("stub bench", args[2])
    elif module == "eval.distill":
        os.makedirs(opt("--out"), exist_ok=True)
        json.dump({"stub": args}, open(os.path.join(opt("--out"), "distill.json"), "w"))
        print("stub distill")
    elif module == "eval.compare" and "--call" in args:
        print("arm 40,5,0.6 n40-k5-lam0.6 pqn-system 10000")
        print("generalise 40,5,0.6 n40-k5-lam0.6 pqn-system 10000")
    elif module == "eval.compare":
        os.makedirs(opt("--out"), exist_ok=True)
        json.dump({"stub": args}, open(os.path.join(opt("--out"), "summary.json"), "w"))
        if opt("--arms"):
            run = os.path.join(opt("--runs-dir"), "n40-k5-lam0.6", opt("--arms"))
            os.makedirs(run, exist_ok=True)
            open(os.path.join(run, "curve.jsonl"), "w").write('{"train/env_steps": 0}\\n')
        print("stub compare")
    else:
        sys.exit("stub python: unexpected call " + " ".join(args))
    """)

# (step arguments, extra environment, names the step must leave under $OUT)
STEPS = [
    (["bench"], {}, {"bench_env.json", "bench_env.log", "bench_train.json", "bench_train.log"}),
    (["scale"], {}, {"bench_env_n.json", "bench_env_n.log"}),
    (["crossover"], {}, {"bench_env_crossover.json", "bench_env_crossover.log"}),
    (["compare", "40,5,0.6", "pqn-system"], {}, {"results-40_5_0.6.tgz"}),
    (["solution", "--arm", "pqn-system"], {}, {"bench_solution.json", "bench_solution.log"}),
    (["fused"], {}, {"bench_fused.json", "bench_fused.log"}),
    (["group", "40,5,0.6", "pqn-system", "pqn-fair-baseline-system"], {}, {"results-40_5_0.6.tgz"}),
    (["group", "40,5,0.6", "pqn-system"], {"GROUP": "decay", "COMPARE_ARGS": "--steps 50"},
     {"results-40_5_0.6-decay.tgz"}),
    (["worlds"], {},
     {f"solution-w{w}-{p}.{e}" for w in (128, 256, 512, 1024) for p in ("cold", "warm") for e in ("json", "log")}),
    (["worlds"], {"WORLDS": "1,024", "WARM_UNTIL_S": "0"}, {"solution-w1_024-cold.json", "solution-w1_024-cold.log"}),
    (["distill", "40,5,0.6", "--episodes", "2"], {}, {"distill-n40-k5-lam0.6.json", "distill-n40-k5-lam0.6.log"}),
    (["paper", "1"], {}, {"results-call-1.tgz"}),
    (["generalise", "40,5,0.6", "pqn-system", "6000"], {"GROUP": "g"}, {"results-generalise-pqn-system-g.tgz"}),
    (["merge"], {}, {"report.tgz"}),
]


def _stubbed(tmp_path) -> dict:
    """The environment of one call: the stub first on PATH, a python3 that fails (the install must
    be skipped), HOME holding the stamp of the one fake wheel in WHL, an empty OUT."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "stub.py").write_text(STUB)
    (bin_dir / "python").write_text(f'#!/bin/sh\nexec "{sys.executable}" "{bin_dir / "stub.py"}" "$@"\n')
    (bin_dir / "python3").write_text('#!/bin/sh\necho "stub python3: the install ran though its stamp matched" >&2\n'
                                     'exit 1\n')
    for exe in ("python", "python3"):
        (bin_dir / exe).chmod(0o755)
    whl = tmp_path / "whl"
    whl.mkdir()
    (whl / WHEEL).write_bytes(b"")
    site = tmp_path / "home" / "site"
    site.mkdir(parents=True)
    # the script's stamp: md5 of the sorted wheel names, one a line
    (site / ".wheels").write_text(hashlib.md5(f"{WHEEL}\n".encode()).hexdigest() + "\n")
    (tmp_path / "out").mkdir()
    (tmp_path / "work").mkdir()
    return dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}", HOME=str(tmp_path / "home"),
                WHL=str(whl), OUT=str(tmp_path / "out"))


def run_steps(script: str, tmp_path) -> set[str]:
    """Every step of STEPS in one $OUT; returns the paths under it, relative."""
    env = _stubbed(tmp_path)
    for args, extra, _ in STEPS:
        p = subprocess.run(["bash", script, *args], cwd=tmp_path / "work", env=env | extra, capture_output=True,
                           text=True, timeout=60)
        assert p.returncode == 0, (args, p.stdout, p.stderr)
    out = tmp_path / "out"
    return {os.path.relpath(os.path.join(d, n), out) for d, dirs, files in os.walk(out) for n in dirs + files}


@pytest.mark.skipif(shutil.which("bash") is None or shutil.which("tar") is None, reason="needs bash and tar")
def test_every_name_gpu_run_writes_comes_back_from_the_device(tmp_path):
    names = run_steps(SCRIPT, tmp_path)
    bad = sorted(n for n in names if not SAFE.match(n))
    assert not bad, f"names the device would not return: {bad}"
    expected = {"gpu.txt"}.union(*(want for _, _, want in STEPS))
    assert expected <= names, sorted(expected - names)
    # each archive holds what was run so far: the compare step's report, the paper call's curve
    with tarfile.open(tmp_path / "out" / "results-40_5_0.6.tgz") as t:
        assert "runs/gpu/reports/n40-k5-lam0.6/pqn-system/summary.json" in t.getnames()
    # a named group keeps its runs and report apart and its own archive beside the plain one
    with tarfile.open(tmp_path / "out" / "results-40_5_0.6-decay.tgz") as t:
        assert "runs/gpu/decay/reports/n40-k5-lam0.6/call-group/summary.json" in t.getnames()
        assert not any(n.startswith("runs/gpu/reports") for n in t.getnames())
    with tarfile.open(tmp_path / "out" / "results-40_5_0.6.tgz") as t:
        assert "runs/gpu/reports/n40-k5-lam0.6/call-group/summary.json" in t.getnames()
    with tarfile.open(tmp_path / "out" / "results-call-1.tgz") as t:
        assert {"runs/gpu/n40-k5-lam0.6/pqn-system/curve.jsonl", "runs/gpu/logs/walls.jsonl"} <= set(t.getnames())
    with tarfile.open(tmp_path / "out" / "results-generalise-pqn-system-g.tgz") as t:
        assert "runs/gpu/g/reports/generalise/pqn-system/summary.json" in t.getnames()
        walls = t.extractfile("runs/gpu/g/logs/walls.jsonl").read().decode()
        assert '"kind": "generalise"' in walls and '"arm": "pqn-system"' in walls
    with tarfile.open(tmp_path / "out" / "report.tgz") as t:
        assert "runs/gpu/report/summary.json" in t.getnames()


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_gpu_queue_runs_what_fits_skips_the_rest_and_resumes(tmp_path):
    """docs/gpu_queue.sh: a step whose estimate exceeds the seconds left is skipped while a smaller
    later one runs; a failed step is not recorded; the next job on the machine runs only the rest."""
    queue = SCRIPT.replace("gpu_run.sh", "gpu_queue.sh")
    (tmp_path / "out").mkdir()
    (tmp_path / "q").write_text("# est name command\n5 a echo ran-a >> log\n900 big echo ran-big >> log\n"
                                "5 b echo ran-b >> log; exit 3\n5 c echo ran-c >> log\n")
    env = {**os.environ, "OUT": str(tmp_path / "out"), "LIMIT": "100"}
    first = subprocess.run(["bash", queue, "q"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    assert (tmp_path / "log").read_text().split() == ["ran-a", "ran-b", "ran-c"]
    assert "skip big (est 900 s" in first.stdout
    assert (tmp_path / "out" / "queue.done").read_text().split() == ["a", "c"]
    again = subprocess.run(["bash", queue, "q"], cwd=tmp_path, env={**env, "LIMIT": "1000"}, capture_output=True,
                           text=True)
    assert again.returncode == 0 and (tmp_path / "log").read_text().split()[3:] == ["ran-big", "ran-b"]
    (tmp_path / "bad").write_text("5 first echo ran-first >> log\nx a echo\n")
    bad = subprocess.run(["bash", queue, "bad"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and "queue line 'x a echo' is invalid" in bad.stderr
    assert "ran-first" not in (tmp_path / "log").read_text()  # a bad line anywhere: nothing runs
    nope = subprocess.run(["bash", queue, "nope"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert nope.returncode == 2


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
@pytest.mark.parametrize("args", [["generalise", "40,5,0.6", "pqn-system", "many"], ["generalise", "40,5", "x", "-"],
                                  ["generalise", "40,5,0.6"]])
def test_a_bad_generalise_step_is_refused_before_anything_is_written(tmp_path, args):
    env = _stubbed(tmp_path)
    p = subprocess.run(["bash", SCRIPT, *args], cwd=tmp_path / "work", env=env, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and "generalise SETTING ARM STEPS: allowed SETTING" in p.stderr, p.stderr
    assert not os.listdir(tmp_path / "out") and not os.listdir(tmp_path / "work")

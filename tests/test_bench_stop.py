"""`bench` interrupted keeps the rows it finished (issue 37 item 15): it prints them, writes them
marked partial, and says so in one line (exit status 130)."""

import json
import signal

from bench import bench
from commq_mjx.benchmarks import env_step


def test_an_interrupted_bench_writes_the_rows_it_finished(tmp_path, monkeypatch, capsys):
    calls = []

    def timed(env, batch, steps, repeats, consume="all"):  # the measure itself, without the minutes
        calls.append(batch)
        if len(calls) == 2:
            signal.raise_signal(signal.SIGINT)  # Ctrl-C while the second row is measured
        return {"compile_s": 0.1, "run_s": 1.0, "decisions_per_s": 1e6, "cpu_s": 1.0, "decisions_per_cpu_s": 1e6}

    monkeypatch.setattr(env_step, "bench_env_step", timed)
    out = tmp_path / "env.json"
    capsys.readouterr()
    code = bench.main(["env", "--robots", "4", "--batch", "2", "3", "--steps", "2", "--repeats", "1", "--no-raw",
                       "--no-jaxmarl", "--consume", "all", "--out", str(out)])
    cap = capsys.readouterr()
    err = [ln for ln in cap.err.splitlines() if ln.startswith("error:")]
    assert code == 130 and err == [f"error: interrupted (Ctrl-C) after 1 row(s): the rows above are the ones "
                                   f"finished; wrote them to {out}, marked partial"], cap.err
    result = json.loads(out.read_text())
    assert [r["batch"] for r in result["rows"]] == [2] and result["partial"].startswith("interrupted (Ctrl-C)")
    assert "| 2 | 4 |" in cap.out  # the table of the finished row

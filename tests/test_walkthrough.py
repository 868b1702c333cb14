"""examples/walkthrough.ipynb runs as written: every cell executes without error, in a kernel of
this checkout, and draws its two figures (the learning curve and a trajectory)."""

import os
import time

import pytest

from tests.conftest import ROOT, with_xla_flags

NOTEBOOK = os.path.join(ROOT, "examples", "walkthrough.ipynb")


def test_walkthrough_notebook_runs_as_written():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "commit the notebook without outputs"
    client = nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                                     resources={"metadata": {"path": os.path.dirname(NOTEBOOK)}})
    started = time.perf_counter()
    # the kernel imports this checkout (the worktree under test), on the CPU, with the suite's compilation cache
    client.execute(env={**with_xla_flags(), "PYTHONPATH": os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")])})
    print(f"\nwalkthrough executed in {time.perf_counter() - started:.0f} s")
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if o.output_type == "display_data" and "image/png" in o.get("data", {})]
    assert len(images) == 2  # the learning curve, the trajectory
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "restored step 400" in text

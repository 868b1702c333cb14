"""Every ```python block of the README and of docs/GUIDE.md runs as written."""

import os
import re

from tests.conftest import ROOT

PAGES = ("README.md", os.path.join("docs", "GUIDE.md"))


def test_every_readme_python_example_runs():
    blocks = [(page, code) for page in PAGES
              for code in re.findall(r"```python\n(.*?)```", open(os.path.join(ROOT, page)).read(), flags=re.S)]
    assert any(page == PAGES[1] for page, _ in blocks), "the guide has python examples"
    for i, (page, code) in enumerate(blocks):
        exec(compile(code, f"{page} python block {i}", "exec"), {"__name__": "readme"})


def test_the_readme_first_screen_says_what_a_newcomer_asks_first():
    """Issue 37: the README was 693 lines with its first results table at line 322; its first
    screen carries the picture, the contents, cold and warm times, CPU or GPU, the learners and a
    headline table, and every page it links to exists."""
    text = open(os.path.join(ROOT, "README.md")).read()
    lines = text.splitlines()
    assert len(lines) < 150, len(lines)
    first = "\n".join(lines[:60])
    assert "![" in first and "**Contents**" in first
    for word in ("cold", "warm", "needs a GPU", "`--agent community`", "Default: PQN", "Headline results"):
        assert word in text, word
    assert text.index("## Headline results") < text.index("**On the CPU, apart**")
    assert "396 tests" in text and "1 058 s" in text
    for target in re.findall(r"\]\(([^)#]+)", text):
        assert os.path.exists(os.path.join(ROOT, target)), target
    assert "pip install -e . && python -m train.train" in text
    assert "pip install -e '.[test]' && JAX_PLATFORMS=cpu python -m pytest" in text


def test_gpu_sized_commands_say_so_and_their_output_folder_is_ignored():
    """Issue 37 item 15: `bench env --robots 30 100 200 500` and `--num-worlds 1024` lines ran for
    hours on a CPU with nothing saying so, and `--out results/dense` wrote into the checkout."""
    for page in PAGES:
        text = open(os.path.join(ROOT, page)).read()
        for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
            for command in block.replace("\\\n", " ").splitlines():
                if "--num-worlds 1024" in command or re.search(r"bench env --robots [\d ]*500", command):
                    assert "GPU-sized" in command, (page, command)
                    assert "CPU" in command, (page, command)  # with its CPU cost
    assert "/results/" in open(os.path.join(ROOT, ".gitignore")).read().split()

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
    assert "344 tests in 726 s" in text
    for target in re.findall(r"\]\(([^)#]+)", text):
        assert os.path.exists(os.path.join(ROOT, target)), target
    assert "pip install -e . && python -m train.train" in text
    assert "pip install -e '.[test]' && JAX_PLATFORMS=cpu python -m pytest" in text

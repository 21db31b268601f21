"""The README's Python blocks run as scripts, each on its own, and print what they show."""

from __future__ import annotations

import contextlib
import io
import re
import warnings
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks(text: str) -> list[str]:
    """The bodies of the ```python fenced blocks of a markdown text, in order."""
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.M | re.S)


def test_block_extraction() -> None:
    text = "a\n```python\nx = 1\n```\n```bash\nls\n```\n```python\nprint(x)\n```\n"
    assert python_blocks(text) == ["x = 1\n", "print(x)\n"]


BLOCKS = python_blocks(README.read_text())


def test_readme_has_the_api_tour() -> None:
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_readme_block_runs_and_prints(k: int) -> None:
    code = BLOCKS[k]
    out = io.StringIO()
    with contextlib.redirect_stdout(out), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's env-checker chatter
        exec(compile(code, f"README.md python block {k}", "exec"), {"__name__": "__main__"})
    printed = out.getvalue().strip().splitlines()
    # one printed line at least per print() call of the block: nothing is a silent expression
    assert len(printed) >= code.count("print("), printed
    assert printed

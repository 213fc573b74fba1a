"""The README's commands and examples stay true: same test command as CI, example outputs real."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
EXAMPLES = re.findall(r"```python\n(.*?)```\n\n(?:Output:\n\n)?```\n(.*?)```", README, re.S)


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    m = re.search(r"pip install -q \"\.\[all\]\" && python -m pytest -q", README)
    assert m, "README lost its test command"
    assert m.group(0) in ci


def test_readme_has_its_examples():
    assert len(EXAMPLES) >= 3


@pytest.mark.parametrize("code, expected", EXAMPLES, ids=[f"example{i}" for i in range(len(EXAMPLES))])
def test_readme_example_output_is_real(code, expected):
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == expected.strip()

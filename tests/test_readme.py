"""The README's commands and example stay true: same test command as CI, example output real."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    m = re.search(r"pip install -q \"\.\[all\]\" && python -m pytest -q", readme)
    assert m, "README lost its test command"
    assert m.group(0) in ci


def test_readme_example_output_is_real():
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"## Example\n\n```python\n(.*?)```\n\nOutput:\n\n```\n(.*?)```", readme, re.S)
    assert blocks, "README example section not found"
    code, expected = blocks[0]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == expected.strip()

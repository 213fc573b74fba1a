"""The README's commands and examples stay true: same test command as CI, example outputs real."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
PATTERN = r"```python\n(.*?)```\n\n(?:Output:\n\n)?```\n(.*?)```"
EXAMPLES = re.findall(PATTERN, README, re.S)
#: the examples of docs/*.md with their printed output, checked the same way
DOC_EXAMPLES = [
    (f"{path.stem}{i}", code, out)
    for path in sorted((ROOT / "docs").glob("*.md"))
    for i, (code, out) in enumerate(re.findall(PATTERN, path.read_text(), re.S))
]


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    m = re.search(r"pip install -q \"\.\[all\]\" && python -m pytest -q -n auto --dist loadgroup", README)
    assert m, "README lost its test command"
    assert m.group(0) in ci


def test_readme_has_its_examples():
    assert len(EXAMPLES) >= 2 and len(DOC_EXAMPLES) >= 2


@pytest.mark.parametrize("code, expected", EXAMPLES, ids=[f"example{i}" for i in range(len(EXAMPLES))])
def test_readme_example_output_is_real(code, expected):
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == expected.strip()


@pytest.mark.parametrize("code, expected", [e[1:] for e in DOC_EXAMPLES], ids=[e[0] for e in DOC_EXAMPLES])
def test_docs_example_output_is_real(code, expected):
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == expected.strip()


def test_docs_do_not_point_outside_the_repository():
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = path.read_text()
        outside = "../shared/reference" in text or "NOTES.md" in text
        assert not outside, f"{path.name} points outside the repository"

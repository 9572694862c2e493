"""The README's Python example runs as written: it is read out of README.md and executed from the repository root."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.MULTILINE | re.DOTALL)


def readme_example(text: str) -> str:
    """The README's ```python block that uses ``from matcher import match`` (exactly one such block)."""
    blocks = [block for block in BLOCK.findall(text) if "from matcher import match" in block]
    if len(blocks) != 1:
        raise ValueError(f"expected one ```python block with 'from matcher import match' in README.md, found {len(blocks)}")
    return blocks[0]


def test_readme_example_extraction():
    text = "intro\n```python\nprint(1)\n```\n```python\nfrom matcher import match\nx = 1\n```\n```bash\nls\n```\n"
    assert readme_example(text) == "from matcher import match\nx = 1\n"
    with pytest.raises(ValueError, match="found 0"):
        readme_example("```python\nprint(1)\n```\n")
    with pytest.raises(ValueError, match="found 2"):
        readme_example(text + text)


def test_readme_python_example_runs_as_written(tmp_path):
    code = readme_example((ROOT / "README.md").read_text(encoding="utf-8"))
    lines = [line for line in code.splitlines() if line.strip()]
    assert lines[0] == "from matcher import match"
    assert len(lines) <= 6, "the README's Python example should stay a few lines"
    environment = dict(os.environ, CORRVIEW_CACHE=str(tmp_path / "cache"))
    completed = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=environment, capture_output=True,
                               text=True, timeout=600)
    assert completed.returncode == 0, f"README example failed:\n{completed.stderr[-3000:]}"
    output = completed.stdout.splitlines()
    assert len(output) == 3, completed.stdout
    assert re.fullmatch(r"learned features.* \(round-trip inconsistency \d\.\d{3}, orientation agreement \+\d\.\d\d\)",
                        output[0]), output[0]
    first_matches = [int(value) for value in output[1].strip("[] ").split()]
    assert len(first_matches) == 10 and all(0 <= value < 4800 for value in first_matches)  # creature_b has 4800
    assert output[2] == "(128, 128) (20, 20)"


LINK = re.compile(r"\]\(([^)\s]+)\)")


def _anchor(heading: str) -> str:
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_relative_links_of_the_documentation_resolve():
    documents = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = []
    for document in documents:
        for target in LINK.findall(document.read_text(encoding="utf-8")):
            if re.match(r"[a-z]+:", target):
                continue  # an external address
            path, _, anchor = target.partition("#")
            resolved = (document.parent / path) if path else document
            if not resolved.exists():
                broken.append(f"{document.name}: {target} (no such file)")
            elif anchor and resolved.suffix == ".md":
                headings = re.findall(r"^#+ (.+)$", resolved.read_text(encoding="utf-8"), re.MULTILINE)
                if anchor not in {_anchor(heading) for heading in headings}:
                    broken.append(f"{document.name}: {target} (no such heading)")
    assert not broken, "\n".join(broken)

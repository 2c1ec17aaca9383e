"""The documentation: the README's Python examples run as printed, the README stays a front page
(at most 15 kB), and the documentation site builds with `mkdocs build --strict` (no broken link,
missing include or docstring warning)."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
MAX_README_BYTES = 15 * 1024
PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```", re.MULTILINE | re.DOTALL)


def python_blocks(text: str) -> list[str]:
    """Every fenced ```python block of a Markdown text, in order."""
    return PYTHON_BLOCK.findall(text)


def test_readme_has_python_examples():
    assert len(python_blocks(README.read_text(encoding="utf-8"))) >= 3


@pytest.mark.parametrize("index", range(len(python_blocks(README.read_text(encoding="utf-8")))))
def test_readme_python_block_runs(index, tmp_path, monkeypatch):
    """Each block in a fresh namespace, from an empty working directory (nothing lands in the repo)."""
    code = python_blocks(README.read_text(encoding="utf-8"))[index]
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        exec(compile(code, f"README.md python block {index + 1}", "exec"), {"__name__": "__readme__"})
    ours = [f"{w.category.__name__}: {w.message}" for w in caught
            if "bipedsym" in str(w.message) or "/bipedsym/" in w.filename.replace("\\", "/")]
    assert ours == [], "a README example warns (an old module path?)"
    assert list(tmp_path.iterdir()) == [], "a README example wrote files"


def test_readme_examples_import_modules_that_exist():
    """Every module a README example imports is importable (no path of an unreleased layout)."""
    import importlib

    import bipedsym

    modules = set()
    for block in python_blocks(README.read_text(encoding="utf-8")):
        modules |= set(re.findall(r"^\s*(?:from|import)\s+(bipedsym[\w.]*)", block, re.MULTILINE))
        for names in re.findall(r"^\s*from\s+bipedsym\s+import\s+(.+)$", block, re.MULTILINE):
            modules |= {f"bipedsym.{n}" for n in re.findall(r"\w+", names)
                        if n not in bipedsym.__all__ and not hasattr(bipedsym, n)}
    for name in sorted(modules):
        importlib.import_module(name)


def test_readme_is_a_front_page():
    size = README.stat().st_size
    assert size <= MAX_README_BYTES, f"README.md is {size} bytes, more than {MAX_README_BYTES}: move detail to docs/"


def test_documentation_site_builds_strictly(tmp_path):
    if importlib.util.find_spec("mkdocs") is None:
        pytest.skip("mkdocs is not installed (pip install --group docs -e .)")
    site = tmp_path / "site"
    # not --quiet: it silences the warnings that --strict turns into a failure
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "WARNING" not in r.stderr, r.stderr
    for page in ("index.html", "model/index.html", "api/index.html", "figures/fig6_prediction.png"):
        assert (site / page).is_file(), page
    # the included result files are on their pages, not copies
    table1 = (ROOT / "results" / "table1.md").read_text(encoding="utf-8")
    rmse_row = next(line for line in table1.splitlines() if line.startswith("| RMSE |"))
    assert rmse_row.split("|")[2].strip() in (site / "networks" / "index.html").read_text(encoding="utf-8")

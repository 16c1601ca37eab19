"""The examples the pages quote verbatim: the README's ten lines (python/examples/refine.py) and
the package page's worked example (python/examples/av2_submission.py) are quoted as the files
hold them, and both run."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

import smartrefine as sr
from conftest import REPO

EXAMPLES = REPO / "python" / "examples"
QUOTED = [
    (EXAMPLES / "refine.py", REPO / "README.md"),
    (EXAMPLES / "av2_submission.py", REPO / "python" / "README.md"),
]


@pytest.mark.parametrize("example, page", QUOTED, ids=lambda p: p.name)
def test_the_page_quotes_the_example(example, page):
    code = example.read_text()
    body = code[code.index('"""', 3) + 3 :].strip()
    assert body in page.read_text(), f"{page.name}'s quote of {example.name} differs from the file"


def run(example, cwd):
    for name in ("tests", "weights"):
        os.symlink(REPO / name, cwd / name)
    return subprocess.run([sys.executable, str(example)], cwd=cwd, capture_output=True, text=True)


def test_the_readme_example_runs(tmp_path):
    done = run(EXAMPLES / "refine.py", tmp_path)
    assert done.returncode == 0, done.stderr
    found = re.search(r"minFDE (\d+\.\d+) -> (\d+\.\d+) m", done.stdout)
    assert found, done.stdout
    before, after = map(float, found.groups())
    assert before == round(sr.evaluate(sr.synth("argo1", 1000, 41))["minFDE"], 3)
    assert after < before, "refinement by the trained weights should lower minFDE on held-out scenes"


def test_the_worked_example_runs(tmp_path):
    pytest.importorskip("torch")
    done = run(EXAMPLES / "av2_submission.py", tmp_path)
    assert done.returncode == 0, done.stderr
    assert "{'scenarios': 2, 'rows': 12} -> submission.parquet" in done.stdout
    assert (tmp_path / "submission.parquet").stat().st_size > 0

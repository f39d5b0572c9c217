"""The docs site (mkdocs-material + mkdocstrings, the API reference from the docstrings) builds with warnings
as errors: a broken link, a missing page or a docstring mkdocstrings cannot read fails here."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent


def test_docs_site_builds_strict(tmp_path):
    pytest.importorskip("mkdocstrings", reason="the docs site: pip install -c constraints.txt -e '.[docs]'")
    site = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600, env={"NO_MKDOCS_2_WARNING": "1",
                                                                           **__import__("os").environ})
    assert done.returncode == 0, done.stderr[-3000:]
    page = (site / "api" / "objectives" / "index.html").read_text()
    assert "PPOClipLoss" in page and "clip_epsilon" in page  # the reference is generated, not empty


def test_every_relative_link_in_the_docs_resolves():
    """Links from docs/ (and the README) to the repository's files — which the site leaves to the repository —
    name files that exist."""
    import re

    bad = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"^[a-z]+:|^#", target):
                continue
            path = (page.parent / target.split("#")[0]).resolve()
            if not path.exists():
                bad.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not bad, bad

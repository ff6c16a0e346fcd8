"""The manual builds: `mkdocs build --strict` on the repo's mkdocs.yml, the check of the manual that .ci/run relies on.

Strict mode turns every warning into a failure: a link between pages that points nowhere (or to
an anchor that is not there), a page of docs/ left out of the nav, a module of the API pages that
does not import or whose docstrings do not render. Skipped only where mkdocs is not installed
(`.venv/bin/pip install -e '.[docs]'`; the `test` extra includes it).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MKDOCS = Path(sys.prefix) / "bin" / "mkdocs"


def _mkdocs() -> str:
    if MKDOCS.exists():
        return str(MKDOCS)
    found = shutil.which("mkdocs")
    if found is None:
        pytest.skip("mkdocs is not installed (.venv/bin/pip install -e '.[docs]')")
    return found


def test_the_site_builds_strict(tmp_path):
    site = tmp_path / "site"
    done = subprocess.run([_mkdocs(), "build", "--strict", "-f", str(REPO / "mkdocs.yml"), "-d", str(site)],
                          cwd=REPO, capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, f"mkdocs build --strict exited {done.returncode}:\n{done.stderr[-4000:]}"
    assert (site / "index.html").exists()
    # the API pages came from the docstrings: the module's own functions are on its page
    api = (site / "api" / "protocol-results" / "index.html").read_text(encoding="utf-8")
    assert "flight_metrics" in api and "step_responses" in api


def test_every_page_is_in_the_nav():
    # strict mode warns of a page left out of the nav only if the config asks it to: hold that here too
    config = (REPO / "mkdocs.yml").read_text(encoding="utf-8")
    in_nav = set(re.findall(r":\s+([\w/.-]+\.md)\s*$", config, re.M))
    pages = {str(p.relative_to(REPO / "docs")) for p in (REPO / "docs").rglob("*.md")}
    assert pages - in_nav == set(), f"pages of docs/ not in mkdocs.yml's nav: {sorted(pages - in_nav)}"
    assert in_nav - pages == set(), f"nav entries with no page: {sorted(in_nav - pages)}"

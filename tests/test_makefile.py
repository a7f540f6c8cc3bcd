"""The Makefile: `make help` lists every phony target, each with its line."""
import re
import shutil
import subprocess

import pytest

from tests.helpers import REPO


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_help_lists_every_phony_target():
    text = (REPO / "Makefile").read_text()
    stages = re.search(r"^STAGES := (.*)$", text, re.M).group(1).split()
    phony = {t for line in re.findall(r"^\.PHONY: (.*)$", text, re.M) for t in line.split()}
    phony = (phony - {"$(STAGES)"}) | set(stages)
    out = subprocess.run(["make", "--no-print-directory", "-s", "help"], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout
    listed = {line.split()[0]: line.split(None, 1)[1] for line in out.splitlines()}
    assert set(listed) == phony
    assert listed["pseudo-label"] == "build pseudo_label and what is stale upstream"

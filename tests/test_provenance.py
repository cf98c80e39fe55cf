"""What made a result: the commit and dirty flag of a checkout, the versions, the machine."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from lspe_offline import provenance


def git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", *args],
                          capture_output=True, text=True, check=True).stdout.strip()


def make_repo(root: Path) -> Path:
    """A git checkout of one committed file, ``code/a.py``."""
    (root / "code").mkdir(parents=True)
    (root / "code" / "a.py").write_text("x = 1\n")
    git(root, "init", "-q")
    git(root, "add", ".")
    git(root, "commit", "-q", "-m", "first")
    return root


def test_a_checkout_gives_its_head_and_whether_it_is_dirty(tmp_path):
    repo = make_repo(tmp_path / "repo")
    clean = provenance.git_state(repo / "code")
    assert clean == {"commit": git(repo, "rev-parse", "HEAD"), "dirty": False, "changed": []}
    (repo / "code" / "a.py").write_text("x = 2\n")
    dirty = provenance.git_state(repo / "code")
    assert dirty["commit"] == clean["commit"] and dirty["dirty"] is True and dirty["changed"] == ["code/a.py"]
    made = {"git": dirty}
    assert provenance.commit_words(made) == f"commit `{clean['commit'][:12]}` plus uncommitted changes"
    assert "dirty tree" in provenance.dirty_warning(made) and "code/a.py" in provenance.dirty_warning(made)
    git(repo, "commit", "-q", "-am", "second")
    again = provenance.git_state(repo / "code")
    assert again["dirty"] is False and again["commit"] == git(repo, "rev-parse", "HEAD") != clean["commit"]
    (repo / "code" / "new.py").write_text("")  # an untracked file is code the commit does not hold
    assert provenance.git_state(repo / "code")["dirty"] is True


def test_code_outside_a_checkout_has_no_commit_and_says_why(tmp_path):
    (tmp_path / "plain").mkdir()
    state = provenance.git_state(tmp_path / "plain")
    assert state["commit"] is None and state["dirty"] is None and "not tracked" in state["reason"]
    # An installed copy in an untracked folder of some checkout is not that checkout's code.
    repo = make_repo(tmp_path / "repo")
    (repo / "venv").mkdir()
    assert provenance.git_state(repo / "venv")["commit"] is None
    made = {"git": state}
    assert provenance.commit_words(made).startswith("no commit (") and provenance.dirty_warning(made) is None


def test_the_record_names_versions_machine_and_command_without_importing_torch_for_versions():
    made = provenance.collect("lspe-offline benchmark --config x.yaml")
    assert made["git"]["commit"] == git(provenance.SOURCE_DIR, "rev-parse", "HEAD")
    assert set(made["versions"]) == {"lspe_offline", "torch", "lerobot", "python"}
    assert all(made["versions"].values())
    assert made["machine"]["cores"] == os.cpu_count() and made["machine"]["cpu"]
    assert made["command"] == "lspe-offline benchmark --config x.yaml"
    lines = provenance.lines(made)
    assert lines[0] == f"git.commit: {made['git']['commit']}" and lines[-1] == f"command: {made['command']}"
    code = "import sys, lspe_offline.provenance as p; p.versions(); print('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() == "False"

"""One provenance builder for tuned configs, fitted plants and comparison reports."""
import subprocess
from pathlib import Path

from pneumaopt.provenance import DEPENDENCIES, provenance

ROOT = Path(__file__).resolve().parent.parent


def test_provenance_names_the_tool_version_commit_dependencies_and_date_then_the_callers_fields():
    prov = provenance("pneumaopt identify", date="2026-01-02T03:04:05+00:00", free=["c_fill"])
    assert list(prov)[:5] == ["source", "pneumaopt", "git_commit", "versions", "date"]
    assert prov["source"] == "pneumaopt identify" and prov["free"] == ["c_fill"]
    assert prov["date"] == "2026-01-02T03:04:05+00:00" and set(prov["versions"]) == set(DEPENDENCIES)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    if head.returncode == 0:   # run from a git checkout: the commit is recorded (with -dirty for local changes)
        assert prov["git_commit"].split("-")[0] == head.stdout.strip()
    else:
        assert prov["git_commit"] == ""
    assert provenance("pneumaopt compare")["date"].endswith("+00:00")   # default: now, UTC

"""The docs cite the papers by author and year and point only at documents that ship: no design
note outside the repository, no "seed 001" for a paper ("seed" is a random seed here); every
"docs/design.md §N" names a section that exists; the README lists every command and defines the
metrics it uses."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BANNED = re.compile(r"\bDESIGN\b|\b[Ss]eeds? 00\d\b|\bseeds/|\.\./shared/")


def _files(*patterns):
    out = subprocess.run(["git", "ls-files", *patterns], cwd=ROOT, capture_output=True, text=True).stdout.split()
    return [ROOT / f for f in out if (ROOT / f).is_file()]


def test_no_reference_to_documents_that_do_not_ship():
    hits = []
    for path in _files("*.py", "*.md", "*.toml", "*.c", "*.h"):
        if path.name == Path(__file__).name:
            continue
        for no, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if BANNED.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{no}: {line.strip()[:100]}")
    assert not hits, "\n".join(hits[:20])


def test_every_design_section_cited_exists():
    design = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    sections = set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\. ?", design, flags=re.M)) | set(
        re.findall(r"^### (\d+\.\d+) ", design, flags=re.M))
    cited = set()
    for path in _files("*.py", "*.md"):
        for m in re.finditer(r"docs/design\.md,? §(\d+(?:\.\d+)?)", path.read_text(encoding="utf-8", errors="replace")):
            cited.add(m.group(1))
    assert cited and cited <= sections, sorted(cited - sections)


def test_readme_lists_every_command_defines_the_metrics_and_has_references():
    from pneumaopt.cli import COMMANDS
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = readme.split("## Command line", 1)[1].split("```", 2)[1]
    for name in COMMANDS:
        assert re.search(rf"^pneumaopt {name}\b", block, flags=re.M), name
    for term in ("**ITAE**", "`itae_global`", "**SPS**", "**OS**", "**SSE**"):
        assert term in readme, term
    refs = readme.split("## References", 1)[1].split("\n## ", 1)[0]
    assert "Qi, Bone & Zhang 2019" in refs and "Lin et al. 2021" in refs and "docs/design.md" in refs

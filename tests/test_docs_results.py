"""The docs cite only result files that exist: every ``docs/results/...`` path the README, the docs pages and the
assets' README name (placeholders such as ``F`` or ``<formation>`` aside), and every figure or animation a results
JSON says it wrote."""
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "hhypidrl" / "assets" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
CITED = re.compile(r"docs/results/[A-Za-z0-9_./-]+\.(?:png|gif|json|md)")
#: a path with one of these components is a pattern the text fills in (formation F, seed S, ...)
PLACEHOLDER = re.compile(r"(?:^|[_/])(?:F|S|sS|A|K)(?:[_./]|$)")


def cited_paths() -> list[str]:
    found = set()
    for page in PAGES:
        for m in CITED.finditer(page.read_text()):
            end = page.read_text()[m.end():m.end() + 1]
            if end in "{<*" or PLACEHOLDER.search(m.group(0).removeprefix("docs/results/")):
                continue
            found.add(m.group(0))
    return sorted(found)


def test_the_pattern_finds_citations_and_skips_placeholders():
    assert "docs/results/accel/hm-drl_triangle.png" in cited_paths()
    assert PLACEHOLDER.search("accel/leader_F_a3.json") and PLACEHOLDER.search("general/final_eval_sS.json")
    assert not PLACEHOLDER.search("accel/leader_triangle_a3.json")


@pytest.mark.parametrize("path", cited_paths())
def test_cited_result_exists(path):
    assert (ROOT / path).exists(), f"{path} is cited in the docs but not in the repository"


def written_figures() -> list[tuple[str, str]]:
    out = []
    for f in sorted((ROOT / "docs" / "results").rglob("*.json")):
        data = json.loads(f.read_text())
        for key in ("figure", "animation"):
            value = data.get(key) if isinstance(data, dict) else None
            if isinstance(value, str) and value.startswith("docs/results/"):
                out.append((str(f.relative_to(ROOT)), value))
    return out


@pytest.mark.parametrize("json_file,figure", written_figures())
def test_figures_a_result_names_exist(json_file, figure):
    assert (ROOT / figure).exists(), f"{json_file} names {figure}, which is not in the repository"

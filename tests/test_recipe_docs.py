"""The recipes' module docstrings are their ``--help`` text: a usage example broken over lines must stay broken there,
and every example must name a recipe that exists."""
import ast
import re

import pytest

from _recipes import RECIPES, load_recipe

SCRIPTS = sorted(RECIPES.glob("*.py"))


def _docstring(path):
    src = path.read_text()
    node = ast.parse(src).body[0].value
    return ast.get_source_segment(src, node), node.value


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.stem)
def test_a_usage_example_keeps_its_line_breaks(path):
    source, doc = _docstring(path)
    assert source.count("\n") == doc.count("\n"), f"{path.name}: a '\\' at a line's end joins lines in --help"
    for line in doc.splitlines():
        if line.rstrip().endswith("\\"):
            assert line.rstrip().endswith(" \\") and not line.rstrip().endswith("\\\\")


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.stem)
def test_every_example_names_a_recipe_that_exists(path):
    _, doc = _docstring(path)
    for name in re.findall(r"python recipes/(\w+)\.py", doc):
        assert (RECIPES / f"{name}.py").exists(), f"{path.name} shows recipes/{name}.py"


def test_help_prints_a_broken_example_on_two_lines(capsys):
    with pytest.raises(SystemExit):
        load_recipe("min_time_leader").main(["--help"])
    lines = capsys.readouterr().out.splitlines()
    first = next(i for i, line in enumerate(lines) if "--formation line --follower-accel 2 --episodes 1000" in line)
    assert lines[first].endswith("\\") and lines[first + 1].strip().startswith("--table runs/min_time/line_a2.pt")

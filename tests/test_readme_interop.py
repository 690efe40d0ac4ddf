"""The README's "Use it from Gymnasium / SB3 / PettingZoo" snippets run as written, scaled down."""
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SECTION = "## Use it from Gymnasium / SB3 / PettingZoo"
#: scale-downs (pattern -> replacement); each must match, so README and test cannot drift apart silently
SCALE = {r"total_timesteps=60_000": "total_timesteps=300", r"episodes=200": "episodes=4",
         r"num_envs=64": "num_envs=4"}


def python_blocks() -> list[str]:
    text = README.read_text()
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    section = text[start:end if end != -1 else None]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_section_has_the_three_snippets():
    blocks = python_blocks()
    assert len(blocks) == 3
    assert "gym.make_vec" in blocks[0] and "SAC(" in blocks[1] and "parallel_env" in blocks[2]


@pytest.mark.parametrize("index", [0, 1, 2])
def test_snippet_runs(index, capsys):
    code = python_blocks()[index]
    for pattern, repl in SCALE.items():
        if re.search(pattern, code):
            code = re.sub(pattern, repl, code)
    used = [p for p in SCALE if re.search(p, "\n".join(python_blocks()))]
    assert used == list(SCALE), "a scale-down no longer matches the README"
    namespace: dict = {}
    exec(compile(code, f"README snippet {index}", "exec"), namespace)
    if index == 0:
        assert namespace["frame"].shape == (400, 400, 3) and namespace["obs"].shape == (3, 20)
    if index == 1:
        assert namespace["summary"]["episodes"] == 4
    if index == 2:
        assert namespace["env"].agents == [] and set(namespace["rewards"]) == {"follower_0", "follower_1", "follower_2"}

"""recipes/formation_transfer.py (issue 21): held-out formations behind the formation-aware leader, paired."""
from _recipes import load_recipe, one_error_line

from hhypidrl.formation_sampler import random_formations


def test_transfer_rows_pair_every_controller_with_ff_pd(tmp_path):
    s = load_recipe("formation_transfer").main(["--formations", "triangle", "--random", "2", "--episodes", "3",
                                                "--no-progress", "--out", str(tmp_path)])
    tri, *rand = s["rows"]
    assert tri["leader"] == "leader_triangle.pt" and tri["leader_note"] is None and "specialist" in tri
    held = random_formations(2, "held-out")
    for row, formation in zip(rand, held):
        assert row["offsets"] == [list(o) for o in formation.offsets] and row["n"] == len(formation.offsets)
        assert "specialist" not in row and "own limit" in row["leader_note"]
        assert ("triangle residual" in row) == (row["n"] == 3)
        assert row["deadbeat"]["paired_vs_ff_pd"]["avg_pos_err"][0] < 0     # deadbeat beats the paper's gains
    assert {p.name for p in tmp_path.iterdir()} >= {"transfer.json", "transfer.md", "transfer.png"}
    assert (tmp_path / "transfer.md").read_text().count("| random ") == 2


def test_bad_transfer_input_is_one_line(tmp_path, capsys):
    mod = load_recipe("formation_transfer")
    line = one_error_line(mod, ["--formations", "--random", "0", "--out", str(tmp_path / "x")], capsys)
    assert "nothing to test" in line
    line = one_error_line(mod, ["--random-config", '{"n_min": 0}', "--out", str(tmp_path / "x")], capsys)
    assert "RandomFormationConfig.n_min = 0 is outside" in line
    line = one_error_line(mod, ["--random-config", '{"n_max": 40}', "--out", str(tmp_path / "x")], capsys)
    assert "n_max" in line

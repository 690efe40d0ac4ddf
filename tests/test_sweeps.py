"""The sweep runner: grids expand to runs, runs are Ray tasks in their own folders, nothing is redone."""
import json

import pytest

from hhypidrl.sweeps import Run, grid, read_result, run_study

pytest.importorskip("ray")


def _square(params, run_dir):
    """A tiny task: counts its executions in its folder, fails when asked to."""
    calls = run_dir / "calls.txt"
    calls.write_text(str(int(calls.read_text()) + 1 if calls.exists() else 1))
    if params.get("fail"):
        raise RuntimeError("asked to fail")
    return {"value": params["x"] ** 2 + params["offset"]}


def test_grid_expands_the_product_with_names_and_merged_overrides():
    runs = grid([("a", {"x": 1}), ("b", {"x": 2})], [("s0", {"seed": 0}), ("s1", {"seed": 1, "x": 9})])
    assert [r.name for r in runs] == ["a_s0", "a_s1", "b_s0", "b_s1"]
    assert runs[1].params == {"x": 9, "seed": 1} and runs[2].params == {"x": 2, "seed": 0}


def test_duplicate_names_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="unique"):
        run_study(tmp_path, [Run("a"), Run("a")], _square)


def test_two_run_study_on_local_ray_resumes_without_redoing(tmp_path):
    runs = grid([("x2", {"x": 2}), ("x3", {"x": 3})], [("o1", {"offset": 1})])
    broken = runs + [Run("bad", {"x": 0, "offset": 0, "fail": True})]
    out = run_study(tmp_path, broken, _square, num_cpus=1)
    assert out.results == {"x2_o1": {"value": 5}, "x3_o1": {"value": 10}} and out.skipped == []
    assert list(out.failed) == ["bad"] and "asked to fail" in (tmp_path / "bad" / "error.txt").read_text()
    assert read_result(tmp_path / "x3_o1") == {"value": 10} and read_result(tmp_path / "bad") is None
    assert [r["name"] for r in json.loads((tmp_path / "study.json").read_text())["runs"]] == ["x2_o1", "x3_o1", "bad"]
    again = run_study(tmp_path, runs, _square, num_cpus=1)
    assert again.results == out.results and again.skipped == ["x2_o1", "x3_o1"] and not again.failed
    assert all((tmp_path / r.name / "calls.txt").read_text() == "1" for r in runs)

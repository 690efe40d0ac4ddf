"""``--leader formation-aware``: each recipe picks the leader shipped for its formation and runs it under the
limit it was trained with; a formation without a shipped leader is one clear error. No training here: the
assets are small policy files written into a temporary assets folder."""
from pathlib import Path

import pytest
from _recipes import load_recipe as _recipe

from hhypidrl.agents import leader as leader_mod
from hhypidrl.agents.leader import (LEADER_KINDS, leader_feasibility, leader_policy_state, load_leader_env_config,
                                    make_leader_policy)
from hhypidrl.agents.escape import EdgeEscape
from hhypidrl.agents.sac import make_actor
from hhypidrl.checkpoints import CheckpointError, save_checkpoint
from hhypidrl.config import FeasibilityConfig, FormationConfig, LeaderEnvConfig
from hhypidrl.observations import leader_obs_dim


KAPPA = {"triangle": 0.8, "line": 0.7}          # distinct per formation, and not the default 0.9


def _write_leader(path: Path, formation: str, kappa: float, observe: bool = True) -> None:
    feas = FeasibilityConfig(enabled=True, kappa=kappa, formation=FormationConfig(name=formation), observe=observe)
    actor = make_actor(leader_obs_dim(feas), 2, 16)
    state = leader_policy_state(actor, hidden=16, env_config=LeaderEnvConfig(feasibility=feas),
                                meta={"formation": formation})
    save_checkpoint(state, path, "leader")


@pytest.fixture
def assets(tmp_path, monkeypatch):
    """A temporary assets folder with the paper leader and formation-aware leaders for triangle and line."""
    folder = tmp_path / "assets"
    folder.mkdir()
    (folder / "leader.pt").write_bytes(leader_mod.SHIPPED_LEADER.read_bytes())
    for formation, kappa in KAPPA.items():
        _write_leader(folder / f"leader_{formation}.pt", formation, kappa)
    monkeypatch.setattr(leader_mod, "ASSETS", folder)
    monkeypatch.setattr(leader_mod, "SHIPPED_LEADER", folder / "leader.pt")
    return folder


def test_formation_aware_kind_picks_the_formations_asset_and_its_limit(assets):
    assert "formation-aware" in LEADER_KINDS
    for formation, kappa in KAPPA.items():
        assert leader_mod.leader_checkpoint_path("formation-aware", formation=formation) == \
            assets / f"leader_{formation}.pt"
        feas = leader_feasibility("formation-aware", formation=formation)
        assert feas.enabled and feas.kappa == kappa and feas.formation.name == formation and feas.observe
        policy = make_leader_policy("formation-aware", formation=formation)
        assert policy.module[0].module[0][0].in_features == 11           # sees [phi, phi_lo, phi_hi]
    assert not leader_feasibility("shipped").enabled and not leader_feasibility("pursuit", formation="line").enabled
    assert make_leader_policy("shipped").module[0].module[0][0].in_features == 8


def test_missing_asset_is_a_clear_error(assets):
    with pytest.raises(CheckpointError, match=r"no formation-aware leader is shipped for formation 'square' "
                                              r"\(shipped for: line, triangle\).*--formation square"):
        make_leader_policy("formation-aware", formation="square")
    with pytest.raises(ValueError, match="needs the formation"):
        leader_feasibility("formation-aware")
    with pytest.raises(ValueError, match="unknown leader"):
        make_leader_policy("fast")


def test_evaluate_followers_runs_the_formation_leader_under_its_limit(assets):
    evaluate_followers = _recipe("evaluate_followers")
    for formation, kappa in KAPPA.items():
        out = evaluate_followers.main(["--leader", "formation-aware", "--formation", formation, "--episodes", "2",
                                       "--ff-source", "intent", "--no-figures"])
        feas = out["config"]["feasibility"]
        assert feas["enabled"] and feas["kappa"] == kappa and feas["formation"]["name"] == formation
        assert feas["observe"] and out["leader"] == "formation-aware"


CUSTOM = '{"offsets": [[-2, 2], [-2, -2], [-4, 0]]}'


@pytest.mark.parametrize("formation, label, offsets", [
    ("square", "square", ()), (CUSTOM, "custom", ((-2.0, 2.0), (-2.0, -2.0), (-4.0, 0.0)))])
def test_evaluate_followers_takes_any_formation_behind_the_triangles_leader(assets, capsys, formation, label,
                                                                            offsets):
    """A formation with no shipped leader (a name without one, or the JSON form of ``FormationConfig.from_arg``):
    the triangle's leader under that formation's own limit, said in one line; the JSON keeps its keys."""
    out = _recipe("evaluate_followers").main(["--leader", "formation-aware", "--formation", formation,
                                              "--episodes", "2", "--no-figures", "--paired",
                                              "--controller", "pd"])
    said = [line for line in capsys.readouterr().out.splitlines() if line.startswith("no formation-aware leader")]
    assert len(said) == 1 and "leader_triangle.pt" in said[0] and "own limit" in said[0]
    feas = out["config"]["feasibility"]
    assert feas["enabled"] and feas["kappa"] == KAPPA["triangle"] and feas["observe"]       # the leader's margin
    assert feas["formation"] == out["config"]["formation"]                                  # this formation's slots
    assert out["config"]["formation"]["offsets"] == offsets and out["formation"] == label
    assert {"avg_pos_err", "success_rate", "paired_vs_ff_pd", "ff_pd"} <= set(out)


def test_evaluate_leader_leader_and_formation_flags(assets):
    evaluate_leader = _recipe("evaluate_leader")
    out = evaluate_leader.main(["--leader", "formation-aware", "--formation", "line", "--episodes", "2",
                                "--device", "cpu"])
    assert out["checkpoint"] == str(assets / "leader_line.pt")
    assert out["feasibility"]["kappa"] == KAPPA["line"] and out["formation"] == "line"
    out = evaluate_leader.main(["--leader", "paper", "--formation", "triangle", "--kappa", "0.6", "--episodes", "2",
                                "--device", "cpu"])
    assert out["checkpoint"] == str(assets / "leader.pt") and out["formation"] == "triangle"
    assert out["feasibility"]["enabled"] and out["feasibility"]["kappa"] == 0.6 and not out["feasibility"]["observe"]
    out = evaluate_leader.main(["--checkpoint", str(assets / "leader_triangle.pt"), "--episodes", "2",
                                "--device", "cpu"])                                 # a file's own limit
    assert out["feasibility"]["kappa"] == KAPPA["triangle"] and out["formation"] == "triangle"
    out = evaluate_leader.main(["--episodes", "2", "--device", "cpu"])                 # the paper's setting
    assert out["formation"] is None and not out["feasibility"]["enabled"] and out["edge_starts"] == 0
    edge = evaluate_leader.main(["--episodes", "2", "--device", "cpu", "--edge-starts", "1"])   # other, harder starts
    assert edge["edge_starts"] == 1 and edge["avg_reward"] != out["avg_reward"]
    shipped_a3 = Path(leader_mod.__file__).parents[1] / "assets" / "leader_triangle_a3.pt"
    esc = evaluate_leader.main(["--checkpoint", str(shipped_a3), "--escape", "--episodes", "2", "--device", "cpu"])
    assert esc["escape"] and esc["feasibility"]["accel_axis_fallback"] and not out["escape"]
    assert esc["escape_zone"] == 2.6 and out["escape_zone"] is None
    zones, real_escape = [], evaluate_leader.with_edge_escape
    evaluate_leader.with_edge_escape = lambda *a: zones.append(a[-1].zone) or real_escape(*a)
    wide = evaluate_leader.main(["--checkpoint", str(shipped_a3), "--escape", "--escape-zone", "3.6", "--episodes", "2",
                                 "--device", "cpu", "--edge-starts", "1"])
    assert wide["escape_zone"] == 3.6 and zones == [3.6]                       # the escape built acts within 3.6 m
    own = evaluate_leader.main(["--checkpoint", str(shipped_a3), "--episodes", "2", "--device", "cpu"])
    harder = evaluate_leader.main(["--leader", "formation-aware", "--checkpoint", str(shipped_a3), "--formation",
                                   "triangle", "--follower-accel", "2", "--episodes", "2", "--device", "cpu"])
    assert own["feasibility"]["follower_max_accel"] == 3 and harder["feasibility"]["follower_max_accel"] == 2
    assert {k: v for k, v in harder["feasibility"].items() if k != "follower_max_accel"} == \
        {k: v for k, v in own["feasibility"].items() if k != "follower_max_accel"}      # the a_f = 3 leader under 2
    behind = _recipe("evaluate_followers").main(["--leader", "formation-aware", "--leader-checkpoint", str(shipped_a3),
                                                  "--formation", "triangle", "--follower-accel", "2", "--episodes", "2",
                                                  "--no-figures"])       # the followers' limit and the leader's agree
    assert behind["config"]["feasibility"]["follower_max_accel"] == 2 and behind["config"]["follower"]["max_accel"] == 2
    tb, seen = _recipe("tracking_bound"), []                       # the floor behind the same leader, planning for 2
    real = tb.make_formation_env
    tb.make_formation_env = lambda cfg, **kw: seen.append((cfg.feasibility, kw["leader_policy"])) or real(cfg, **kw)
    (row,) = tb.main(["--leader", "formation-aware", "--leader-checkpoint", str(shipped_a3), "--leader-escape",
                      "--formations", "triangle", "--follower-accel", "2", "--episodes", "2", "--iters", "5",
                      "--authority", "1", "--plan-iters", "0"])
    assert row["leader_checkpoint"] == str(shipped_a3) and row["leader_escape"]
    assert row["feasibility"] == {**harder["feasibility"], "accel_axis_fallback": True}
    assert seen and all(f.follower_max_accel == 2 and isinstance(pol, EdgeEscape) for f, pol in seen)
    with pytest.raises(SystemExit):
        evaluate_leader.main(["--leader", "formation-aware", "--episodes", "2"])        # no --formation
    with pytest.raises(CheckpointError, match="formation 'square'"):
        evaluate_leader.main(["--leader", "formation-aware", "--formation", "square", "--episodes", "2"])


def test_baselines_and_tracking_bound_apply_the_formation_leaders_limit(assets, tmp_path):
    fb, seen = _recipe("formation_baselines"), []
    env_class = fb.FormationEnv
    fb.FormationEnv = lambda cfg, **kw: seen.append(cfg.feasibility) or env_class(cfg, **kw)
    rows = fb.main(["--leaders", "formation-aware", "--formations", "line", "--controllers", "ff+pd",
                    "--episodes", "2", "--out", str(tmp_path / "b")])
    assert rows[0]["leader"] == "formation-aware" and len(rows) == 1
    assert seen and all(f.enabled and f.kappa == KAPPA["line"] and f.formation.name == "line" for f in seen)
    tb, seen = _recipe("tracking_bound"), []
    real = tb.make_formation_env
    tb.make_formation_env = lambda cfg, **kw: seen.append(cfg.feasibility) or real(cfg, **kw)
    rows = tb.main(["--leader", "formation-aware", "--formations", "triangle", "--episodes", "2", "--iters", "5",
                    "--authority", "1", "--plan-iters", "0"])
    assert rows[0]["feasibility"]["kappa"] == KAPPA["triangle"]
    assert seen and all(f.enabled and f.kappa == KAPPA["triangle"] and f.formation.name == "triangle" for f in seen)


@pytest.mark.parametrize("formation, accel", [("triangle", None), ("line", None), ("triangle", 3.0), ("line", 3.0),
                                             ("triangle", 2.0), ("line", 2.0)])
def test_shipped_formation_aware_leaders_carry_their_formations_limit(formation, accel):
    """``--formation F [--follower-accel A]`` picks ``leader_F[_aA].pt``, whose env config carries F's slots, A and
    the observed limit (11 inputs, 15 with an acceleration limit)."""
    path = leader_mod.formation_aware_leader_path(formation, accel)
    assert path.name == f"leader_{formation}" + ("" if accel is None else f"_a{accel:g}") + ".pt"
    feas = load_leader_env_config(path).feasibility
    assert feas.enabled and feas.formation.name == formation and feas.observe
    assert feas.follower_max_accel == (accel or 0.0)
    assert make_leader_policy("formation-aware", formation=formation, follower_accel=accel
                              ).module[0].module[0][0].in_features == (11 if accel is None else 15)


def test_a_follower_acceleration_with_no_shipped_leader_lists_those_shipped():
    with pytest.raises(CheckpointError, match=r"triangle' and a follower acceleration of 5 m/s\^2 \(shipped for: "
                                              r".*line_a2.*triangle_a2.*\)"):
        leader_mod.formation_aware_leader_path("triangle", 5.0)


@pytest.mark.parametrize("formation", ["triangle", "line"])
def test_formation_aware_hm_drl_picks_its_residual_and_feed_forward(formation, tmp_path):
    """``--leader formation-aware --controller hm-drl`` uses the residual shipped for that formation and leader,
    with the feed-forward and hold it was trained on."""
    from hhypidrl.agents.followers import shipped_followers_path
    mod = _recipe("evaluate_followers")
    assert shipped_followers_path(formation, "formation-aware").name == f"followers_{formation}_fa.pt"
    out = mod.main(["--leader", "formation-aware", "--formation", formation, "--controller", "hm-drl",
                    "--episodes", "2", "--no-figures", "--paired", "--json", str(tmp_path / "e.json")])
    control = out["config"]["control"]
    assert control["ff_source"] == "intent" and control["residual_hold"] == 3 and control["use_rl"]
    assert out["config"]["feasibility"]["enabled"] and out["config"]["feasibility"]["formation"]["name"] == formation
    assert set(out["paired_vs_ff_pd"]) == {"avg_pos_err", "avg_dist_err"}


def test_formation_aware_ff_pd_defaults_to_the_intent_feed_forward():
    """The issue's interface command, ``--leader formation-aware --controller ff+pd`` without ``--ff-source``, runs
    that hierarchy's feed-forward (intent); ``--ff-source backward`` still gives the paper's, and the paper leader
    keeps the paper's by default."""
    ef = _recipe("evaluate_followers")
    base = ["--formation", "line", "--controller", "ff+pd", "--episodes", "3", "--no-figures"]
    fa = ef.main(base + ["--leader", "formation-aware"])
    assert fa["config"]["control"]["ff_source"] == "intent"
    assert ef.main(base + ["--leader", "formation-aware", "--ff-source", "intent"])["avg_pos_err"] == fa["avg_pos_err"]
    assert ef.main(base + ["--leader", "formation-aware", "--ff-source", "backward"])["config"]["control"][
        "ff_source"] == "backward"
    assert ef.main(base + ["--leader", "pursuit"])["config"]["control"]["ff_source"] == "backward"

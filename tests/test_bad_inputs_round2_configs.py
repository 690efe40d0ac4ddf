"""Round 2 of the bad-input audit (runs/audit_round2.json), the config and recipe-flag part: a long inline formation
JSON, an explicitly empty offsets list, slots the world cannot hold, messages that name what the user typed, flags
that silently did nothing or were silently overridden, paired studies over one episode, a folder that is no study,
a minibatch larger than its buffer. Each ends in one clear line naming the flag, field or file, before any work or
file is written (harness as in tests/test_bad_inputs.py)."""
import shlex
from pathlib import Path

import pytest
from _recipes import load_recipe as _recipe, one_error_line

from hhypidrl import cli
from hhypidrl.agents.followers import shipped_followers_path
from hhypidrl.agents.leader import SHIPPED_LEADER
from hhypidrl.config import (ConfigError, FeasibilityConfig, FollowerConfig, FormationConfig, FormationEnvConfig,
                             LeaderEnvConfig, LeaderSACConfig, WorldConfig)
from hhypidrl.config.base import with_overrides
from hhypidrl.config.follower_sac import FollowerSACConfig
from hhypidrl.formations import formation_offsets, validate_offsets

TINY_LEADER = ("--no-progress --test-episodes 2 --set max_frames=64 eval_every_frames=64 eval_episodes=2 "
               "init_random_frames=32 num_envs=4 frames_per_batch=32 hidden=16 max_minutes=0")
TINY_FOLLOWERS = ("--no-progress --test-episodes 2 --set max_frames=64 eval_every_frames=64 eval_episodes=2 "
                  "num_envs=4 frames_per_batch=32 hidden=16 buffer_size=1000 batch_size=16 critic_warmup_updates=1 "
                  "--run-dir {tmp}/run")
# 40 slots (> 255 characters of JSON, longer than a file name may be); the first two coincide
GRID = [[-x, y] for x in range(1, 9) for y in range(-2, 3)]
LONG_DUPLICATE = '{"offsets": ' + str([GRID[0]] + GRID[:-1]).replace(" ", "") + "}"
LONG_VALID = '{"offsets": ' + str(GRID).replace(" ", "") + "}"


def _braced(text: str) -> str:
    """``text`` inside an argv template (``str.format`` fills ``{tmp}`` and the other file names)."""
    return text.replace("{", "{{").replace("}", "}}")


@pytest.fixture
def files(tmp_path):
    run = tmp_path / "leader_run"                     # a training run folder (config.json), not a study
    run.mkdir()
    (run / "config.json").write_text("{}")
    (tmp_path / "empty_study").mkdir()
    followers = shipped_followers_path()
    return {"tmp": str(tmp_path), "run": str(run), "nostudy": str(tmp_path / "empty_study"),
            "followers": str(followers), "followers_again": str(followers.parent / ".." / followers.parent.name /
                                                              followers.name),
            "leader": str(SHIPPED_LEADER)}


CLI = [
    # G: text starting with { is JSON, never a file name (a long one raised OSError: File name too long)
    ("sac_leader", f"--formation '{_braced(LONG_DUPLICATE)}' {TINY_LEADER} buffer_size=1000 batch_size=16 --run-dir "
                   "{tmp}/run", "formation slots 0 and 1 are 0.000 m apart"),
    ("evaluate_followers", f"--controller hm-drl --formation '{_braced(LONG_VALID)}'", "has 40"),
    ("sac_leader", f"--formation '{{{{\"spacing\":1000}}}}' {TINY_LEADER} buffer_size=1000 batch_size=16 --run-dir "
                   "{tmp}/run", "FormationConfig.spacing = 1000 puts slot 0"),
    ("sac_followers_per", f"--env-set leader.max_speed=1e-300 {TINY_FOLLOWERS}",
     "LeaderConfig.max_speed = 1e-300 is outside the allowed range [0.001"),
    ("evaluate_followers", "--max-speed 1e-5 --episodes 2", "--max-speed: must be"),
    # H: an explicitly empty offsets list is an error, not the named triangle
    ("evaluate_followers", "--formation '{{\"offsets\": []}}' --episodes 2 --no-figures",
     "argument --formation: FormationConfig.offsets is empty"),
    ("sac_leader", f"--formation '{{{{\"offsets\":[]}}}}' {TINY_LEADER} buffer_size=1000 batch_size=16 --run-dir "
                   "{tmp}/run", "FormationConfig.offsets is empty"),
    ("sac_followers_per", f"--env-set formation.offsets=[] {TINY_FOLLOWERS}", "FormationConfig.offsets is empty"),
    # I: slots the world cannot hold
    ("evaluate_followers", "--formation '{{\"spacing\": 1000}}' --episodes 2 --no-figures",
     "FormationConfig.spacing = 1000 puts slot 0"),
    ("sac_followers_per", f"--env-set formation.spacing=20 {TINY_FOLLOWERS}", "FormationConfig.spacing = 20"),
    # J: the messages name what the user typed
    ("sac_followers_per", f"--env-set follower.collide_leader=100 {TINY_FOLLOWERS}", "FollowerConfig.collide_leader"),
    ("sac_followers_per", f"--env-set follower.radius=5 {TINY_FOLLOWERS}", "2 x FollowerConfig.radius = 10.0 m"),
    ("sac_followers_per", f"--env-set control.kp.gain=1 {TINY_FOLLOWERS}", "(in override 'control.kp.gain')"),
    ("evaluate_leader", "--checkpoint ''", "argument --checkpoint: is empty"),
    ("evaluate_followers", "--controller hm-drl --followers ''", "argument --followers: is empty"),
    ("evaluate_followers", "--leader-checkpoint ''", "argument --leader-checkpoint: is empty"),
    # K: flags that did nothing or were silently overridden
    ("evaluate_followers", "--gives-way steering --episodes 2 --no-figures", "--gives-way says what yields"),
    ("evaluate_followers", "--episodes 2 --no-figures --out {tmp}/figs", "--out is the folder of the figure"),
    ("evaluate_followers", "--leader pursuit --leader-checkpoint {leader} --episodes 2 --no-figures",
     "--leader-checkpoint is the policy of a learned leader; --leader pursuit is scripted"),
    ("evaluate_followers", "--leader pursuit-slow --leader-checkpoint {leader} --episodes 2 --no-figures",
     "--leader pursuit-slow is scripted"),
    ("evaluate_followers", "--paired --controller ff+pd --episodes 2 --no-figures", "would be paired with itself"),
    ("compare_hierarchies", "--link-residual triangle:{followers} --formations triangle --conditions nominal "
                            "--episodes 2 --out {tmp}/o", "which only --link adds: give --link"),
    ("compare_hierarchies", "--link --link-residual line:{followers} --formations triangle --conditions nominal "
                            "--episodes 2 --out {tmp}/o", "--link-residual line:"),
    ("compare_hierarchies", "--disturbed-residual line:{followers} --formations triangle --conditions disturbed "
                            "--episodes 2 --out {tmp}/o", "line is not in --formations (triangle)"),
    ("compare_hierarchies", "--disturbed-residual hexagon:{followers} --formations triangle --conditions nominal "
                            "--episodes 2 --out {tmp}/o", "--disturbed-residual hexagon:"),
    ("compare_hierarchies", "--disturbed-residual triangle:{followers} --formations triangle --conditions nominal "
                            "--episodes 2 --out {tmp}/o", "--disturbed-residual is the formation-aware residual of "
                                                          "the disturbed condition"),
    ("compare_hierarchies", "--disturbed-residual triangle:{followers} --disturbed-residual triangle:{followers} "
                            "--formations triangle --conditions disturbed --episodes 2 --out {tmp}/o",
     "--disturbed-residual gives formation triangle twice"),
    ("compare_hierarchies", "--conditions-only --episodes 2 --out {tmp}/o", "--conditions-only skips"),
    ("sac_followers_per", f"--follower-accel 3 --feedback sqrt --env-set control.feedback=pd {TINY_FOLLOWERS}",
     "--env-set control.feedback=pd contradicts --feedback sqrt"),
    ("sac_followers_per", f"--formation line --env-set formation.name=triangle {TINY_FOLLOWERS}",
     "--env-set formation.name=triangle contradicts --formation line"),
    ("sac_followers_per", f"--formation line --env-set formation.offsets=[[-2,0],[-4,1],[-4,-1]] {TINY_FOLLOWERS}",
     "contradicts --formation line"),
    ("sac_followers_per", f"--env-set control.use_rl=false {TINY_FOLLOWERS}", "ControlConfig.use_rl = False"),
    ("sac_followers_per", f"--env-set control.a_scaling=0 {TINY_FOLLOWERS}", "ControlConfig.a_scaling = 0"),
    ("disturbance_parts", "--out {tmp}/o --formations triangle --controllers ff+pd --episodes 2 --leader-plan",
     "--leader-plan broadcasts"),
    ("ablation", "--report-only --study {run} --out {tmp}/rep --address auto", "--address is the Ray cluster"),
    # L: paired studies need two episodes; seed_study takes each checkpoint once
    ("compare_hierarchies", "--episodes 1 --formations triangle --conditions nominal --out {tmp}/o",
     "--episodes must be >= 2"),
    ("seed_study", "--out {tmp}/o --followers {followers} --leader shipped --episodes 1", "--episodes must be >= 2"),
    ("seed_study", "--out {tmp}/o --followers {followers} {followers} --leader shipped --episodes 2",
     "--followers gives"),
    ("seed_study", "--out {tmp}/o --followers {followers} {followers_again} --leader shipped --episodes 2",
     "twice (as"),
    ("seed_study", "--out {tmp}/o --followers '' --episodes 2", "argument --followers: is empty"),
    # M: --report-only on a folder that is no study; --formations checked at parse time
    ("ablation", "--report-only --study {run} --out {tmp}/rep", "--study"),
    ("ablation", "--report-only --study {nostudy} --out {tmp}/rep", "holds none of this study's"),
    ("ablation", "--report-only --study {run} --formations hexagon --out {tmp}/rep",
     "argument --formations: invalid choice: 'hexagon'"),
    # N: a minibatch larger than the replay buffer
    ("sac_leader", f"{TINY_LEADER} buffer_size=8 batch_size=256 --run-dir {{tmp}}/run",
     "LeaderSACConfig.batch_size = 256 must be <= LeaderSACConfig.buffer_size = 8"),
    ("sac_followers_per", TINY_FOLLOWERS.replace("buffer_size=1000", "buffer_size=8"),
     "FollowerSACConfig.batch_size = 16 must be <= FollowerSACConfig.buffer_size = 8"),
]


@pytest.mark.parametrize("recipe, argv, needle", CLI, ids=[f"{r}:{a[:80]}" for r, a, _ in CLI])
def test_cli_bad_input_gives_one_clear_line_before_any_output(files, capsys, recipe, argv, needle):
    line = one_error_line(_recipe(recipe), shlex.split(argv.format(**files)), capsys, cli.EXIT_BAD_INPUT)
    assert needle in line, line
    tmp = Path(files["tmp"])
    assert not (tmp / "run").exists() and not (tmp / "o").exists() and not (tmp / "rep").exists()


def test_formation_from_arg_reads_long_json_and_a_json_file(tmp_path):
    """G: a JSON object longer than a file name may be, and a file holding one, are both read."""
    assert len(FormationConfig.from_arg(LONG_VALID).offsets) == 40
    path = tmp_path / "formation.json"
    path.write_text('{"offsets": [[-2, 0], [-4, 1]]}')
    assert FormationConfig.from_arg(str(path)).offsets == ((-2, 0), (-4, 1))
    with pytest.raises(ConfigError, match="is neither a name"):
        FormationConfig.from_arg("x" * 300)                    # no such file, no JSON: one line, not OSError


def test_empty_offsets_refused_where_given_but_saved_configs_still_load():
    """H: ``FormationConfig.offsets`` given empty (the command line, ``--env-set``) is an error naming the field; a
    saved config (``to_dict`` -> ``from_dict``, as every shipped checkpoint stores it) keeps ``[]`` = the name."""
    with pytest.raises(ConfigError, match=r"FormationConfig.offsets is empty"):
        FormationConfig.from_arg('{"offsets": []}')
    with pytest.raises(ConfigError, match=r"FormationConfig.offsets is empty"):
        with_overrides(FormationEnvConfig(), {"formation.offsets": []})
    saved = FormationEnvConfig(formation=FormationConfig(name="line")).to_dict()
    assert saved["formation"]["offsets"] == ()
    again = FormationEnvConfig.from_dict({**saved, "formation": {**saved["formation"], "offsets": []}})
    assert again.formation.name == "line" and again.formation.offsets == ()
    shipped = load_leader_env(SHIPPED_LEADER.parent / "leader_triangle.pt")
    assert shipped.feasibility.enabled and shipped.feasibility.formation.offsets == ()
    assert FeasibilityConfig().formation.offsets == () and FormationConfig().offsets == ()   # the default: the name


def load_leader_env(path) -> LeaderEnvConfig:
    from hhypidrl.agents.leader import load_leader_env_config
    return load_leader_env_config(path)


@pytest.mark.parametrize("name", ["triangle", "line", "square", "rectangle", "v", "wedge", "diamond"])
def test_every_named_formation_fits_the_default_world_and_ten_times_it_does_not(name):
    """I: the rule (every slot closer to the leader than half the world's diagonal, 14.1 m in the default 20 x 20 m
    world) keeps every named formation at its default spacing (slots at most 6 m away); ten times as large, none."""
    cfg = FormationEnvConfig(formation=FormationConfig(name=name))
    assert formation_offsets(cfg.formation).norm(dim=-1).max() <= 6.0 + 1e-6
    with pytest.raises(ConfigError, match=f"FormationConfig.spacing = 20 puts slot .* of the {name}"):
        FormationEnvConfig(formation=FormationConfig(name=name, spacing=20.0))


@pytest.mark.parametrize("make, needle", [
    (lambda: FormationEnvConfig(formation=FormationConfig(spacing=1000.0)), "FormationConfig.spacing = 1000 puts"),
    (lambda: FormationEnvConfig(formation=FormationConfig(name="line", spacing=5.0)), "FormationConfig.spacing = 5"),
    (lambda: FormationEnvConfig(formation=FormationConfig(offsets=((-2.0, 0.0), (-15.0, 0.0)))),
     "FormationConfig.offsets[1] = (-15, 0) is 15 m from the leader"),
    (lambda: FormationEnvConfig(world=WorldConfig(width=16.0, height=16.0),
                                formation=FormationConfig(name="line", spacing=4.0)), "16 x 16 m world (11.3 m)"),
    (lambda: with_overrides(FormationEnvConfig(), {"formation.spacing": 50}), "FormationConfig.spacing = 50"),
])
def test_slots_beyond_the_world_are_refused(make, needle):
    with pytest.raises(ConfigError) as err:
        make()
    assert needle in str(err.value) and "half the diagonal" in str(err.value) and "\n" not in str(err.value)


def test_the_bound_is_half_the_diagonal():
    cfg = FormationEnvConfig(formation=FormationConfig(offsets=((-2.0, 0.0), (-14.0, 0.0))))   # 14 < 14.14 m
    assert cfg.formation.offsets[1] == (-14.0, 0.0)
    with pytest.raises(ConfigError, match=r"FormationConfig.offsets\[1\] = \(-10, -10.2\)"):
        FormationEnvConfig(formation=FormationConfig(offsets=((-2.0, 0.0), (-10.0, -10.2))))  # 14.28 m


@pytest.mark.parametrize("follower, needle", [
    (FollowerConfig(collide_leader=100.0), "collision distance FollowerConfig.collide_leader = 100.0 m"),
    (FollowerConfig(radius=5.0), "closer than two follower radii (2 x FollowerConfig.radius = 10.0 m)"),
])
def test_validate_offsets_names_the_follower_field(follower, needle):
    """J: the formation is fine; the follower field the user changed makes it invalid, and the message says so."""
    with pytest.raises(ConfigError) as err:
        validate_offsets(formation_offsets(FormationConfig()).tolist(), follower)
    assert needle in str(err.value)


def test_with_overrides_names_the_whole_dotted_key():
    """J: ``control.kp.gain``, not ``kp.gain``."""
    with pytest.raises(ConfigError) as err:
        with_overrides(FormationEnvConfig(), {"control.kp.gain": 1})
    assert str(err.value) == "ControlConfig has no nested config 'kp' (in override 'control.kp.gain')"
    with pytest.raises(ConfigError, match=r"\(in override 'feasibility.formation.spacing.x'\)"):
        with_overrides(FormationEnvConfig(), {"feasibility.formation.spacing.x": 1})


def test_overrides_valid_only_together_apply_in_either_order():
    """A config is validated once with all its overrides: the preview law needs a follower acceleration and a
    deterministic leader, and each alone is refused."""
    pairs = {"control.preview_horizon": 10, "follower.max_accel": 2.0, "leader_deterministic": True}
    for order in (list(pairs), list(reversed(pairs))):
        cfg = with_overrides(FormationEnvConfig(leader_deterministic=False), {k: pairs[k] for k in order})
        assert (cfg.control.preview_horizon, cfg.follower.max_accel, cfg.leader_deterministic) == (10, 2.0, True)
    with pytest.raises(ConfigError, match="deterministic"):
        with_overrides(FormationEnvConfig(leader_deterministic=False),
                       {"control.preview_horizon": 10, "follower.max_accel": 2.0})
    with pytest.raises(ConfigError, match="given whole and by its fields"):
        with_overrides(FormationEnvConfig(), {"control": {}, "control.kp": 1.0})
    with pytest.raises(ConfigError, match=r"must be a bool, got 'True' \(overrides take JSON: true / false\)"):
        with_overrides(FormationEnvConfig(), {"leader_deterministic": "True"})


def test_input_path_type():
    """J: a file a recipe reads must be named; what it holds is its loader's to check."""
    import argparse
    with pytest.raises(argparse.ArgumentTypeError, match="is empty; give a file"):
        cli.input_path("  ")
    assert cli.input_path("runs/x/best.pt") == Path("runs/x/best.pt")


def test_env_set_agreeing_with_a_flag_is_kept():
    """K: an --env-set that says what the flag says contradicts nothing."""
    import argparse
    mod = _recipe("sac_followers_per")
    args = mod.parse_args(["--feedback", "pd", "--formation", "line", "--env-set", "control.feedback=pd",
                           "formation.name=line", "control.kp=4"])
    base = FormationEnvConfig(formation=FormationConfig(name="line"))
    overrides = {"control.feedback": "pd", "formation.name": "line", "control.kp": 4}
    mod.refuse_env_set_conflicts(args, base, with_overrides(base, overrides), overrides)
    with pytest.raises(ConfigError, match="--env-set control.feedback=sqrt contradicts --feedback pd"):
        bad = {"control.law_accel": 3.0, "control.feedback": "sqrt"}
        args = argparse.Namespace(**{**vars(args), "env_set": ["control.law_accel=3", "control.feedback=sqrt"]})
        mod.refuse_env_set_conflicts(args, base, with_overrides(base, bad), bad)


@pytest.mark.parametrize("make, needle", [
    (lambda: LeaderSACConfig(batch_size=512, buffer_size=256), "LeaderSACConfig.batch_size = 512 must be <= "
                                                               "LeaderSACConfig.buffer_size = 256"),
    (lambda: FollowerSACConfig(batch_size=64, buffer_size=32), "FollowerSACConfig.batch_size = 64 must be <= "
                                                               "FollowerSACConfig.buffer_size = 32"),
    (lambda: with_overrides(FollowerSACConfig(), {"buffer_size": 100}), "FollowerSACConfig.buffer_size = 100"),
])
def test_batch_larger_than_the_buffer_is_refused(make, needle):
    """N: every minibatch is drawn from the buffer; equal sizes are fine."""
    with pytest.raises(ConfigError) as err:
        make()
    assert needle in str(err.value)
    assert LeaderSACConfig(batch_size=256, buffer_size=256).batch_size == 256

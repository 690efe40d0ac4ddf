"""The formation-general residual (issue 21): a formation per world, every follower as one row, one shared policy."""
import json

import pytest
import torch
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type

from _recipes import check_warmup_evaluations_skipped, load_recipe

from hhypidrl.agents.followers import load_follower_policy
from hhypidrl.agents.general import SharedFollowerPolicy, SharedResidual, shared_policy_state
from hhypidrl.agents.leader import (formation_aware_leader_for, formation_aware_leader_path, load_leader_env_config,
                                    make_leader_policy)
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.checkpoints import save_checkpoint
from hhypidrl.config import ConfigError, ControlConfig, FormationConfig, FormationEnvConfig
from hhypidrl.config.follower_sac import GeneralFollowerSACConfig
from hhypidrl.envs import make_formation_env
from hhypidrl.envs.follower_rows import FollowerRows
from hhypidrl.formation_sampler import formation_pool, random_formation
from hhypidrl.formations import desired_positions
from hhypidrl.geometry import rotate

F = "followers"


def _aware_config(formation: FormationConfig | None = None) -> tuple[FormationEnvConfig, object]:
    """The formation-aware hierarchy's env (the triangle's leader and limit) and that leader."""
    path, feasibility, _ = formation_aware_leader_for(FormationConfig(name="triangle"))
    cfg = FormationEnvConfig(feasibility=feasibility if formation is None else feasibility.replace(formation=formation),
                             control=ControlConfig(ff_source="intent"))
    return (cfg if formation is None else cfg.replace(formation=formation),
            make_leader_policy("formation-aware", path, formation="triangle"))


def test_formation_pool_is_seeded_of_fixed_n_and_not_held_out():
    pool = formation_pool(4, 6)
    assert pool.shape == (6, 4, 2) and pool.dtype == torch.float32
    torch.testing.assert_close(pool, formation_pool(4, 6), rtol=0, atol=0)
    held_out = {tuple(map(tuple, random_formation(k, "held-out").offsets)) for k in range(200)}
    assert not {tuple(map(tuple, p.tolist())) for p in formation_pool(4, 50)} & held_out


@pytest.mark.parametrize("n", [2, 5])
def test_each_world_rides_its_own_formation(n):
    """Every world's slots are one of the pool's formations, its desired positions are ``p_L + R(theta) r`` of its own
    slots, and a world reset alone draws its formation anew while the others keep theirs."""
    pool = formation_pool(n, 5)
    env = make_formation_env(FormationEnvConfig(), num_envs=16, seed=3, leader_policy=PursuitLeader(),
                             observation="general", formation_pool=pool)
    check_env_specs(env, seed=0)
    td = env.reset()
    slots = td[F, "slot"]
    match = (slots.unsqueeze(1) - pool.unsqueeze(0)).abs().amax((-1, -2)) == 0       # [B, P]
    assert match.sum(-1).eq(1).all() and len(set(match.float().argmax(-1).tolist())) > 1
    pose = td["leader_pose"]
    expected = pose[:, None, :2] + rotate(slots, pose[:, 2:3])
    torch.testing.assert_close(td[F, "desired_position"], expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(td[F, "observation"][..., :2], slots / FormationEnvConfig().formation.r_norm)
    mask = torch.zeros(16, 1, dtype=torch.bool)
    mask[:8] = True
    again = env.reset(td.clone().set("_reset", mask).set((F, "_reset"), mask.unsqueeze(-1).expand(16, n, 1).clone()))
    torch.testing.assert_close(again[F, "slot"][8:], slots[8:], rtol=0, atol=0)
    assert not torch.equal(again[F, "slot"][:8], slots[:8])


def test_a_pooled_world_steps_as_the_env_of_its_formation():
    """Independent path: the state of a pooled world, stepped by an env built for that world's formation alone (its
    own slots and leader limit), gives the same next state as the pooled env does."""
    pool = formation_pool(3, 2)
    base, leader = _aware_config()
    pooled = make_formation_env(base.replace(leader_deterministic=True), num_envs=12, seed=0, leader_policy=leader,
                                observation="general", formation_pool=pool)
    td = pooled.reset()
    for _ in range(5):                                   # away from rest, the leader turning
        td = pooled.rand_step(td)["next"]
    td[F, "action"] = torch.rand(12, 3, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
    nxt = pooled.step(td.clone())["next"]
    for k in range(2):
        rows = (td[F, "slot"] == pool[k]).all(-1).all(-1)
        if not rows.any():
            continue
        formation = FormationConfig(offsets=tuple(map(tuple, pool[k].tolist())))
        cfg, _ = _aware_config(formation)
        alone = make_formation_env(cfg.replace(leader_deterministic=True), num_envs=int(rows.sum()), seed=0,
                                   leader_policy=leader, observation="general")
        state = td[rows].exclude((F, "slot"))
        ref = alone.step(state)["next"]
        for key in ("leader_pose", "leader_speed", (F, "position"), (F, "error"), (F, "reward"), (F, "observation")):
            torch.testing.assert_close(nxt[key][rows], ref[key], atol=1e-5, rtol=1e-5)


def _rows(num_envs=3, ns=(2, 4)):
    envs = [make_formation_env(FormationEnvConfig(), num_envs=num_envs, seed=n, leader_policy=PursuitLeader(),
                               observation="general", formation_pool=formation_pool(n, 4)) for n in ns]
    return FollowerRows(envs)


def test_follower_rows_are_the_followers_of_every_world():
    rows = _rows()
    check_env_specs(rows, seed=0)
    assert rows.batch_size == (3 * 2 + 3 * 4,)
    td = rows.reset()
    obs = torch.cat([s[F, "observation"].reshape(-1, 11) for s in rows._states])
    torch.testing.assert_close(td["observation"], obs, rtol=0, atol=0)
    td["action"] = torch.zeros(18, 2)
    nxt = rows.step(td)["next"]
    rewards = torch.cat([s[F, "reward"].reshape(-1, 1) for s in rows._states])
    torch.testing.assert_close(nxt["reward"], rewards, rtol=0, atol=0)
    # a reset asked for one row resets its whole world, and only it
    before = [s.clone() for s in rows._states]
    mask = torch.zeros(18, 1, dtype=torch.bool)
    mask[7] = True                                       # env 1 (N = 4), world 0
    rows.reset(nxt.clone().set("_reset", mask))
    assert int(rows._states[1]["step_count"][0]) == 0 and int(before[1]["step_count"][0]) == 1
    torch.testing.assert_close(rows._states[1]["step_count"][1:], before[1]["step_count"][1:], rtol=0, atol=0)
    torch.testing.assert_close(rows._states[0][F, "position"], before[0][F, "position"], rtol=0, atol=0)


def test_follower_rows_refuses_envs_of_other_widths():
    paper = make_formation_env(FormationEnvConfig(), num_envs=2, leader_policy=PursuitLeader())
    general = make_formation_env(FormationEnvConfig(), num_envs=2, leader_policy=PursuitLeader(), observation="general")
    with pytest.raises(ValueError, match="one observation width"):
        FollowerRows([paper, general])
    with pytest.raises(ValueError, match="at least one"):
        FollowerRows([])


def test_shared_policy_acts_the_same_for_every_follower_of_every_formation(tmp_path):
    """One set of weights: a follower's residual depends on its observation only (permuting the followers permutes
    the actions), for N = 2 and 6 from the same file, which loads as a SharedFollowerPolicy fitting any formation."""
    learner = SharedResidual(11, hidden=16, batch_size=4, buffer_size=8, actor_init_scale=1.0)
    path = tmp_path / "general.pt"
    save_checkpoint(shared_policy_state(learner, hidden=16, env_config=FormationEnvConfig()), path, "followers")
    policy = load_follower_policy(path)
    assert isinstance(policy, SharedFollowerPolicy) and policy.observation == "general"
    assert policy.mismatch(FormationEnvConfig(formation=FormationConfig(name="square"))) is None
    g = torch.Generator().manual_seed(0)
    for n in (2, 6):
        env = make_formation_env(FormationEnvConfig(), num_envs=3, leader_policy=PursuitLeader(), observation="general",
                                 formation_pool=formation_pool(n, 3))
        td = env.reset()
        td[F, "observation"] = torch.randn(3, n, 11, generator=g)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            a = policy(td.clone())[F, "action"]
            perm = torch.randperm(n, generator=g)
            swapped = td.clone()
            swapped[F, "observation"] = td[F, "observation"][:, perm]
            b = policy(swapped)[F, "action"]
            single = learner.actor(td[F].reshape(-1).select("observation").clone())["action"].view(3, n, 2)
        assert a.shape == (3, n, 2) and a.abs().max() > 0
        torch.testing.assert_close(b, a[:, perm], rtol=1e-6, atol=1e-6)    # GEMM tiles may differ in the last bit by row
        torch.testing.assert_close(a, single, rtol=1e-6, atol=1e-6)


def test_general_training_smoke_writes_a_policy_that_evaluates_anywhere(tmp_path):
    """Seconds of training through the recipe: a run folder with its files, a policy that drives triangle and line
    (200-episode tests are the recipe's; here 4), and a resume that extends the budget."""
    recipe = load_recipe("sac_followers_general")
    run = tmp_path / "g"
    common = ["--run-dir", str(run), "--no-progress", "--test-episodes", "4", "--set", "num_envs=2", "n_max=3",
              "frames_per_batch=40", "eval_every_frames=400", "eval_episodes=2", "validation_random=1", "pool_size=3",
              "critic_warmup_updates=5", "updates_per_batch=2", "batch_size=16", "buffer_size=2000",
              "keep_buffer=true"]
    report = recipe.main([*common, "max_frames=400"])
    for name in ("config.json", "best.pt", "final_eval.json", "figures/validation.png", "checkpoint.json"):
        assert (run / name).exists(), name
    assert report["frames"] == 400 and report["updates"] == 20
    for name in ("triangle", "line"):
        assert report[name]["general"]["episodes"] == 4 and report[name]["general"]["success_rate"] >= 0
    saved = json.loads((run / "final_eval.json").read_text())
    assert set(saved["triangle"]) == {"general", "ff+pd", "paired_vs_ff_pd"}
    again = recipe.main(["--run-dir", str(run), "--resume", "--no-progress", "--test-episodes", "2", "--set",
                         "max_frames=800"])
    assert again["frames"] == 800


def test_the_general_trainer_skips_the_evaluations_of_the_critic_warmup_when_asked(tmp_path):
    """``eval_during_warmup = False`` (inherited from the follower config) holds for the general trainer too: 2
    updates a 40-transition batch and the actor first learns at update 6, so the evaluation due at 80 (4 updates)
    is skipped, and the run that makes it measures the first evaluation's residual again."""
    recipe = load_recipe("sac_followers_general")

    def train(every):
        run = tmp_path / f"g_{every}"
        recipe.main(["--run-dir", str(run), "--no-progress", "--test-episodes", "1", "--set", "num_envs=2",
                     "n_max=3", "frames_per_batch=40", "eval_every_frames=40", "eval_episodes=2",
                     "validation_random=1", "pool_size=3", "critic_warmup_updates=5", "updates_per_batch=2",
                     "batch_size=16", "buffer_size=2000", "max_frames=160", f"eval_during_warmup={str(every).lower()}"])
        return run
    check_warmup_evaluations_skipped(train, "eval/avg_pos_err", [40, 80, 120, 160], [80])


@pytest.mark.parametrize("fields, message", [
    ({"n_min": 4, "n_max": 3}, "n_min = 4 is above n_max = 3"),
    ({"disturbances": ("nominal", "stormy")}, "unknown disturbance preset 'stormy'"),
    ({"disturbances": ("disturbed:1.5",)}, "'disturbed:1.5': the scale after ':' must be a number in \\[0, 1\\]"),
    ({"disturbances": ("disturbed:x",)}, "must be a number in"),
    ({"disturbances": ()}, "at least one preset"),
    ({"frames_per_batch": 100}, "multiple of the rows, num_envs x sum\\(N\\) x presets = 160"),
    ({"pool_size": 0}, "pool_size"),
])
def test_general_config_refuses_bad_fields(fields, message):
    with pytest.raises(ConfigError, match=message):
        GeneralFollowerSACConfig(**fields)


@pytest.mark.parametrize("pool, message", [
    (torch.zeros(2, 3), "must be \\[P, N, 2\\]"),
    (torch.tensor([[[-2.0, 0.0], [-2.0, 0.1]]]), "formation_pool\\[0\\]"),
    (torch.tensor([[[-2.0, 0.0]], [[float("nan"), 0.0]]]), "formation_pool\\[1\\].*finite"),
    (torch.tensor([[[0.1, 0.0]]]), "formation_pool\\[0\\].*from the leader"),
])
def test_formation_pool_refuses_bad_formations(pool, message):
    with pytest.raises(ValueError, match=message):
        make_formation_env(FormationEnvConfig(), num_envs=1, leader_policy=PursuitLeader(), formation_pool=pool)


def test_desired_positions_take_a_formation_per_world():
    pose = torch.tensor([[1.0, 2.0, 0.5], [0.0, 0.0, -1.0]])
    slots = torch.tensor([[[-2.0, 1.0]], [[-3.0, 0.0]]])
    out = desired_positions(pose[:, :2], pose[:, 2], slots)
    for b in range(2):
        torch.testing.assert_close(out[b], desired_positions(pose[b:b + 1, :2], pose[b:b + 1, 2], slots[b])[0])


def test_general_trainer_refuses_a_held_residual_before_the_run_folder(tmp_path):
    from hhypidrl.training.general import GeneralFollowerTrainer
    env = FormationEnvConfig(control=ControlConfig(residual_hold=3))
    with pytest.raises(ConfigError, match="residual_hold = 3"):
        GeneralFollowerTrainer(tmp_path / "r", GeneralFollowerSACConfig(), env)
    assert not (tmp_path / "r").exists()


def test_followers_flag_reads_general_as_the_shipped_file():
    from hhypidrl import cli
    from hhypidrl.agents.general import GENERAL, resolve_general, shipped_general_path
    assert resolve_general(cli.followers_file("general")) == shipped_general_path()
    assert shipped_general_path().name == "followers_general.pt"
    assert shipped_general_path("disturbed").name == "followers_general_disturbed.pt"
    assert shipped_general_path("disturbed").exists()
    assert resolve_general(GENERAL, "disturbed") == shipped_general_path("disturbed")
    assert resolve_general(GENERAL, "harsh") == shipped_general_path()                # none shipped for it
    assert resolve_general(shipped_general_path(), "disturbed") == shipped_general_path()  # a file is a file
    link = "_kalman_plan_dob"
    assert shipped_general_path("disturbed", link).name == "followers_general_disturbed_kalman_plan_dob.pt"
    # on a link stack with none trained for it (none is shipped): the nominal one, never the one trained under the
    # preset without the stack, which leads its slots for a delay the stack already undoes
    assert not shipped_general_path("disturbed", link).exists()
    for disturbance in ("disturbed", "harsh", "nominal"):
        assert resolve_general(GENERAL, disturbance, link) == shipped_general_path()
    assert str(cli.followers_file("runs/x/best.pt")) == "runs/x/best.pt"


def test_scaled_disturbance_scales_every_part():
    from hhypidrl.config import disturbance_preset, scaled_disturbance
    full, half = disturbance_preset("disturbed"), scaled_disturbance("disturbed:0.5")
    for key, value in full.to_dict().items():
        if key != "leader_delay":
            assert getattr(half, key) == pytest.approx(0.5 * value)
    assert half.leader_delay == 1 and scaled_disturbance("harsh:0.5").leader_delay == 2
    assert scaled_disturbance("disturbed:0") == disturbance_preset("nominal")
    assert scaled_disturbance("disturbed") == full


def test_evaluate_followers_runs_the_shipped_general_residual_on_a_users_formation(tmp_path, capsys):
    """The interface of item 4: a JSON formation of 4 followers with no residual or leader of its own, the shipped
    general residual, paired against FF + PD; the JSON keeps the keys of every other evaluation."""
    mod = load_recipe("evaluate_followers")
    out = tmp_path / "g.json"
    summary = mod.main(["--formation", '{"offsets": [[-2, 2], [-2, -2], [-4, 0], [-5, 3]]}', "--leader",
                        "formation-aware", "--controller", "hm-drl", "--followers", "general", "--paired",
                        "--episodes", "4", "--json", str(out)])
    said = capsys.readouterr().out
    assert "no formation-aware leader is shipped for this formation" in said
    saved = json.loads(out.read_text())
    for key in ("avg_pos_err", "success_rate", "paired_vs_ff_pd", "ff_pd"):
        assert key in saved
    assert summary["episodes"] == 4 and saved["paired_vs_ff_pd"]["avg_pos_err"][0] < 0


def test_evaluate_followers_on_the_link_stack_takes_the_nominal_general_residual():
    """``--followers general --disturbance disturbed`` with the link stack loads the nominal general residual (trained
    without disturbances), not the ``disturbed`` one, whose lead for the delay the stack has already undone."""
    from hhypidrl.agents.general import GENERAL, shipped_general_path
    mod = load_recipe("evaluate_followers")
    link = mod.load_residual_policy(GENERAL, "triangle", "formation-aware", "cpu", "disturbed", None, "_kalman_plan_dob")
    plain = mod.load_residual_policy(GENERAL, "triangle", "formation-aware", "cpu", "disturbed")
    weights = lambda policy: torch.cat([w.flatten() for w in policy.actors[0].parameters()])  # noqa: E731
    assert torch.equal(weights(link), weights(load_follower_policy(shipped_general_path())))
    assert torch.equal(weights(plain), weights(load_follower_policy(shipped_general_path("disturbed"))))
    assert not torch.equal(weights(link), weights(plain))


def test_general_recipe_under_an_acceleration_limit_uses_the_leaders_and_law_shipped_for_it():
    """``--follower-accel 3``: the followers are limited to 3 m/s^2, the residual sits on the square-root law, the
    leader's limit is the one the triangle's a_f = 3 leader was shipped with, and the validation worlds are driven
    by the leaders shipped for that limit (each formation's own where one is shipped)."""
    recipe = load_recipe("sac_followers_general")
    cfg = recipe.base_env_config(None, 3.0)
    shipped = load_leader_env_config(formation_aware_leader_path("triangle", 3.0)).feasibility
    assert cfg.follower.max_accel == 3.0 and cfg.control.feedback == "sqrt" and cfg.control.ff_source == "intent"
    assert cfg.feasibility == shipped and cfg.feasibility.follower_max_accel == 3.0
    assert recipe.base_env_config().follower.max_accel == 0.0 and recipe.base_env_config().control.feedback == "pd"
    line_path, line_limit, note = formation_aware_leader_for(FormationConfig(name="line"), 3.0)
    assert line_path.name == "leader_line_a3.pt" and note is None and line_limit.follower_max_accel == 3.0
    _, other_limit, other_note = formation_aware_leader_for(random_formation(0, "train"), 3.0)
    assert other_note is not None and other_limit.follower_max_accel == 3.0

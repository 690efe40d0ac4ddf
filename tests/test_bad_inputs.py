"""Bad inputs, on the command line and through the Python API: each ends in one clear line that names the
field, flag or file, before anything is trained or written (no tracebacks, no hangs, nothing silent)."""
import math
import shutil

import pytest
import torch
from _recipes import RECIPES, TINY_TRAINING, load_recipe as _recipe, one_error_line

from hhypidrl import cli
from hhypidrl.agents.followers import load_follower_policy, shipped_followers_path
from hhypidrl.agents.leader import SHIPPED_LEADER, load_leader_policy
from hhypidrl.checkpoints import CheckpointError
from hhypidrl.config import (ConfigError, ControlConfig, FollowerConfig, FormationConfig, FormationEnvConfig,
                             LeaderConfig, LeaderEnvConfig, LeaderSACConfig, WorldConfig)
from hhypidrl.config.base import with_overrides
from hhypidrl.config.follower_sac import FollowerSACConfig
from hhypidrl.envs import AckermannNavEnv, make_formation_env, make_leader_env
from hhypidrl.follower_eval import evaluate
from hhypidrl.leader_eval import evaluate_leader
from hhypidrl.training.base import RunFolderBusy
from hhypidrl.training.leader import LeaderTrainer

A3_LEADER = SHIPPED_LEADER.parent / "leader_triangle_a3.pt"


def load_leader_policy_env(path) -> dict:
    from hhypidrl.agents.leader import load_leader_env_config
    return load_leader_env_config(path).to_dict()


TINY = ["max_frames=64", "eval_every_frames=64", "eval_episodes=2", "init_random_frames=32", "num_envs=4",
        "frames_per_batch=32", "hidden=16", "buffer_size=1000", "batch_size=16"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    run = root / "leader_run"
    _recipe("sac_leader").main(["--run-dir", str(run), "--no-progress", "--test-episodes", "2", "--set", *TINY])
    (root / "half_run").mkdir()
    (root / "half_run" / "config.json").write_text((run / "config.json").read_text())
    flipped = root / "flipped.pt"
    data = bytearray(shipped_followers_path().read_bytes())
    for k in range(64):
        data[len(data) // 2 + k] ^= 0xFF
    flipped.write_bytes(bytes(data))
    (root / "random.pt").write_bytes(bytes(range(256)) * 4)
    (root / "empty.pt").write_bytes(b"")
    return {"run": str(run), "half": str(root / "half_run"), "flipped": str(flipped), "random": str(root / "random.pt"),
            "empty": str(root / "empty.pt"), "followers": str(shipped_followers_path()), "leader": str(SHIPPED_LEADER),
            "new": str(root / "new_run"), "missing": str(root / "missing.pt"), "nostudy": str(root / "nostudy"),
            "a3_leader": str(A3_LEADER)}


CLI = [
    # recipe, argv ({name} = a file of the fixture), what the error line must contain
    ("sac_leader", "--seed -1", "--seed: must be in [0, 4294967295], got -1"),
    ("sac_leader", "--seed 99999999999", "--seed: must be in [0, 4294967295]"),
    ("sac_leader", "--seed abc", "--seed: must be an integer"),
    ("sac_leader", "--test-episodes 0", "--test-episodes: must be in [1, 1000000], got 0"),
    ("sac_leader", "--set max_frames=-5", "LeaderSACConfig.max_frames = -5 is outside the allowed range"),
    ("sac_leader", "--set critic_lr=Infinity", "LeaderSACConfig.critic_lr must be a finite number"),
    ("sac_leader", "--set critic_lr=1e30", "LeaderSACConfig.critic_lr = 1e+30 is outside the allowed range"),
    ("sac_leader", "--set max_minutes=NaN", "LeaderSACConfig.max_minutes must be a finite number"),
    ("sac_leader", "--set nosuchfield=1", "LeaderSACConfig has no field(s) ['nosuchfield']"),
    ("sac_leader", "--set critic_warmup_updates=-1", "LeaderSACConfig.critic_warmup_updates = -1 is outside"),
    ("sac_leader", "--set init_actor={missing}", "missing.pt: no such checkpoint file"),
    ("sac_leader", "--set init_actor={followers}", "is a follower policy checkpoint, expected a leader"),
    ("sac_leader", "--set init_actor={a3_leader}", "reads 15 observation values with width 256; this run needs at "
                                                   "most 8 values"),
    ("sac_leader", "--set bc_weight=5", "LeaderSACConfig.bc_weight = 5 clones init_actor's actions: give init_actor"),
    ("sac_leader", "--set bc_weight=-1", "LeaderSACConfig.bc_weight = -1.0 is outside the allowed range"),
    ("sac_leader", "--set train_spawn_margin=11", "LeaderSACConfig.train_spawn_margin = 11: LeaderConfig.spawn_margin = "
                                                  "11.0 leaves no spawn area"),
    ("sac_leader", "--set train_spawn_margin=-0.5", "LeaderSACConfig.train_spawn_margin = -0.5 is outside the allowed range"),
    ("sac_leader", "--set train_edge_start_share=2", "LeaderSACConfig.train_edge_start_share = 2.0 is outside the "
                                                     "allowed range [0.0, 1.0]"),
    ("sac_leader", "--formation triangle --axis-fallback", "--axis-fallback needs --follower-accel"),
    ("sac_leader", "--set gamma=1.5", "LeaderSACConfig.gamma = 1.5 is outside the allowed range [0.0, 1.0]"),
    ("sac_leader", "--set frames_per_batch=60", "frames_per_batch = 60 must be a multiple of num_envs = 8"),
    ("sac_leader", "--set hidden=abc", "LeaderSACConfig.hidden must be an int"),
    ("sac_leader", "--set threads=-1", "LeaderSACConfig.threads = -1 is outside the allowed range"),
    ("sac_leader", "--set max_frames=0 max_episodes=0 max_minutes=0", "set at least one of max_frames"),
    ("sac_leader", "--set eval_episodes=0", "LeaderSACConfig.eval_episodes = 0 is outside"),
    ("sac_leader", "--set batch_size=0", "LeaderSACConfig.batch_size = 0 is outside"),
    ("sac_leader", "--set num_envs=1e9", "LeaderSACConfig.num_envs must be an int"),
    ("sac_leader", "--set learn_alpha=maybe", "LeaderSACConfig.learn_alpha must be a bool"),
    ("sac_leader", "--set max_frames", "override 'max_frames' must look like FIELD=VALUE"),
    ("sac_leader", "--preset fast", "--preset: invalid choice: 'fast'"),
    ("sac_leader", "--resume --run-dir {new}", "not a run folder (no config.json)"),
    ("sac_leader", "--resume --run-dir {half}", "no checkpoint (the run stopped before its first evaluation"),
    ("sac_leader", "--run-dir {run}", "already holds a run; pass resume=True (--resume)"),
    ("sac_leader", "--resume --run-dir {run} --seed 5", "--seed 5 (the run has seed 0)"),
    ("sac_leader", "--resume --run-dir {run} --reward potential",
     "env reward.mode = 'potential' (the run has 'paper')"),
    ("sac_leader", "--resume --run-dir {run} --preset paper", "these differ: train "),
    ("sac_leader", "--resume --run-dir {run} --set batch_size=64", "only ('max_frames'"),
    ("sac_followers_per", "--formation hexagon", "FormationConfig.name must be one of"),
    ("sac_followers_per", "--seed -3", "--seed: must be in [0, 4294967295], got -3"),
    ("sac_followers_per", "--disturbance windy", "--disturbance: invalid choice: 'windy'"),
    ("sac_followers_per", "--test-episodes -1", "--test-episodes: must be in [1, 1000000]"),
    ("sac_followers_per", "--env-set control.kp=Infinity", "ControlConfig.kp must be a finite number"),
    ("sac_followers_per", "--env-set control.kp=1e30", "ControlConfig.kp = 1e+30 is outside the allowed range"),
    ("sac_followers_per", "--env-set follower.spawn_radius=1e30", "FollowerConfig.spawn_radius = 1e+30 is outside"),
    ("sac_followers_per", "--env-set control.a_scaling=-1", "ControlConfig.a_scaling = -1.0 is outside"),
    ("sac_followers_per", "--env-set control.a_scaling=Infinity", "ControlConfig.a_scaling must be a finite number"),
    ("sac_followers_per", "--env-set leader.max_speed=Infinity", "LeaderConfig.max_speed must be a finite number"),
    ("sac_followers_per", "--env-set leader.min_start_target_dist=100",
     "min_start_target_dist = 100.0 is met by only 0 %"),
    ("sac_followers_per", "--env-set leader.min_start_target_dist=22.5", "min_start_target_dist = 22.5 is met by only"),
    ("sac_followers_per", "--env-set world.width=1", "spawn_margin = 2.0 leaves no spawn area in a 1.0 x 20.0 world"),
    ("sac_followers_per", "--env-set nosuch.x=1", "FormationEnvConfig has no nested config 'nosuch'"),
    ("sac_followers_per", "--env-set formation.offsets=5", "FormationConfig.offsets must be a tuple, got 5"),
    ("sac_followers_per", "--env-set control=1", "FormationEnvConfig.control must be a ControlConfig, got 1"),
    ("sac_followers_per", "--env-set formation.offsets=[[1,2,3]]", "FormationConfig.offsets[0] must be an (X, Y) pair"),
    ("sac_followers_per", "--env-set control.residual_hold=0", "ControlConfig.residual_hold = 0 is outside"),
    ("sac_followers_per", "--env-set control.use_ff=false control.use_pd=false control.use_rl=false",
     "at least one of use_ff, use_pd, use_rl"),
    ("sac_followers_per", "--env-set world.dt=0", "WorldConfig.dt = 0.0 is outside the allowed range (0.0, 1.0]"),
    ("sac_followers_per", "--set per_beta_start=0.9 per_beta_end=0.5", "per_beta_start = 0.9 must be <= per_beta_end"),
    ("sac_followers_per", "--set critic=foo", "FollowerSACConfig.critic must be one of ('mlp', 'quadratic')"),
    ("sac_followers_per", "--set alpha_init=0", "FollowerSACConfig.alpha_init = 0.0 is outside"),
    ("sac_followers_per", "--set actor_lr=-Infinity", "FollowerSACConfig.actor_lr must be a finite number"),
    ("sac_followers_per", "--resume --run-dir {run}", "FollowerSACConfig has no field(s)"),
    ("evaluate_followers", "--episodes 0", "--episodes: must be in [1, 1000000], got 0"),
    ("evaluate_followers", "--seed -1", "--seed: must be in [0, 4294967295]"),
    ("evaluate_followers", "--controller hm-drl --formation square",
     "this residual was trained for 3 followers (formation triangle); formation square has 4"),
    ("evaluate_followers", "--controller hm-drl --followers {missing}", "missing.pt does not exist"),
    ("evaluate_followers", "--controller hm-drl --followers {leader}",
     "leader.pt: is a leader policy checkpoint, expected a follower policy"),
    ("evaluate_followers", "--controller hm-drl --followers {random}", "random.pt: not a readable checkpoint"),
    ("evaluate_followers", "--controller hm-drl --followers {empty}", "empty.pt: not a readable checkpoint"),
    ("evaluate_followers", "--controller hm-drl --followers {flipped}", "flipped.pt: "),
    ("evaluate_followers", "--disturbance windy", "--disturbance: invalid choice: 'windy'"),
    ("evaluate_followers", "--max-speed inf", "--max-speed: must be a finite number"),
    ("evaluate_followers", "--max-speed 0", "--max-speed: must be a finite number in [0.001, 1000000.0]"),
    ("evaluate_followers", "--kd -1", "--kd: must be a finite number in [0.0, 1000000.0], got -1"),
    ("evaluate_followers", "--gains tight", "--gains: invalid choice: 'tight'"),
    ("evaluate_followers", "--gains deadbeat --kd 0", "--kd sets one gain of the law and --gains deadbeat both"),
    ("sac_followers_per", "--gains deadbeat --env-set control.kp=3",
     "--env-set control.kp=3 contradicts --gains deadbeat (which sets control.kp = 10.0)"),
    ("gains_study", "--out {new} --seed 7 --grid-seed 7", "--grid-seed 7 is --seed"),
    ("disturbance_parts", "--out {new} --gains fast", "--gains: invalid choice: 'fast'"),
    ("gains_study", "--out {new} --kp 20", "--kp: must be a finite number in (0.0, 19.0], got 20"),
    ("evaluate_followers", "--threads 0", "--threads: must be in [1, 256], got 0"),
    ("evaluate_followers", "--leader-checkpoint {followers}",
     "followers_triangle.pt: is a follower policy checkpoint, expected a leader policy"),
    ("evaluate_leader", "--checkpoint {missing}", "missing.pt: no such checkpoint file"),
    ("evaluate_leader", "--checkpoint {followers}", "is a follower policy checkpoint, expected a leader policy"),
    ("evaluate_leader", "--checkpoint {random}", "random.pt: not a readable checkpoint, expected a leader policy"),
    ("evaluate_leader", "--episodes 0", "--episodes: must be in [1, 1000000], got 0"),
    ("evaluate_leader", "--seed -1", "--seed: must be in [0, 4294967295]"),
    ("ablation", "--report-only --study {nostudy}", "nostudy does not exist (nothing to report)"),
    ("ablation", "--seeds 0", "--seeds: must be in [1, 1000], got 0"),
    ("ablation", "--set critic_lr=Infinity", "FollowerSACConfig.critic_lr must be a finite number"),
    ("ablation", "--episodes 0", "--episodes: must be in [1, 1000000], got 0"),
    ("formation_baselines", "--episodes 0 --out {nostudy}", "--episodes: must be in [1, 1000000], got 0"),
    ("tracking_bound", "--iters 0", "--iters: must be in [1, 10000000], got 0"),
    ("residual_diagnostics", "--seed -1 --out {nostudy}", "--seed: must be in [0, 4294967295]"),
    ("residual_diagnostics", "--critic {new} --out {nostudy} --episodes 2", "not a run folder (no config.json)"),
    ("evaluate_followers", "--follower-accel 0", "--follower-accel: must be a finite number in (0.0, 1000.0], got 0"),
    ("evaluate_followers", "--follower-accel nan", "--follower-accel: must be a finite number in (0.0, 1000.0]"),
    ("evaluate_followers", "--follower-accel x", "--follower-accel: must be a number in (0.0, 1000.0], got 'x'"),
    ("evaluate_followers", "--feedback sqrt", "--feedback sqrt plans with the followers' acceleration limit"),
    ("evaluate_followers", "--preview 10", "--preview plans with the followers' acceleration limit"),
    ("evaluate_followers", "--controller hm-drl --leader formation-aware --follower-accel 3 --preview 5",
     "--preview 5 asks for the preview law of H = 5, but this residual was trained on no preview law"),
    ("evaluate_followers", "--leader-accel 2.5 --follower-accel 2", "--leader-accel sets the acceleration a "
     "formation-aware leader's limit plans for"),
    ("evaluate_followers", "--preview 0 --follower-accel 2", "--preview: must be in [1, 50], got 0"),
    ("evaluate_followers", "--preview 5 --follower-accel 2 --feedback sqrt",
     "--preview replaces the feed-forward and the feedback: drop --feedback sqrt"),
    ("evaluate_followers", "--feedback bangbang", "--feedback: invalid choice: 'bangbang'"),
    ("evaluate_followers", "--formation hexagon", "argument --formation: formation 'hexagon' is neither a name"),
    ("evaluate_followers", '--formation {{"offsets":3}}', "argument --formation: FormationConfig.offsets must be a tuple"),
    ("evaluate_followers", '--formation {{"offsets":[[0,0],[-2,1]]}}', "formation slot 0 [0.0, 0.0] is 0.000 m from the leader"),
    ("evaluate_leader", "--follower-accel 3", "--follower-accel needs --formation"),
    ("evaluate_leader", "--escape", "--escape: the edge escape needs a leader that observes an acceleration limit"),
    ("evaluate_leader", "--escape-zone 3", "--escape-zone sets the zone of --escape: give both"),
    ("evaluate_leader", "--escape --escape-zone 0", "--escape-zone: must be"),
    ("evaluate_leader", "--escape-trigger predict", "--escape-trigger sets where --escape acts: give both"),
    ("evaluate_leader", "--escape --escape-trigger near", "--escape-trigger: invalid choice: 'near'"),
    ("evaluate_leader", "--escape --escape-horizon 30", "--escape-horizon is the rollout of --escape-trigger predict"),
    ("evaluate_leader", "--escape --escape-trigger predict --escape-horizon 0", "--escape-horizon: must be"),
    ("evaluate_leader", "--escape --escape-trigger predict --escape-zone 3", "--escape-trigger predict has no zone"),
    ("evaluate_leader", "--axis-fallback on", "--axis-fallback needs a leader that observes an acceleration limit"),
    ("evaluate_leader", "--axis-fallback maybe", "argument --axis-fallback: invalid choice: 'maybe'"),
    ("evaluate_followers", "--leader-escape", "--leader-escape: the edge escape needs a leader that observes an acceleration limit"),
    ("evaluate_followers", "--leader-escape near", "--leader-escape: invalid choice: 'near'"),
    ("evaluate_leader", "--edge-starts 1.5", "--edge-starts: must be a finite number in [0.0, 1.0], got 1.5"),
    ("evaluate_leader", "--follower-accel -2 --formation line", "--follower-accel: must be a finite number in (0.0"),
    ("evaluate_leader", "--leader formation-aware --formation triangle --follower-accel 2 --checkpoint {leader}",
     "was trained without a follower acceleration limit, so it does not observe one"),
    ("sac_leader", "--follower-accel 3", "--follower-accel needs --formation"),
    ("sac_leader", "--formation line --kappa-accel 0.5", "--kappa-accel needs --follower-accel"),
    ("sac_leader", "--formation line --follower-accel 1e9", "--follower-accel: must be a finite number in (0.0"),
    ("sac_followers_per", "--feedback sqrt", "--feedback sqrt plans with the followers' acceleration limit"),
    ("sac_followers_per", "--follower-accel inf", "--follower-accel: must be a finite number in (0.0, 1000.0]"),
    ("sac_followers_per", "--leader formation-aware --formation square --follower-accel 3",
     "no formation-aware leader is shipped for formation 'square' and a follower acceleration of 3 m/s^2"),
    ("compare_hierarchies", "--accel-sweep 5", "--accel-sweep needs --follower-accel"),
    ("compare_hierarchies", "--follower-accel 0", "--follower-accel: must be a finite number in (0.0, 1000.0]"),
    ("tracking_bound", "--accel-leader", "--accel-leader needs --leader formation-aware and --follower-accel"),
    ("tracking_bound", "--horizons 5", "--horizons previews the floor's problem under a follower acceleration limit"),
    ("tracking_bound", "--extrapolate 5", "--extrapolate carries the --horizons previews on: give --horizons"),
    ("tracking_bound", "--leader pursuit --leader-checkpoint {leader}",
     "--leader-checkpoint replaces the shipped file of a learned --leader"),
    ("tracking_bound", "--leader-escape", "the edge escape needs a leader that observes an acceleration limit"),
    ("sac_followers_per", "--env-set control.feedback=sqrt", "ControlConfig.feedback = 'sqrt' needs an acceleration"),
    ("sac_followers_per", "--env-set follower.max_accel=-3", "FollowerConfig.max_accel = -3.0 is outside"),
    ("sac_followers_per", "--env-set control.brake_share=0", "ControlConfig.brake_share = 0.0 is outside"),
    ("sac_leader", "--set hidden=16 --set max_frames=64 hidden=32", "override 'hidden' is given twice"),
    ("sac_leader", "--kappa 0.7", "--kappa needs --formation"),
    ("sac_leader", "--gives-way steering", "--gives-way needs --formation"),
    ("evaluate_followers", "--followers {followers}", "--followers is the residual of --controller hm-drl"),
    ("sac_followers_per", "--env-set control.kp=4 --env-set control.kp=5", "override 'control.kp' is given twice"),
    ("sac_leader", "--formation line --follower-accel 3 --set hidden=16 --kappa-accel 1.5",
     "--kappa-accel: must be a finite number in (0.0, 1.0]"),
    ("sac_leader", "--set keep_success_cap=0", "LeaderSACConfig.keep_success_cap = 0.0 is outside"),
    ("evaluate_followers", "--estimator ukf", "--estimator: invalid choice: 'ukf'"),
    ("evaluate_followers", "--observer maybe", "--observer: invalid choice: 'maybe'"),
    ("evaluate_followers", "--controller hm-drl --leader formation-aware --disturbance harsh --estimator kalman "
     "--observer on", "followers_triangle_fa_harsh_kalman_dob.pt does not exist"),
    ("sac_followers_per", "--estimator ukf", "--estimator: invalid choice: 'ukf'"),
    ("sac_followers_per", "--observer 1", "--observer: invalid choice: '1'"),
    ("sac_followers_per", "--env-set control.leader_estimator=ukf", "ControlConfig.leader_estimator"),
    ("sac_followers_per", "--env-set control.observer_forgetting=0.1", "ControlConfig.observer_forgetting = 0.1 is outside"),
    ("sac_followers_per", "--env-set control.kalman_pos_std=0", "ControlConfig.kalman_pos_std = 0.0 is outside"),
    ("sac_followers_per", "--env-set control.observer_lag_tau=-0.1", "ControlConfig.observer_lag_tau = -0.1 is outside"),
    ("delay_sweep", "--out {nostudy} --delays -1", "--delays: must be in [0, 50], got -1"),
    ("delay_sweep", "--out {nostudy} --noises 0.1 x", "--noises: must be a number in [0.0, 10.0], got 'x'"),
    ("delay_sweep", "--out {nostudy} --stacks FF", "--stacks: invalid choice: 'FF'"),
    ("disturbance_parts", "--out {nostudy} --estimator ukf", "--estimator: invalid choice: 'ukf'"),
    ("compare_hierarchies", "--link-residual triangle", "--link-residual: expected FORMATION:PATH"),
    ("evaluate_followers", "--paired --episodes 1", "--paired needs --episodes >= 2"),
    ("evaluate_followers", "--device foo", "--device: 'foo' is not a torch device"),
    ("evaluate_followers", "--device cuda:99", "--device: 'cuda:99': this machine has"),
    ("sac_leader", "--device tpu", "--device: 'tpu'"),
    ("sac_followers_per", "--device cuda:99", "--device: 'cuda:99': this machine has"),
    ("evaluate_leader", "--device cpu:x", "--device: 'cpu:x' is not a torch device"),
    ("delay_sweep", "--out {nostudy} --device cuda:99", "--device: 'cuda:99': this machine has"),
    ("evaluate_followers", "--json {run}", "--json: '"),
    ("evaluate_followers", "--json {nostudy}/x.txt", "must end in .json"),
    ("evaluate_leader", "--json {random}/x.json", "random.pt is not a folder"),
    ("evaluate_leader", "--figure {nostudy}/x.xyz", "--figure: '"),
    ("evaluate_leader", "--json /proc/hhypidrl/x.json", "cannot write into /proc"),
    ("sac_leader", "--run-dir {random}", "random.pt' exists and is not a folder"),
    ("sac_followers_per", "--run-dir {random}/sub", "random.pt is not a folder"),
    ("compare_hierarchies", "--out {random}", "random.pt' exists and is not a folder"),
    ("delay_sweep", "--out {flipped}", "flipped.pt' exists and is not a folder"),
    ("sb3_leader", "--json {run}/x.png", "--json: '"),
    ("sac_followers_per", "--set init_actors={random}", "random.pt: not a readable checkpoint"),
    ("sac_followers_per", "--set init_actors={leader}", "is a leader policy checkpoint, expected a follower"),
    ("sac_followers_per", "--set init_actors={missing}", "missing.pt: no such checkpoint file"),
    ("sac_followers_per", "--formation square --set init_actors={followers}", "holds 3 actors of 20 inputs"),
    ("sac_followers_per", "--env-set world.max_steps=1000000000", "(eval_episodes x world.max_steps)"),
    ("sac_followers_per", "--set hidden=65536", "networks (hidden, one set per follower)"),
    ("sac_leader", "--set buffer_size=1000000000", "replay buffer (buffer_size)"),
    ("evaluate_leader", "--episodes 1000000", "this evaluation needs about"),
    ("sb3_leader", "--run-dir {run}", "already holds a run (config.json); pick another folder"),
]


@pytest.mark.parametrize("recipe, argv, needle", CLI, ids=[f"{r}:{a}" for r, a, _ in CLI])
def test_cli_bad_input_gives_one_clear_line(files, capsys, recipe, argv, needle):
    line = one_error_line(_recipe(recipe), argv.format(**files).split(), capsys)
    assert needle in line, line


def _env_factory(b):
    return make_formation_env(num_envs=b)


API = [
    (lambda f: evaluate(_env_factory, 0), ValueError, "episodes must be an int >= 1, got 0"),
    (lambda f: evaluate_leader(None, episodes=0), ValueError, "episodes must be an int >= 1, got 0"),
    (lambda f: FormationConfig(offsets=5), ConfigError, "FormationConfig.offsets must be a tuple, got 5"),
    (lambda f: FormationEnvConfig(control=1), ConfigError, "FormationEnvConfig.control must be a ControlConfig"),
    (lambda f: LeaderConfig(max_speed=math.inf), ConfigError, "LeaderConfig.max_speed must be a finite number"),
    (lambda f: ControlConfig(kp=float("inf")), ConfigError, "ControlConfig.kp must be a finite number"),
    (lambda f: FollowerSACConfig(critic_lr=1e30), ConfigError, "FollowerSACConfig.critic_lr = 1e+30 is outside"),
    (lambda f: FollowerConfig(spawn_radius=math.nan), ConfigError, "FollowerConfig.spawn_radius must be a finite"),
    (lambda f: WorldConfig(width="wide"), ConfigError, "WorldConfig.width must be a number, got 'wide'"),
    (lambda f: FormationConfig(name=3), ConfigError, "FormationConfig.name must be a string, got 3"),
    (lambda f: with_overrides(LeaderEnvConfig(), {"robot.max_speed": "fast"}), ConfigError,
     "LeaderConfig.max_speed must be a number, got 'fast'"),
    (lambda f: LeaderEnvConfig(world=WorldConfig(width=3.0)), ConfigError, "leaves no spawn area"),
    (lambda f: load_leader_policy(f["followers"]), CheckpointError,
     "is a follower policy checkpoint, expected a leader"),
    (lambda f: load_follower_policy(f["leader"]), CheckpointError,
     "is a leader policy checkpoint, expected a follower"),
    (lambda f: load_follower_policy(f["random"]), CheckpointError, "random.pt: not a readable checkpoint"),
    (lambda f: load_follower_policy(f["empty"]), CheckpointError, "empty.pt: not a readable checkpoint"),
    (lambda f: load_follower_policy(f["flipped"]), CheckpointError, "flipped.pt: "),
    (lambda f: load_leader_policy(f["missing"]), CheckpointError, "missing.pt: no such checkpoint file"),
    (lambda f: LeaderTrainer(f["new"], resume=True), CheckpointError, "not a run folder"),
    (lambda f: LeaderTrainer(f["new"] + "_s", seed=-1), ValueError, "seed must be in [0, 2**32 - 1], got -1"),
    (lambda f: AckermannNavEnv(FormationEnvConfig()), TypeError, "config must be a LeaderEnvConfig"),
    (lambda f: LeaderSACConfig(stop_success=1.5), ConfigError, "LeaderSACConfig.stop_success = 1.5 is outside"),
    (lambda f: make_leader_env(num_envs=2).rollout(2, load_leader_policy(A3_LEADER)), ValueError,
     "leader_triangle_a3.pt reads an observation of 15 values (feasibility.enabled = True, observe = True"),
    (lambda f: make_formation_env(num_envs=2, leader_policy=load_leader_policy(A3_LEADER)).rollout(2), ValueError,
     "this env gives 8: build the env with the policy's own config"),
    (lambda f: make_leader_env(LeaderEnvConfig.from_dict(load_leader_policy_env(A3_LEADER)), num_envs=2).rollout(
        2, load_leader_policy(SHIPPED_LEADER)), ValueError, "leader.pt reads an observation of 8 values"),
]


@pytest.mark.parametrize("call, exc, needle", API, ids=[n for _, _, n in API])
def test_api_bad_input_raises_a_clear_error(files, call, exc, needle):
    with pytest.raises(exc) as err:
        call(files)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_second_trainer_refused_before_it_writes(files, tmp_path):
    first = LeaderTrainer(tmp_path / "r", LeaderSACConfig(max_frames=64), progress=False)
    with pytest.raises(RunFolderBusy, match="is in use by another trainer"):
        LeaderTrainer(tmp_path / "r", LeaderSACConfig(max_frames=128), progress=False)
    first.lock.release()


def test_square_formation_trains_and_tests_end_to_end(tmp_path):
    """A 4-follower residual trains, then is tested on its own formation only (triangle/line have 3)."""
    report = _recipe("sac_followers_per").main([
        "--formation", "square", "--run-dir", str(tmp_path / "sq"), "--no-progress", "--test-episodes", "2",
        *TINY_TRAINING])
    assert "square" in report and "triangle" not in report and "line" not in report
    assert (tmp_path / "sq" / "final_eval.json").exists()
    assert report["square"]["hm-drl"]["episodes"] == 2
    shutil.rmtree(tmp_path / "sq")


def test_repeated_set_flags_merge_and_a_key_given_twice_is_refused():
    from hhypidrl.config.base import parse_overrides
    args = _recipe("sac_leader").parse_args(["--set", "hidden=16", "--set", "max_minutes=1"])
    assert parse_overrides(args.set) == {"hidden": 16, "max_minutes": 1}          # merged, not replaced
    args = _recipe("sac_followers_per").parse_args(["--env-set", "control.kp=4", "--env-set", "control.kd=1"])
    assert parse_overrides(args.env_set) == {"control.kp": 4, "control.kd": 1}
    with pytest.raises(ConfigError, match="override 'hidden' is given twice"):
        parse_overrides(["hidden=16", "max_frames=64", "hidden=32"])


@pytest.mark.parametrize("argv, needle", [
    (["--run-dir", ""], "--run-dir: is empty; give a folder"),
    (["--run-dir", "  "], "--run-dir: is empty; give a folder"),
])
def test_empty_run_dir_is_refused(capsys, argv, needle):
    with pytest.raises(SystemExit) as exit_info:
        cli.run(_recipe("sac_leader").main, argv)
    assert exit_info.value.code == 2 and needle in capsys.readouterr().err


def test_json_onto_a_symlink_is_refused_and_the_link_kept(tmp_path, capsys):
    target = tmp_path / "real.json"
    target.write_text("{}")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    with pytest.raises(SystemExit) as exit_info:
        cli.run(_recipe("evaluate_leader").main, ["--json", str(link), "--episodes", "1"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "is a symlink" in err
    assert link.is_symlink() and target.read_text() == "{}"

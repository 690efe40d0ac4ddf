"""``--logger tensorboard``: TensorBoard events with the same scalars as the CSV logs, and the figures as images."""
import importlib.util
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from hhypidrl.envs.leader import REWARD_TERMS
from hhypidrl.runs import make_logger, read_scalar
from hhypidrl.training.base import committed_checkpoint

SMOKE = ["num_envs=4", "frames_per_batch=32", "updates_per_batch=2", "init_random_frames=64", "max_frames=320",
         "max_minutes=0", "batch_size=32", "eval_every_frames=160", "eval_episodes=4", "hidden=32"]


def _recipe(name):
    path = Path(__file__).resolve().parents[1] / "recipes" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _events(run: Path, sub: str = "", files: int | None = 1) -> EventAccumulator:
    folder = run / "logs" / "tensorboard" / sub
    if files is not None:
        assert len(list(folder.glob("events.out.tfevents.*"))) == files
    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    return acc


def _csv_names(run: Path) -> set[str]:
    root = run / "logs" / "scalars"
    return {str(p.relative_to(root).with_suffix("")) for p in root.rglob("*.csv")}


def test_sac_leader_tensorboard_scalars_match_csv_and_figures_are_images(tmp_path):
    run = tmp_path / "run"
    _recipe("sac_leader").main(["--run-dir", str(run), "--set", *SMOKE, "--test-episodes", "4", "--no-progress",
                                "--logger", "tensorboard", "--device", "cpu"])
    acc = _events(run)
    tags = acc.Tags()
    csv_names = _csv_names(run)
    episode_tags = set(_events(run, "episodes").Tags()["scalars"])
    assert episode_tags == {n for n in csv_names if n.startswith("episode/")}
    assert set(tags["scalars"]) | episode_tags == csv_names
    expected = {"eval/success_rate", "eval/avg_steps", "eval/avg_reward", "train/loss_actor", "train/loss_qvalue",
                "train/alpha", "episode/reward", "episode/success"} | {f"train/reward_{k}" for k in REWARD_TERMS}
    assert expected <= csv_names
    steps, values = read_scalar(run, "eval/success_rate")
    events = acc.Scalars("eval/success_rate")
    assert [e.step for e in events] == [int(s) for s in steps]
    assert [e.value for e in events] == pytest.approx(values)
    figures = {p.stem for p in (run / "figures").glob("*.png")}
    assert figures >= {"fig5_episode_reward", "fig7_success_rate", "eval_curves"}
    assert set(tags["images"]) == {f"figures/{f}" for f in figures}
    image = acc.Images("figures/eval_curves")[0]
    assert image.step == 320 and image.width > 100 and image.height > 100


def test_csv_logger_writes_no_events_and_unknown_kind_is_refused(tmp_path):
    logger = make_logger(tmp_path, "csv")
    logger.log_scalar("eval/x", 1.0, step=3)
    logger.flush()
    assert read_scalar(tmp_path, "eval/x") == ([3.0], [1.0])
    assert not (tmp_path / "logs" / "tensorboard").exists()
    with pytest.raises(ValueError, match="tensorboard"):
        make_logger(tmp_path, "wandb")


class Killed(BaseException):
    """Stands for a kill between a checkpoint's evaluation and its commit."""


def test_resumed_run_shows_every_step_once_in_tensorboard(tmp_path, monkeypatch):
    """Killed after logging an evaluation (and episodes) that its checkpoint never committed, then resumed: the
    steps logged twice are purged (``purge_step``), on both axes, as the CSV logs are truncated."""
    from hhypidrl.config import LeaderEnvConfig, LeaderSACConfig
    from hhypidrl.training.leader import LeaderTrainer
    env_cfg = LeaderEnvConfig()
    env_cfg = env_cfg.replace(world=env_cfg.world.replace(max_steps=10))     # episodes end within every batch
    cfg = LeaderSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=1, init_random_frames=32,
                          max_frames=256, max_minutes=0.0, batch_size=16, buffer_size=1000, eval_every_frames=64,
                          eval_episodes=2, hidden=16, stop_after_evals=0)
    run = tmp_path / "run"

    def at(self, stage):
        if stage == "state" and self.generation == 2:
            raise Killed
    monkeypatch.setattr(LeaderTrainer, "_at", at)
    with pytest.raises(Killed):
        LeaderTrainer(run, cfg, env_cfg, progress=False, logger="tensorboard").run()
    monkeypatch.undo()
    before = _events(run).Scalars("eval/success_rate")
    assert [e.step for e in before] == [32, 96, 160]              # 160 was logged, never committed
    episodes_before = [e.step for e in _events(run, "episodes").Scalars("episode/steps")]
    assert max(episodes_before) > committed_checkpoint(run)["episodes"]  # episodes logged, never committed
    LeaderTrainer(run, resume=True, progress=False, logger="tensorboard").run()
    for sub, tag, csv_name in (("", "eval/success_rate", "eval/success_rate"),
                               ("episodes", "episode/steps", "episode/steps")):
        events = _events(run, sub, files=2).Scalars(tag)
        steps, values = read_scalar(run, csv_name)
        assert [e.step for e in events] == [int(s) for s in steps]        # each step once, in order
        assert [e.value for e in events] == pytest.approx(values)
    assert [e.step for e in _events(run, files=2).Scalars("eval/success_rate")] == [32, 96, 160, 224, 256]

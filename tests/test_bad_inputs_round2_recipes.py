"""Round 2 of the bad-input audit (runs/audit_round2.json), the recipes sb3_leader, hierarchy_options,
residual_diagnostics, plot_leader_runs, formation_baselines and check_interop: each bad input ends in one clear
``error:`` line that names the flag, field or file, before any work and before anything is written."""
import json
from pathlib import Path

import pytest
from _recipes import load_recipe as _recipe, one_error_line
from test_bad_inputs import files  # noqa: F401  (the module fixture: a tiny leader run, damaged checkpoints)

from hhypidrl import cli
from hhypidrl.config import FormationConfig, FormationEnvConfig
from hhypidrl.config.follower_sac import FollowerSACConfig

SB3 = "--timesteps 64 --n-envs 2 --learning-starts 32 --buffer-size 1000 --batch-size 16 --net-arch 16 " \
      "--eval-every 0 --eval-episodes 2 --test-episodes 2 --no-progress --device cpu --run-dir {fresh} "
HIER = "--out {fresh} --episodes 2 --leaders pursuit --formations triangle --sweep-only --sweep 1.0 " \
       "--ff-sources backward --gives-way speed "
DIAG = "--out {fresh} --episodes 2 --damping 1 --linear --gains "


@pytest.fixture(scope="module")
def paths(files, tmp_path_factory):  # noqa: F811
    """``files`` plus follower run folders without a checkpoint (triangle and square) and ``fresh``, a folder that
    no case may create."""
    root = tmp_path_factory.mktemp("bad2")
    for name, formation in (("follower_half", "triangle"), ("square_half", "square")):
        (root / name).mkdir()
        (root / name / "config.json").write_text(json.dumps({
            "train": FollowerSACConfig().to_dict(), "seed": 0, "device": "cpu",
            "env": FormationEnvConfig(formation=FormationConfig(name=formation)).to_dict()}))
    return {**files, "follower_half": str(root / "follower_half"), "square_half": str(root / "square_half"),
            "fresh": str(root / "fresh")}


CLI = [
    # A. sb3_leader: range-checked numeric flags, a parse-time --ent-coef, batch <= buffer; before the run folder
    ("sb3_leader", SB3 + "--learning-rate nan", "--learning-rate: must be a finite number in (0.0, 1.0]"),
    ("sb3_leader", SB3 + "--learning-rate -1", "--learning-rate: must be a finite number in (0.0, 1.0], got -1"),
    ("sb3_leader", SB3 + "--learning-rate 0", "--learning-rate: must be a finite number in (0.0, 1.0], got 0"),
    ("sb3_leader", SB3 + "--gamma 1.5", "--gamma: must be a finite number in (0.0, 1.0], got 1.5"),
    ("sb3_leader", SB3 + "--gamma 0", "--gamma: must be a finite number in (0.0, 1.0], got 0"),
    ("sb3_leader", SB3 + "--tau 2", "--tau: must be a finite number in (0.0, 1.0], got 2"),
    ("sb3_leader", SB3 + "--net-arch -5", "--net-arch: must be in [1, 4096], got -5"),
    ("sb3_leader", SB3 + "--net-arch 16 0", "--net-arch: must be in [1, 4096], got 0"),
    ("sb3_leader", SB3 + "--eval-every -1", "--eval-every: must be in [0, 1000000000], got -1"),
    ("sb3_leader", SB3 + "--eval-seed -1", "--eval-seed: must be in [0, 4294967295], got -1"),
    ("sb3_leader", SB3 + "--seed -1", "--seed: must be in [0, 4294967295], got -1"),
    ("sb3_leader", SB3 + "--seed 99999999999999999999", "--seed: must be in [0, 4294967295]"),
    ("sb3_leader", SB3 + "--threads 300", "--threads: must be in [1, 256], got 300"),
    ("sb3_leader", SB3 + "--threads 0", "--threads: must be in [1, 256], got 0"),
    ("sb3_leader", SB3 + "--learning-starts -5", "--learning-starts: must be in [0, 1000000000], got -5"),
    ("sb3_leader", SB3 + "--buffer-size 0", "--buffer-size: must be in [1, 10000000], got 0"),
    ("sb3_leader", SB3 + "--batch-size 64 --buffer-size 8", "--batch-size: 64 is larger than --buffer-size 8"),
    ("sb3_leader", SB3 + "--ent-coef foo", "--ent-coef: must be 'auto', 'auto_<init>' or a finite number"),
    ("sb3_leader", SB3 + "--ent-coef nan", "--ent-coef: must be 'auto', 'auto_<init>' or a finite number"),
    ("sb3_leader", SB3 + "--ent-coef 0", "--ent-coef: must be 'auto', 'auto_<init>' or a finite number"),
    ("sb3_leader", SB3 + "--ent-coef -0.1", "--ent-coef: must be 'auto', 'auto_<init>' or a finite number"),
    ("sb3_leader", SB3 + "--ent-coef auto_x", "--ent-coef: must be 'auto', 'auto_<init>' with init a finite"),
    ("sb3_leader", SB3 + "--ent-coef auto_0", "--ent-coef: must be 'auto', 'auto_<init>' with init a finite"),
    ("sb3_leader", SB3 + "--ent-coef autox", "--ent-coef: must be 'auto', 'auto_<init>' or a finite number"),
    # B. hierarchy_options: through cli.run, leaders and formations by choice, cli types, kappa and spawn radius
    ("hierarchy_options", "--out {fresh} --episodes 2 --leaders foo", "--leaders: invalid choice: 'foo'"),
    ("hierarchy_options", HIER + "--formations hexagon", "--formations: invalid choice: 'hexagon'"),
    ("hierarchy_options", HIER + "--leaders formation-aware", "--leaders: 'formation-aware' is not run here"),
    ("hierarchy_options", HIER + "--kappa nan", "--kappa: must be a finite number in (0.0, 1.0]"),
    ("hierarchy_options", HIER + "--kappa 0", "--kappa: must be a finite number in (0.0, 1.0], got 0"),
    ("hierarchy_options", HIER + "--sweep 1.5", "--sweep: must be a finite number in (0.0, 1.0], got 1.5"),
    ("hierarchy_options", HIER + "--seed -1", "--seed: must be in [0, 4294967295], got -1"),
    ("hierarchy_options", "--out {fresh} --threads 0", "--threads: must be in [1, 256], got 0"),
    ("hierarchy_options", HIER + "--episodes 0", "--episodes: must be in [1, 1000000], got 0"),
    ("hierarchy_options", HIER + "--spawn-radius -1", "--spawn-radius: must be a finite number in [0.0, 1000000.0]"),
    ("hierarchy_options", HIER + "--spawn-radius inf", "--spawn-radius: must be a finite number in [0.0, 1000000.0]"),
    ("hierarchy_options", HIER + "--pursuit-floor nan", "--pursuit-floor: must be a finite number in [0.0, 1.0]"),
    ("hierarchy_options", HIER + "--leaders shipped --pursuit-floor 0.3",
     "--pursuit-floor: acts on the 'pursuit' leader only"),
    # C. residual_diagnostics: K:C and KP:KD at parse time, --critic must be a follower run, --followers must exist
    ("residual_diagnostics", "--out {fresh} --linear 5", "--linear: expected K:C, two numbers, got '5'"),
    ("residual_diagnostics", "--out {fresh} --linear a:b", "--linear: K:C 'a:b': K must be a number in [0.0"),
    ("residual_diagnostics", "--out {fresh} --linear 5:inf", "--linear: K:C '5:inf': C must be a finite number"),
    ("residual_diagnostics", "--out {fresh} --gains 5:0.5:1", "--gains: expected KP:KD, two numbers, got '5:0.5:1'"),
    ("residual_diagnostics", DIAG + "nan:0", "--gains: KP:KD 'nan:0': KP must be a finite number in [0.0"),
    ("residual_diagnostics", DIAG + "5:-1", "--gains: KP:KD '5:-1': KD must be a finite number in [0.0"),
    ("residual_diagnostics", DIAG + "--followers {missing}", "--followers: '{missing}' does not exist"),
    ("residual_diagnostics", DIAG + "--critic {run}", "is a leader training run (recipes/sac_leader.py); give a "
                                                      "follower training run folder"),
    ("residual_diagnostics", DIAG + "--critic {followers}", "followers_triangle.pt: is a file, not a run folder"),
    ("residual_diagnostics", DIAG + "--critic {follower_half}", "follower_half: holds no checkpoint yet"),
    ("residual_diagnostics", DIAG + "--critic {square_half}", "its run trained 4 followers (formation square)"),
    # D. plot_leader_runs: --out a figure file, labels neither empty nor repeated, through cli.run
    ("plot_leader_runs", "paper={run} --out {run}", "--out: '{run}' must end in .png or .pdf or .svg"),
    ("plot_leader_runs", "paper={run} --out {fresh}/fig.txt", "--out: '{fresh}/fig.txt' must end in .png"),
    ("plot_leader_runs", "={run} --out {fresh}/fig.png", "has an empty LABEL; write LABEL=RUN_DIR"),
    ("plot_leader_runs", "paper={run} paper={run} --out {fresh}/fig.png", "label 'paper' is given twice"),
    # E. formation_baselines: only the no-learning controllers it runs, formations by choice
    ("formation_baselines", "--out {fresh} --controllers foo --leaders shipped --formations triangle --episodes 2",
     "--controllers: invalid choice: 'foo'"),
    ("formation_baselines", "--out {fresh} --controllers hm-drl --leaders shipped --formations triangle --episodes 2",
     "--controllers: invalid choice: 'hm-drl'"),
    ("formation_baselines", "--out {fresh} --leaders pursuit --formations hexagon --episodes 2",
     "--formations: invalid choice: 'hexagon'"),
    # F. check_interop: at least one cycle
    ("check_interop", "--cycles 0", "--cycles: must be in [1, 1000000], got 0"),
    ("check_interop", "--cycles -1", "--cycles: must be in [1, 1000000], got -1"),
]


def _case_id(recipe: str, argv: str) -> str:
    for prefix in (SB3, HIER, DIAG, "--out {fresh} "):
        argv = argv.removeprefix(prefix)
    return f"{recipe}:{argv}"


@pytest.mark.parametrize("recipe, argv, needle", CLI, ids=[_case_id(r, a) for r, a, _ in CLI])
def test_cli_bad_input_gives_one_clear_line(paths, capsys, recipe, argv, needle):
    line = one_error_line(_recipe(recipe), argv.format(**paths).split(), capsys, cli.EXIT_BAD_INPUT)
    assert needle.format(**paths) in line, line
    assert not Path(paths["fresh"]).exists(), "refused, but only after it wrote into its output folder"


def test_sb3_ent_coef_is_parsed_into_what_sb3_takes():
    mod = _recipe("sb3_leader")
    for value, parsed in (("auto", "auto"), ("auto_0.1", "auto_0.1"), ("0.05", 0.05)):
        got = mod.parse_args(["--ent-coef", value]).ent_coef
        assert got == parsed and type(got) is type(parsed), (value, got)


def test_residual_diagnostics_pairs_are_numbers_at_parse_time(paths, monkeypatch):
    """``--linear``/``--gains`` arrive as ``(float, float)`` pairs, and the default ``--followers`` is the shipped
    residual (no evaluation is run: ``part1`` is replaced)."""
    mod = _recipe("residual_diagnostics")
    seen = {}

    def stop(args, leader, learned=None):
        seen.update(linear=args.linear, gains=args.gains, rows=[r[0] for r in mod.controllers(args, learned)])
        raise SystemExit("error: stopped")
    monkeypatch.setattr(mod, "part1", stop)
    with pytest.raises(SystemExit):
        mod.main(["--out", paths["fresh"], "--linear", "5:1.5", "--gains", "7.5:0.5"])
    assert seen["linear"] == [(5.0, 1.5)] and seen["gains"] == [(7.5, 0.5)]
    assert any("learned residual (followers_triangle.pt)" in r for r in seen["rows"])
    assert "FF + PD, K_p = 7.5, K_d = 0.5" in seen["rows"]

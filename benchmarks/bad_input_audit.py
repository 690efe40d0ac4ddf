"""Audit the command-line bad inputs of ``tests/test_bad_inputs.py`` in any checkout, each as a real process.

    python benchmarks/bad_input_audit.py --json runs/audit_after.json
    git worktree add /tmp/old <commit> && python benchmarks/bad_input_audit.py --repo /tmp/old --json before.json

Every case runs the recipe as ``__main__`` (``runpy``, with its ``sys.argv``) in one child process of the audited
checkout (imports paid once), with a timeout, and is classed as ``clear`` (it exits non-zero with one ``error``
line naming the flag, field
or file), ``traceback`` (an exception escapes), ``unclear`` (exits non-zero, but the error does not name what
is wrong) or ``silent`` (returns, exits 0, or is still running at the timeout: accepted, training, or hung).
The fixture files (a tiny trained leader run, damaged checkpoints) are made by the audited checkout itself.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
TINY = ["max_frames=64", "eval_every_frames=64", "eval_episodes=2", "init_random_frames=32", "num_envs=4",
        "frames_per_batch=32", "hidden=16", "buffer_size=1000", "batch_size=16", "max_minutes=0"]


def token(needle: str) -> str:
    """What the error must name: a flag, a ``Config.field``, a file, or else the needle's first word."""
    for word in re.split(r"[\s:=]+", needle):
        if word.startswith("--") or re.match(r"[A-Z]\w*Config\.\w+", word) or word.endswith(".pt"):
            return re.match(r"[\w.\-]+", word).group(0)
    for word in ("min_start_target_dist", "spawn_margin", "frames_per_batch", "per_beta_start", "nosuchfield",
                 "max_frames", "nosuch", "use_ff", "residual", "seed", "reward", "batch_size", "nostudy", "hexagon",
                 "does not exist", "already holds", "not a run folder", "no checkpoint", "only ("):
        if word in needle:
            return word
    return needle.split()[0]


def make_files(repo: Path, root: Path, python: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(repo), "OMP_NUM_THREADS": "1"}
    run = root / "leader_run"
    subprocess.run([python, str(repo / "recipes" / "sac_leader.py"), "--run-dir", str(run), "--no-progress",
                    "--test-episodes", "2", "--set", *TINY], cwd=repo, env=env, capture_output=True, timeout=600)
    (root / "half_run").mkdir(exist_ok=True)
    if (run / "config.json").exists():
        (root / "half_run" / "config.json").write_text((run / "config.json").read_text())
    shipped = repo / "hhypidrl" / "assets" / "followers_triangle.pt"
    data = bytearray(shipped.read_bytes())
    for k in range(64):
        data[len(data) // 2 + k] ^= 0xFF
    (root / "flipped.pt").write_bytes(bytes(data))
    (root / "random.pt").write_bytes(bytes(range(256)) * 4)
    (root / "empty.pt").write_bytes(b"")
    return {"run": str(run), "half": str(root / "half_run"), "flipped": str(root / "flipped.pt"),
            "random": str(root / "random.pt"), "empty": str(root / "empty.pt"), "followers": str(shipped),
            "leader": str(repo / "hhypidrl" / "assets" / "leader.pt"), "new": str(root / "new_run"),
            "missing": str(root / "missing.pt"), "nostudy": str(root / "nostudy")}


def classify(outcome: str, out: str, name: str) -> str:
    if outcome in ("returned", "timeout", "exit0"):
        return "silent"
    if outcome == "raised":
        return "traceback"
    lines = [line for line in out.splitlines() if "error" in line.lower()]
    return "clear" if len(lines) == 1 and name.lower() in lines[0].lower() else "unclear"


RUNNER = r"""
import contextlib, io, json, os, runpy, signal, sys, tempfile, time
cases, recipes, timeout = json.loads(sys.argv[1]), sys.argv[2], float(sys.argv[3])
class Alarm(BaseException):
    pass
def on_alarm(*_):
    raise Alarm()
signal.signal(signal.SIGALRM, on_alarm)
for recipe, argv in cases:
    os.chdir(tempfile.mkdtemp())          # a fresh working folder: no case sees another's default run folder
    out, t0 = io.StringIO(), time.perf_counter()
    sys.argv = [f"{recipes}/{recipe}.py", *argv]
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            try:
                runpy.run_path(sys.argv[0], run_name="__main__")
                outcome = "returned"
            except SystemExit as err:
                outcome = "exit0" if err.code in (0, None) else "exit"
                if isinstance(err.code, str):
                    print(err.code)
            except Alarm:
                outcome = "timeout"
            except Exception as err:
                outcome = "raised"
                print(f"Traceback: {type(err).__name__}: {err}")
    except Alarm:
        outcome = "timeout"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    print(json.dumps({"outcome": outcome, "out": out.getvalue()[-2000:], "s": time.perf_counter() - t0}), flush=True)
"""


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repo", type=Path, default=HERE, help="checkout whose recipes are audited")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds before a case counts as silent")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    sys.path.insert(0, str(HERE / "tests"))
    from test_bad_inputs import CLI
    repo = args.repo.resolve()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        files = make_files(repo, Path(tmp), sys.executable)
        cases = [(recipe, argv_text.format(**files).split()) for recipe, argv_text, _ in CLI]
        env = {**os.environ, "PYTHONPATH": str(repo), "OMP_NUM_THREADS": "1"}
        proc = subprocess.run([sys.executable, "-c", RUNNER, json.dumps(cases), str(repo / "recipes"),
                               str(args.timeout)], cwd=tmp, env=env, capture_output=True, text=True)
    results = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith('{"outcome"')]
    if len(results) != len(CLI):
        raise SystemExit(f"error: the runner stopped after {len(results)} of {len(CLI)} cases:\n{proc.stderr[-2000:]}")
    rows = []
    for (recipe, argv_text, needle), res in zip(CLI, results):
        kind = classify(res["outcome"], res["out"], token(needle))
        rows.append({"recipe": recipe, "argv": argv_text, "class": kind, "outcome": res["outcome"], "s": res["s"],
                     "last_line": (res["out"].strip().splitlines() or [""])[-1][:200]})
        print(f"{kind:9s} {recipe} {argv_text}")
    counts = Counter(r["class"] for r in rows)
    report = {"repo": str(args.repo), "cases": len(rows), "counts": dict(counts),
              "clear_share": counts["clear"] / len(rows), "timeout_s": args.timeout,
              "wall_s": time.perf_counter() - t0, "rows": rows}
    return finish(report, ("cases", "counts", "clear_share", "wall_s"), args.json)


def finish(report: dict, summary_keys: tuple, json_path: Path | None) -> dict:
    """Print the report's summary keys and write the whole report to ``json_path`` (if given)."""
    print(json.dumps({k: report[k] for k in summary_keys}, indent=2))
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()

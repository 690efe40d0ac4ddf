"""Round 2 of the bad-input audit: the cases of ``benchmarks/bad_input_cases_round2.json``, each as a real recipe run.

    python benchmarks/bad_input_audit_round2.py --json runs/audit_round2.json
    python benchmarks/bad_input_audit_round2.py --only 3 17 42 --json runs/audit_round2_rerun.json   # some cases again

Reuses ``benchmarks/bad_input_audit.py`` (imported, not edited): its fixture files (``make_files``: a tiny trained
leader run, damaged checkpoints) and its classes (``classify``): ``clear`` (exits non-zero with exactly one line
holding ``error`` and that line names what ``expect`` says), ``traceback`` (an exception escapes, or the process
dies), ``unclear`` (exits non-zero, but the error does not name it, or there are several error lines) and ``silent``
(returns, exits 0, or is still running at the timeout). Three additions: exit code 1 without any error line is
``cli.run``'s "a result, but its target was missed" (the input was accepted), so it counts as silent; ``expect``
may list alternatives separated by ``|`` (any one named is enough); and an exit whose output holds ``Traceback (most
recent call last)`` counts as a traceback.

Each case is a ``{"recipe", "argv", "family", "expect"}`` object. ``argv`` is split like a shell line (``shlex``), so
a JSON value can be quoted and needs no doubled braces; ``{run}``, ``{half}``, ``{flipped}``, ``{random}``,
``{empty}``, ``{followers}``, ``{leader}``, ``{missing}``, ``{new}`` and ``{nostudy}`` are replaced by the paths
``make_files`` returns (nothing else in braces is touched).

Isolation and timing: one server process imports torch, TorchRL and every audited recipe's modules once (the
recipes are executed with ``run_name="__preimport__"``, so their ``main`` does not run), then forks one child per
case: the child gets its own fresh working folder, its own process group and its own stdout/stderr file, and runs the
recipe as ``__main__`` (``runpy``, with its ``sys.argv``) under a ``--timeout`` alarm; the server kills the child's
whole process group ``--grace`` seconds after that (a hang in C code that the alarm cannot interrupt). A case that
hit either limit is reported as a hang.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
CASES = HERE / "benchmarks" / "bad_input_cases_round2.json"


def _round1():
    """``benchmarks/bad_input_audit.py`` as a module (it is a script folder, not a package)."""
    spec = importlib.util.spec_from_file_location("bad_input_audit", HERE / "benchmarks" / "bad_input_audit.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


SERVER = r"""
import contextlib, io, json, os, runpy, signal, sys, tempfile, time, traceback
cases, recipes, timeout, grace, root, results = (json.loads(open(sys.argv[1]).read()), sys.argv[2], float(sys.argv[3]),
                                                 float(sys.argv[4]), sys.argv[5], sys.argv[6])
os.environ.setdefault("MPLBACKEND", "Agg")
for mod in ("torch", "torchrl", "tensordict", "numpy", "matplotlib", "matplotlib.pyplot", "hhypidrl", "hhypidrl.cli"):
    try:
        __import__(mod)
    except Exception:
        pass
for recipe in dict.fromkeys(c["recipe"] for c in cases):       # the recipes' own imports, without running main
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        try:
            runpy.run_path(f"{recipes}/{recipe}.py", run_name="__preimport__")
        except BaseException:
            pass

class Alarm(BaseException):
    pass

FIRED = []

def on_alarm(*_):
    FIRED.append(True)
    raise Alarm()

def child(case, out_path, res_path):
    os.setpgid(0, 0)
    fd = os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.chdir(tempfile.mkdtemp(dir=root))        # a fresh working folder: no case sees another's default run folder
    signal.signal(signal.SIGALRM, on_alarm)
    sys.argv = [f"{recipes}/{case['recipe']}.py", *case["args"]]
    t0 = time.perf_counter()
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        try:
            runpy.run_path(sys.argv[0], run_name="__main__")
            outcome = "returned"
        except SystemExit as err:
            outcome = "exit0" if err.code in (0, None) else "exit1" if err.code == 1 else "exit"
            if isinstance(err.code, str):
                outcome = "exit"
                print(err.code, file=sys.stderr)
        except Alarm:
            outcome = "timeout"
        except Exception as err:
            outcome = "raised"
            traceback.print_exc()
            print(f"Traceback: {type(err).__name__}: {err}", file=sys.stderr)
    except Alarm:
        outcome = "timeout"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    if FIRED:                                    # the alarm, turned into another exception by code it went through
        outcome = "timeout"
    s = time.perf_counter() - t0
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    with open(res_path, "w") as f:
        json.dump({"outcome": outcome, "s": s}, f)
    os._exit(0)

with open(results, "a") as log:
    for case in cases:
        out_path, res_path = f"{root}/case{case['index']}.out", f"{root}/case{case['index']}.res"
        sys.stdout.flush()
        sys.stderr.flush()
        t0 = time.perf_counter()
        pid = os.fork()
        if pid == 0:
            try:
                child(case, out_path, res_path)
            finally:
                os._exit(70)
        outcome, status = None, None
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if time.perf_counter() - t0 > timeout + grace:
                for kill in (lambda: os.killpg(pid, signal.SIGKILL), lambda: os.kill(pid, signal.SIGKILL)):
                    try:
                        kill()
                    except OSError:
                        pass
                os.waitpid(pid, 0)
                outcome = "killed"
                break
            time.sleep(0.05)
        try:
            os.killpg(pid, signal.SIGKILL)             # whatever the case left running (a Ray worker, a subprocess)
        except OSError:
            pass
        res = {"outcome": outcome or "crashed", "s": time.perf_counter() - t0}
        if outcome is None and os.path.exists(res_path):
            res = json.load(open(res_path))
        elif outcome is None:
            res["status"] = status
        try:
            with open(out_path, errors="replace") as f:
                text = f.read()
        except OSError:
            text = ""
        res.update(index=case["index"], out=text[-6000:])
        log.write(json.dumps(res) + "\n")
        log.flush()
"""


def substitute(argv: str, files: dict) -> list[str]:
    """The argument list of one case: placeholders replaced, then split like a shell line."""
    for key, value in files.items():
        argv = argv.replace("{" + key + "}", value)
    return shlex.split(argv)


NOISE = ("resource_tracker", "warnings.warn(")
ANSI = re.compile(r"\x1b\[[0-9;]*m")


def meaningful_lines(out: str) -> list[str]:
    """The output's non-empty lines without colour codes and without the multiprocessing tracker's shutdown noise."""
    return [ANSI.sub("", line) for line in out.splitlines() if line.strip() and not any(n in line for n in NOISE)]


def error_line(out: str) -> str:
    """The line a user reads as the error: the last one holding ``error`` (or ``Traceback:``), else the last line."""
    lines = meaningful_lines(out)
    for line in reversed(lines):
        if line.startswith("Traceback: "):
            return line[len("Traceback: "):][:300]
    for line in reversed(lines):
        if "error" in line.lower():
            return line[:300]
    return (lines or [""])[-1][:300]


def classify_case(round1, outcome: str, out: str, expect: str) -> str:
    """Round 1's ``classify``, with ``|`` alternatives in ``expect``; a printed traceback or a dead process counts as
    a traceback, a killed hang as a timeout."""
    outcome = {"killed": "timeout", "crashed": "raised"}.get(outcome, outcome)
    if outcome == "exit1":      # cli.run's "a result, but its target was missed" (or a checker's failure): no error
        outcome = "exit" if any("error" in line.lower() for line in out.splitlines()) else "exit0"
    if outcome == "exit" and "Traceback (most recent call last)" in out:
        outcome = "raised"
    kinds = [round1.classify(outcome, out, name.strip()) for name in expect.split("|") if name.strip()]
    return "clear" if "clear" in kinds else kinds[0]


def run_cases(cases: list[dict], files: dict, repo: Path, root: Path, timeout: float, grace: float) -> dict[int, dict]:
    """Run ``cases`` (each with ``index`` and ``args``) in the fork server; restart it past a case that killed it."""
    env = {**os.environ, "PYTHONPATH": str(repo), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    results: dict[int, dict] = {}
    by_index = {c["index"]: c for c in cases}
    pending = list(cases)
    log = root / "results.jsonl"
    while pending:
        todo = root / "todo.json"
        todo.write_text(json.dumps(pending))
        proc = subprocess.run([sys.executable, "-c", SERVER, str(todo), str(repo / "recipes"), str(timeout), str(grace),
                               str(root), str(log)], cwd=root, env=env, capture_output=True, text=True)
        if log.exists():
            for line in log.read_text().splitlines():
                res = json.loads(line)
                if res["index"] not in results:
                    results[res["index"]] = res
                    c = by_index[res["index"]]
                    print(f"[{res['index']:3d}] {res['outcome']:8s} {res['s']:5.1f} s  {c['recipe']} {c['argv']}",
                          flush=True)
        left = [c for c in pending if c["index"] not in results]
        if left and len(left) == len(pending):            # the server died before its first case: that case is the cause
            results[left[0]["index"]] = {"index": left[0]["index"], "outcome": "crashed", "s": 0.0,
                                         "out": f"the runner itself died: rc {proc.returncode}\n{proc.stderr[-3000:]}"}
            left = left[1:]
        pending = left
    return results


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repo", type=Path, default=HERE, help="checkout whose recipes are audited")
    p.add_argument("--cases", type=Path, default=CASES, help="the JSON list of cases")
    p.add_argument("--only", type=int, nargs="+", default=None, metavar="INDEX", help="run only these cases (0-based)")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds before a case counts as silent (a hang)")
    p.add_argument("--grace", type=float, default=15.0, help="seconds after --timeout before the child is killed")
    p.add_argument("--json", type=Path, default=None, help="write the report here")
    p.add_argument("--reuse", type=Path, default=None, metavar="REPORT",
                   help="take the rows of an earlier report for the cases whose recipe, argv and expect are unchanged; "
                        "run only the new or changed ones")
    args = p.parse_args(argv)
    if args.json is not None and args.json.suffix != ".json":
        p.error(f"--json: {str(args.json)!r} must end in .json")
    round1 = _round1()
    spec = json.loads(args.cases.read_text())
    for k, c in enumerate(spec):
        missing = {"recipe", "argv", "family", "expect"} - set(c)
        if missing:
            raise SystemExit(f"error: {args.cases} case {k} lacks {sorted(missing)}")
    repo = args.repo.resolve()
    t0 = time.perf_counter()
    chosen = list(range(len(spec))) if args.only is None else args.only
    reused: dict[int, dict] = {}
    if args.reuse is not None:
        old = {(r["recipe"], r["argv"], r["expect"]): r for r in json.loads(args.reuse.read_text())["rows"]}
        for k in chosen:
            row = old.get((spec[k]["recipe"], spec[k]["argv"], spec[k]["expect"]))
            if row is not None:
                reused[k] = {**row, "index": k, "family": spec[k]["family"], "reused": True}
    to_run = [k for k in chosen if k not in reused]
    results: dict[int, dict] = {}
    cases = []
    if to_run:
        with tempfile.TemporaryDirectory(prefix="bad_input_round2_") as tmp:
            root = Path(tmp)
            (root / "files").mkdir()
            files = round1.make_files(repo, root / "files", sys.executable)
            if not (Path(files["run"]) / "best.pt").exists():
                raise SystemExit("error: the fixture leader run was not trained (make_files); nothing can be audited")
            cases = [{**spec[k], "index": k, "args": substitute(spec[k]["argv"], files)} for k in to_run]
            work = root / "work"
            work.mkdir()
            results = run_cases(cases, files, repo, work, args.timeout, args.grace)
    rows = []
    for c in cases:
        res = results[c["index"]]
        kind = classify_case(round1, res["outcome"], res["out"], c["expect"])
        tail = meaningful_lines(res["out"])[-8:]
        rows.append({"index": c["index"], "recipe": c["recipe"], "argv": c["argv"], "family": c["family"],
                     "expect": c["expect"], "class": kind, "outcome": res["outcome"],
                     "hang": res["outcome"] in ("timeout", "killed"), "s": round(res["s"], 2),
                     "error_line": error_line(res["out"]), "tail": tail})
    rows = sorted(rows + list(reused.values()), key=lambda r: r["index"])
    counts = Counter(r["class"] for r in rows)
    by_family: dict[str, Counter] = defaultdict(Counter)
    by_recipe: dict[str, Counter] = defaultdict(Counter)
    for r in rows:
        by_family[r["family"]][r["class"]] += 1
        by_recipe[r["recipe"]][r["class"]] += 1
    report = {"repo": str(args.repo), "cases_file": str(args.cases), "cases": len(rows), "reused": len(reused),
              "counts": {k: counts.get(k, 0) for k in ("clear", "traceback", "unclear", "silent")},
              "hangs": sum(r["hang"] for r in rows),
              "clear_share": counts["clear"] / len(rows) if rows else 0.0, "timeout_s": args.timeout,
              "wall_s": round(time.perf_counter() - t0, 1),
              "by_family": {f: dict(v) for f, v in sorted(by_family.items())},
              "by_recipe": {f: dict(v) for f, v in sorted(by_recipe.items())}, "rows": rows}
    for r in rows:
        if r["class"] != "clear":
            print(f"{r['class']:9s} [{r['index']:3d}] {r['recipe']} {r['argv']}\n          -> {r['error_line']}")
    return round1.finish(report, ("cases", "counts", "hangs", "clear_share", "wall_s"), args.json)


if __name__ == "__main__":
    main()

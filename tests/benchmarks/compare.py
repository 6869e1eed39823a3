"""Benchmarks side by side: the same benchmark on a base commit and on the working tree, in one run.

A refactor must leave every figure within noise, and figures taken on different days on a shared
2-core machine are not comparable. So this runs both trees now, interleaved: for each benchmark and
round, the base and then the head (the order swaps every round, so a machine that slows down over the
run does not favour one side), and prints their outputs in two columns, lines with the same label
aligned (numbers are ignored when matching lines, so ``p99 0.61 ms`` meets ``p99 0.75 ms``).

The base tree is a detached ``git worktree`` of ``--base`` in a temporary folder, removed afterwards.
Both trees run with this venv's interpreter; ``PYTHONPATH`` puts each tree's packages first (the
editable install's finder comes after the path entries), and each benchmark's own subprocesses
inherit it.

    .venv/bin/python tests/benchmarks/compare.py --base 1425d67 kinematics tick bus
    .venv/bin/python tests/benchmarks/compare.py --base main~5 --rounds 2 -a tick="--seconds 5" tick
"""

from __future__ import annotations

import argparse
import difflib
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[2]
_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?", re.IGNORECASE)


@dataclass(frozen=True)
class Run:
    """One benchmark run on one tree."""

    tree: str
    lines: tuple[str, ...]
    seconds: float
    returncode: int


def bench_path(tree: Path, name: str) -> Path:
    """``tick`` -> ``<tree>/tests/benchmarks/bench_tick.py``."""
    return tree / "tests" / "benchmarks" / f"bench_{name}.py"


def run_bench(tree: Path, label: str, name: str, args: list[str], *, timeout_s: float) -> Run:
    """Run one benchmark with ``tree``'s packages first on the path; its output, never raised on failure."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, str(bench_path(tree, name)), *args],
        cwd=tree, env=env, capture_output=True, text=True, timeout=timeout_s, check=False,
    )
    lines = proc.stdout.splitlines()
    if proc.returncode != 0:
        lines += [f"!! exit {proc.returncode}", *proc.stderr.splitlines()[-15:]]
    return Run(tree=label, lines=tuple(lines), seconds=time.monotonic() - t0, returncode=proc.returncode)


def _label(line: str) -> str:
    return " ".join(_NUMBER.sub("#", line).split())  # column widths move with the figures


def side_by_side(left: Run, right: Run, *, width: int) -> list[str]:
    """Two columns, the lines whose labels match (numbers aside) on one row; the rest on rows of their own."""
    col = max(20, (width - 3) // 2)
    out = [f"{left.tree[:col]:<{col}} | {right.tree[:col]}", f"{'-' * col}-+-{'-' * col}"]
    matcher = difflib.SequenceMatcher(a=[_label(x) for x in left.lines], b=[_label(x) for x in right.lines],
                                      autojunk=False)
    for op, a0, a1, b0, b1 in matcher.get_opcodes():
        rows = max(a1 - a0, b1 - b0)
        for k in range(rows):
            a = left.lines[a0 + k] if a0 + k < a1 else ""
            b = right.lines[b0 + k] if b0 + k < b1 else ""
            mark = "|" if op == "equal" and a == b else "*" if op == "equal" else "?"
            out.append(f"{a[:col]:<{col}} {mark} {b[:col]}")
    return out


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("benches", nargs="+", help="benchmark names: bench_<name>.py under tests/benchmarks")
    p.add_argument("--base", required=True, help="the commit (or ref) to compare the working tree against")
    p.add_argument("--rounds", type=int, default=1, help="interleaved rounds of each benchmark (>= 1)")
    p.add_argument("-a", "--args", action="append", default=[], metavar='NAME="ARGS"',
                   help='arguments for one benchmark, e.g. -a tick="--seconds 5" (repeatable)')
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds one benchmark run may take")
    p.add_argument("--width", type=int, default=shutil.get_terminal_size((200, 40)).columns)
    ns = p.parse_args(argv)
    if ns.rounds < 1:
        p.error(f"--rounds must be >= 1, got {ns.rounds}")
    per: dict[str, list[str]] = {}
    for item in ns.args:
        name, sep, rest = item.partition("=")
        if not sep or name not in ns.benches:
            p.error(f"-a/--args wants NAME=\"ARGS\" with NAME one of {ns.benches}, got {item!r}")
        per[name] = shlex.split(rest)
    ns.per = per
    return ns


def main(argv: list[str] | None = None) -> int:
    ns = _parse_args(argv)
    for name in ns.benches:
        if not bench_path(ROOT, name).is_file():
            print(f"no benchmark {name!r}: {bench_path(ROOT, name)} does not exist", file=sys.stderr)
            return 2
    base = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", f"{ns.base}^{{commit}}"],
                          capture_output=True, text=True, check=False)
    if base.returncode != 0:
        print(f"--base {ns.base!r} is not a commit here: {base.stderr.strip()}", file=sys.stderr)
        return 2
    base_sha = base.stdout.strip()
    head_sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, check=True).stdout.strip()
    head_label = f"head {head_sha}{' + uncommitted changes' if dirty else ''}"
    print(f"machine: {platform.node()}, {os.cpu_count()} cores, {platform.platform()}, "
          f"Python {platform.python_version()}; load {os.getloadavg()[0]:.2f} at start")
    with tempfile.TemporaryDirectory(prefix="milr-base-") as tmp:
        base_tree = Path(tmp) / "tree"
        git = ["git", "-C", str(ROOT), "worktree"]
        subprocess.run([*git, "add", "--detach", "--quiet", str(base_tree), base_sha], check=True)
        failed = False
        try:
            total = len(ns.benches) * ns.rounds * 2
            with tqdm(total=total, desc="benchmarks", unit="run", file=sys.stderr,
                      disable=not sys.stderr.isatty()) as bar:
                for name in ns.benches:
                    args = ns.per.get(name, [])
                    for r in range(ns.rounds):
                        sides = [(base_tree, f"base {base_sha}"), (ROOT, head_label)]
                        if not bench_path(base_tree, name).is_file():
                            sides = sides[1:]
                        runs: dict[str, Run] = {}
                        for tree, label in sides if r % 2 == 0 else sides[::-1]:
                            bar.set_postfix_str(f"{name} round {r + 1}: {label.split()[0]}")
                            runs[label] = run_bench(tree, label, name, args, timeout_s=ns.timeout)
                            failed |= runs[label].returncode != 0
                            bar.update(1)
                        left = runs.get(f"base {base_sha}",
                                        Run(f"base {base_sha}", ("(no such benchmark there)",), 0.0, 0))
                        right = runs[head_label]
                        tqdm.write(f"\n== bench_{name}.py {' '.join(args)}  round {r + 1} of {ns.rounds} "
                                   f"({left.seconds:.0f} s | {right.seconds:.0f} s)")
                        for line in side_by_side(left, right, width=ns.width):
                            tqdm.write(line)
        finally:
            subprocess.run([*git, "remove", "--force", str(base_tree)], check=False)
    print("legend: '|' same line, '*' same label with other figures, '?' a line only one side printed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

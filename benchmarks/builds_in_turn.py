"""One benchmark on two builds, run in turn, so that both see the same minutes of a shared machine
(whose speed varies up to twice from one minute to the next): the base build is checked out in a
temporary git worktree, this tree's benchmark script runs on each build's code in turn, and each
run's last lines are printed under its build's name.

Run: python benchmarks/builds_in_turn.py --base 1063b15 --runs 4 -- bench_worker.py --seconds 3
     python benchmarks/builds_in_turn.py --base 1063b15 --runs 2 -- soak.py --axles 24 --minutes 0.5
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


def _cache_dir(tree: Path) -> str:
    """A numba cache of the tree's own sources (a hash of its adhesion/*.py)."""
    sources = sorted((tree / "adhesion").rglob("*.py"))
    digest = hashlib.sha1(b"".join(p.read_bytes() for p in sources)).hexdigest()[:12]
    return str(tree / ".numba_cache" / digest)


def run(tree: Path, script: str, args: list[str], tail: int) -> str:
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=_cache_dir(tree), MPLBACKEND="Agg")
    # this tree's script (it may have been mended since the base), the tree's code (PYTHONPATH)
    done = subprocess.run(
        [sys.executable, str(HERE / "benchmarks" / script), *args],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    lines = (done.stdout + (done.stderr if done.returncode else "")).strip().splitlines()
    return "\n".join(lines[-tail:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the other build: a commit, tag or branch")
    ap.add_argument("--runs", type=int, default=3, help="runs of each build, in turn")
    ap.add_argument("--tail", type=int, default=4, help="last lines of each run's output shown")
    ap.add_argument("benchmark", nargs=argparse.REMAINDER, help="-- SCRIPT [ARGS]: a script of benchmarks/")
    args = ap.parse_args(argv)
    bench = [a for a in args.benchmark if a != "--"]
    if not bench or not (HERE / "benchmarks" / bench[0]).is_file():
        ap.error(f"benchmark: a script of {HERE / 'benchmarks'} after --, got {bench[:1]}")
    with tempfile.TemporaryDirectory(prefix="adhesion-base-") as tmp:
        base = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(HERE), "worktree", "add", "--detach", "-q", str(base), args.base], check=True)
        try:
            for i in range(args.runs):
                for name, tree in (("base", base), ("this", HERE)):
                    print(f"--- {name} ({args.base if name == 'base' else 'working tree'}), run {i + 1}", flush=True)
                    print(run(tree, bench[0], bench[1:], args.tail), flush=True)
        finally:
            subprocess.run(["git", "-C", str(HERE), "worktree", "remove", "--force", str(base)], check=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

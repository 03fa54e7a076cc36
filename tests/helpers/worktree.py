"""Another revision's source tree, for benchmarks that run it side by side with this one."""

from __future__ import annotations

import contextlib
import os
import pickle
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: The packages' source folders, first on ``sys.path`` of a worker run in a tree.
SRC_DIRS = ("common/src", "edge/src", "planner/src", "arm_bridge/src", "src")


@contextlib.contextmanager
def revision_tree(rev: str, where: Path, who: str) -> Iterator[Path | None]:
    """A ``git worktree`` of ``rev`` at ``where``, removed on exit; None (and why, printed as
    ``who``) when git cannot make one."""
    try:
        subprocess.run(
            ["git", "worktree", "add", "--detach", "-q", str(where), rev],
            cwd=ROOT, check=True, capture_output=True,
        )  # fmt: skip
    except (OSError, subprocess.CalledProcessError) as e:
        print(f"{who}: no git worktree of {rev} ({e})")
        yield None
        return
    try:
        yield where
    finally:
        subprocess.run(
            ["git", "worktree", "remove", "--force", str(where)],
            cwd=ROOT, check=False, capture_output=True,
        )  # fmt: skip


def run_in_tree(tree: Path, code: str, args: tuple, tmp: Path) -> object:
    """Run ``code`` in its own process on ``tree``'s sources and return what it wrote.

    The worker reads ``(*args, out_path)`` pickled in the file named by ``sys.argv[1]`` and
    pickles its result to ``out_path``.
    """
    job, out = tmp / "job.pkl", tmp / "out.pkl"
    job.write_bytes(pickle.dumps((*args, str(out))))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(str(tree / d) for d in SRC_DIRS))
    subprocess.run([sys.executable, "-c", code, str(job)], check=True, env=env, cwd=tree)
    return pickle.loads(out.read_bytes())

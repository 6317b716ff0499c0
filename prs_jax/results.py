"""Provenance for result tables: every file in experiments/results names its command and commit."""

from __future__ import annotations

import csv
import datetime
import io
import shlex
import subprocess
import sys
from pathlib import Path

from prs_jax.mesh.io import atomic_write_bytes


def git_commit(short: bool = True) -> str:
    """The current commit (``unknown`` outside a git checkout); ``+dirty`` when tracked files
    have uncommitted changes. Result files (``experiments/results/``) do not count: a script that
    draws its figure before it writes its table would otherwise stamp its own output dirty."""
    args = ["git", "rev-parse"] + (["--short"] if short else []) + ["HEAD"]
    try:
        here = Path(__file__).resolve().parent
        commit = subprocess.run(args, capture_output=True, text=True, check=True, cwd=here,
                                timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ":(top)", ":(top,exclude)experiments/results"],
                               capture_output=True, text=True, cwd=here, timeout=10).stdout.strip()
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired):
        return "unknown"
    return commit + ("+dirty" if dirty else "")


def write_csv(path, rows: list[dict]) -> None:
    """Write ``rows`` as CSV atomically (the folder is created): the columns are the union of
    the rows' keys in first-seen order, missing or None values are empty. Rewriting after every
    row is how the benchmark and batch runs keep what they did when interrupted."""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue().encode())


def command_line(argv=None, prog: str | None = None) -> str:
    """How the running script was invoked (``python script.py args``); ``prog`` replaces
    ``sys.argv[0]`` (for a ``main(argv)`` called in-process, e.g. from a test)."""
    return "python " + shlex.join([prog or sys.argv[0]] + list(sys.argv[1:] if argv is None else argv))


def write_markdown(path, title: str, description: str, body: str, *, argv=None, prog: str | None = None) -> str:
    """Write a results table with its command, commit and date, atomically (a reader never sees
    half a file, so it can be rewritten after every row); returns the text."""
    text = (f"# {title}\n\nCommand: `{command_line(argv, prog)}`  \nCommit: `{git_commit()}`  \n"
            f"Date: {datetime.date.today().isoformat()}  \n{description}\n\n{body}\n")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, text.encode())
    return text

"""Provenance for result tables: every file in experiments/results names its command and commit."""

from __future__ import annotations

import csv
import datetime
import subprocess
import sys
from pathlib import Path


def git_commit(short: bool = True) -> str:
    """The current commit (``unknown`` outside a git checkout); ``+dirty`` when uncommitted."""
    args = ["git", "rev-parse"] + (["--short"] if short else []) + ["HEAD"]
    try:
        here = Path(__file__).resolve().parent
        commit = subprocess.run(args, capture_output=True, text=True, check=True, cwd=here,
                                timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, cwd=here, timeout=10).stdout.strip()
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired):
        return "unknown"
    return commit + ("+dirty" if dirty else "")


def write_csv(path, rows: list[dict]) -> None:
    """Write ``rows`` (dicts with the same keys) as CSV, creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else [])
        w.writeheader()
        w.writerows(rows)


def command_line(argv=None) -> str:
    """How the running script was invoked (``python script.py args``)."""
    return "python " + " ".join([sys.argv[0]] + list(sys.argv[1:] if argv is None else argv))


def write_markdown(path, title: str, description: str, body: str, *, argv=None) -> str:
    """Write a results table with its command, commit and date; returns the text."""
    text = (f"# {title}\n\nCommand: `{command_line(argv)}`  \nCommit: `{git_commit()}`  \n"
            f"Date: {datetime.date.today().isoformat()}  \n{description}\n\n{body}\n")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return text

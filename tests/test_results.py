"""Result files name the command that made them, in a form a shell runs again as it was given."""

import shlex

from prs_jax.results import command_line


def test_command_line_quotes_arguments_with_spaces_and_quotes():
    args = ["--label", "the collapse's memo, 2ad96c9", "--out", "a b/c.md"]
    line = command_line(args, prog="experiments/compare_real.py")
    assert shlex.split(line) == ["python", "experiments/compare_real.py", *args]

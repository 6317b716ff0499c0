"""The ``prs`` command line: the parser and the error handling of every subcommand.

Every subcommand reports bad input as one line on stderr (``prs: error: ...``) and exits with a
non-zero code: 2 for bad arguments or input, 1 for internal failures. An internal failure (an
unexpected exception, i.e. a bug or an environment problem) is also one line, naming the command
and the exception; ``prs --debug COMMAND ...`` shows the full traceback instead.

The subcommands live one family per module of this package and each registers its own parser
(``register(sub)``); :func:`build_parser` lists them, in the order ``prs --help`` shows them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import prs_jax.cli.bench as bench
import prs_jax.cli.data as data
import prs_jax.cli.evaluate as evaluate
import prs_jax.cli.mc as mc
import prs_jax.cli.remesh as remesh
import prs_jax.cli.train as train
from prs_jax.cli.errors import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED, _resource_message, _user_errors

COMMANDS = (remesh, mc, evaluate, bench, data, train)
"""The subcommand modules, each with ``register(sub)``, in ``prs --help`` order (after ``info``)."""


def _cmd_info(args) -> int:
    from prs_jax.mesh import format_info, load_mesh, mesh_info

    verts, faces = load_mesh(args.mesh)
    info = mesh_info(verts, faces, angle_deg=args.angle)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(format_info(info, name=str(args.mesh)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="prs",
        description="PRS: learned sharp-feature priors for resolution-free surface remeshing.")
    parser.add_argument("--version", action="version",
                        version=f"prs_jax {__import__('prs_jax').__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback when a command fails unexpectedly")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("info", help="print statistics of a mesh file")
    p.add_argument("mesh", help="mesh file (OBJ, PLY, STL, OFF, GLB)")
    p.add_argument("--angle", type=float, default=30.0,
                   help="dihedral angle threshold for sharp edges, degrees (default 30)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=_cmd_info, uses_jax=False)   # numpy only: answers in about a second

    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv=None) -> int:
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if getattr(args, "uses_jax", True):   # importing jax costs ~1.4 s; `info` never needs it
            from prs_jax.runtime import enable_compilation_cache

            enable_compilation_cache()
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("prs: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:   # `prs info MESH | head`: the reader left; not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())   # so that flushing stdout at exit stays quiet
        return 128 + 13                         # what a shell reports for SIGPIPE
    except Exception as exc:  # noqa: BLE001 - every failure becomes one line unless --debug
        resource = _resource_message(exc)
        user_error = resource is not None or isinstance(exc, _user_errors())
        if args.debug and not user_error:
            raise
        text = resource or str(exc).strip()
        msg = text.splitlines()[0] if text else type(exc).__name__
        if user_error:
            print(f"prs: error: {msg}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"prs: internal error in '{args.command}': {type(exc).__name__}: {msg} "
              f"(run 'prs --debug {args.command} ...' for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


def _terminate(signum, frame):
    raise KeyboardInterrupt   # SIGTERM is handled as Ctrl-C: the same clean stop


def run() -> None:
    """The ``prs`` executable: :func:`main`, with SIGTERM treated as Ctrl-C, and an interrupted
    run leaving at once. JAX's compile threads (the background warm-up) may still run after an
    interrupt, and a normal interpreter shutdown with them alive can crash (a segfault or
    ``terminate called ...``); the streams are flushed and the process exits with 130."""
    import signal

    signal.signal(signal.SIGTERM, _terminate)
    code = main()
    if code == EXIT_INTERRUPTED:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed pipe: nothing left to say
                pass
        os._exit(EXIT_INTERRUPTED)
    sys.exit(code)


if __name__ == "__main__":
    run()

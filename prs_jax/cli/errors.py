"""The errors of the ``prs`` command line and what each exits with.

Bad input or arguments exit 2 with one line (``prs: error: ...``); running out of a resource
(memory, disk, a path below a file) is bad input too, with a line that says what to do; an
interrupt exits 130; anything else is an internal failure, one line and exit 1.
"""

from __future__ import annotations

EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 1
EXIT_INTERRUPTED = 130


class CLIError(Exception):
    """An error to report as one line with exit code 2."""


def _user_errors() -> tuple:
    """Exception types that mean bad input (one line, exit 2), imported lazily."""
    import sys as _sys

    from prs_jax.mesh.host import MeshError

    types = [MeshError, CLIError, FileNotFoundError, PermissionError, IsADirectoryError]
    if "prs_jax.priors" in _sys.modules:
        types.append(_sys.modules["prs_jax.priors"].PriorsError)
    if "prs_jax.train.trainer" in _sys.modules:
        types.append(_sys.modules["prs_jax.train.trainer"].CheckpointError)
    if "prs_jax.train.data" in _sys.modules:
        types.append(_sys.modules["prs_jax.train.data"].DataError)
    return tuple(types)


def _resource_message(exc: BaseException) -> str | None:
    """A one-line message the user can act on for running out of a resource (memory, disk, a
    file-size limit, a path that is not a folder), or None for other failures."""
    import errno

    if isinstance(exc, MemoryError):
        return ("out of memory: the mesh needs more than this machine (or its address-space limit) "
                "allows; use a lower resolution, a machine with more memory, or a batch on a cluster (--ray)")
    if isinstance(exc, NotADirectoryError):
        return f"{exc.filename or exc}: a part of this path is a file, not a folder; choose another output"
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        what = {errno.ENOSPC: "no space left on the device", errno.EFBIG: "the file is larger than allowed here",
                errno.EDQUOT: "the disk quota is exceeded"}[exc.errno]
        return (f"cannot write {exc.filename or 'the output'}: {what}; free some space or write elsewhere "
                "(nothing was left half written)")
    return None

"""Process-wide JAX settings shared by the command line, tests and scripts.

:func:`enable_compilation_cache` turns on JAX's persistent compilation cache, so a second
``prs`` call (or a second test worker) loads compiled stages from disk instead of recompiling
them. The folder is ``$PRS_JAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/prs_jax/jax`` (by default
``~/.cache/prs_jax/jax``); ``PRS_JAX_CACHE_DIR=off`` disables it.

:func:`exported_jit` is ``jax.jit`` plus a second cache in the same folder (``exports/``), for
what the compilation cache cannot keep. Every new process still traces each jitted function in
Python and lowers it to StableHLO before it can look its executable up: about 2 s of a warm
100k-face ``prs remesh`` call (flip sets 0.6 s, postprocess 0.6 s, snap 0.3 s, invariant check
0.3 s, ...), all of it holding the GIL. On the first call with a new signature (the dynamic
arguments' tree, shapes, dtypes and weak types, and the static arguments' values) the function
is exported (:func:`jax.export.export`) and the serialized program written to
``exports/<version>/``; a later process deserializes it (milliseconds) and calls it, so only
the cached XLA executable is loaded. ``<version>`` hashes the jax and jaxlib versions, the backend and the
source of every ``prs_jax`` module, so an edited checkout never runs a program exported from
older code. Anything that goes wrong on the way (no cache folder, an unreadable or corrupt
file, a static argument without a stable ``repr`` such as a function, an argument being
traced, ``flatbuffers`` missing) falls back to the plain ``jax.jit`` call: the same function,
so the same result; so does an export that fails when called (the plain jit then runs that call
again and every later one). It is active only in processes that called
:func:`enable_compilation_cache` (the CLI, the tests). Pytree classes in the signatures
register themselves with :func:`register_pytree_class`, so exported programs rebuild them.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import re
import sys
import threading
import warnings
import zlib
from pathlib import Path

# Cache every compilation that takes longer than this (JAX's default, 1 s, misses most stages).
MIN_COMPILE_SECONDS_TO_CACHE = 0.1


def compilation_cache_dir() -> Path | None:
    """The folder the cache uses, or None when disabled by ``PRS_JAX_CACHE_DIR=off``."""
    env = os.environ.get("PRS_JAX_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("off", "0", "none", "") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "prs_jax" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`compilation_cache_dir`.

    Returns the folder, or None when disabled or not writable (then JAX compiles as usual).
    Call before the first compilation.
    """
    import jax  # lazy: `prs --help` must not pay for importing jax

    folder = compilation_cache_dir()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    global _EXPORT_DIR
    _EXPORT_DIR = folder / "exports"
    _install_cache_healer(folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS_TO_CACHE)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # No size cap: JAX's LRU eviction (active when the filelock package is importable, which Ray
    # brings in) races between processes sharing the folder (batch --jobs N, test workers) and
    # warns "Error writing persistent compilation cache entry ... FileNotFoundError ...-atime".
    # The cache stays unbounded (a few hundred MB here); delete the folder to reclaim it.
    return folder


_CACHE_READ_ERROR = re.compile(r"Error reading persistent compilation cache entry for '([^']+)'")
_HEALER: list = []      # [folder, the showwarning it wraps] once installed


def _readable(blob: bytes) -> bool:
    """Whether a compilation-cache entry decompresses (JAX writes zlib, or zstd when zstandard is
    installed)."""
    try:
        zlib.decompress(blob)
        return True
    except zlib.error:
        pass
    try:
        import zstandard  # lazy: optional; JAX uses it only when installed
    except ImportError:
        return False
    try:
        zstandard.ZstdDecompressor().decompressobj().decompress(blob)
        return True
    except zstandard.ZstdError:
        return False


def heal_cache_entries(folder: Path, name: str) -> int:
    """Delete the entries of JAX's compilation cache in ``folder`` for the function ``name`` that
    do not decompress (and their access-time files); returns how many. JAX reads a damaged entry,
    warns, recompiles, and then keeps the damaged file (it never overwrites an entry), so every
    later run would warn and recompile again; with the file gone, the recompile stores it anew."""
    removed = 0
    for path in Path(folder).glob(f"{name}-*-cache"):
        try:
            if _readable(path.read_bytes()):
                continue
            path.unlink()
            removed += 1
            atime = path.with_name(path.name[: -len("-cache")] + "-atime")
            atime.unlink(missing_ok=True)
        except OSError:
            continue
    return removed


def _install_cache_healer(folder: Path) -> None:
    """Turn JAX's "Error reading persistent compilation cache entry" warning into one line of
    ours and the removal of the damaged entry (:func:`heal_cache_entries`). Other warnings are
    shown as before."""
    if _HEALER:
        _HEALER[0] = folder
        return
    original = warnings.showwarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        m = _CACHE_READ_ERROR.search(str(message))
        if m is None:
            return original(message, category, filename, lineno, file, line)
        n = heal_cache_entries(_HEALER[0], m.group(1))
        print(f"prs: a damaged compilation-cache entry for {m.group(1)} was {'removed' if n else 'found'}; "
              "it is compiled again and stored anew", file=sys.stderr, flush=True)

    _HEALER[:] = [folder, original]
    warnings.showwarning = showwarning


_EXPORT_DIR: Path | None = None       # set by enable_compilation_cache
_LIBRARY_CACHE_DONE = False


def ensure_compilation_cache() -> None:
    """The library's entry points (:func:`prs_jax.remesh.pipeline.remesh`) call this, so that a
    script is as fast as the CLI on a second run: the persistent cache is switched on once per
    process, with the CLI's folder and switch (``PRS_JAX_CACHE_DIR``, ``off`` to disable),
    unless the caller already pointed JAX's cache somewhere itself."""
    global _LIBRARY_CACHE_DONE
    if _LIBRARY_CACHE_DONE:
        return
    _LIBRARY_CACHE_DONE = True
    import jax  # lazy: `prs --help` must not pay for importing jax

    if _EXPORT_DIR is None and not jax.config.jax_compilation_cache_dir:
        enable_compilation_cache()
_VERSION: str | None = None


def register_pytree_class(cls, name: str) -> None:
    """Let exported programs serialize the pytree class ``cls`` (its static fields pickled)."""
    import jax  # lazy: `prs --help` imports this module and must not pay for jax

    try:
        jax.export.register_pytree_node_serialization(
            cls, serialized_name=f"prs_jax.{name}", serialize_auxdata=pickle.dumps,
            deserialize_auxdata=pickle.loads)
    except Exception:   # already registered (a module reloaded), or an older jax: no export
        pass


def code_version() -> str:
    """Hash of jax, jaxlib, the backend, the x64 setting and every prs_jax source file
    (computed once per process)."""
    global _VERSION
    if _VERSION is None:
        import jax  # lazy: `prs --help` imports this module and must not pay for jax
        import jaxlib  # lazy: `prs --help` imports this module and must not pay for jax

        # the backend too: a cache folder shared by a CPU and a GPU machine keeps both apart
        device = jax.devices()[0]
        h = hashlib.sha256(f"{jax.__version__} {jaxlib.__version__} {device.platform} "
                           f"{device.device_kind} x64={jax.config.jax_enable_x64}".encode())
        root = Path(__file__).resolve().parent
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
        _VERSION = h.hexdigest()[:16]
    return _VERSION


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):     # not Linux
        return os.cpu_count() or 1


def host_threads() -> int:
    """Threads for the work a process splits across cores (the priors' batches, the refinement's
    and the collapse's chunks): ``$PRS_INFERENCE_THREADS``, else :func:`usable_cores`, at most 8.
    A batch worker pinned to one core (``prs remesh --jobs N``) gets 1."""
    env = os.environ.get("PRS_INFERENCE_THREADS")
    if env:
        try:
            n = int(env)
        except ValueError:
            raise ValueError(f"PRS_INFERENCE_THREADS must be a positive integer, not {env!r}") from None
        if n < 1:
            raise ValueError(f"PRS_INFERENCE_THREADS must be a positive integer, not {env!r}")
        return n
    return max(1, min(usable_cores(), 8))


def cache_is_cold() -> bool:
    """Whether the cache is on (:func:`enable_compilation_cache`) but holds no exported program of
    this code version (:func:`code_version`): a fresh cache, or the first run after an upgrade.
    A process that starts then compiles every stage it runs; one that starts after another has
    run loads them."""
    if _EXPORT_DIR is None:
        return False
    folder = _EXPORT_DIR / code_version()
    return not (folder.is_dir() and any(folder.glob("*.jaxexport")))


def _signature(name, args, dynamic, static) -> str | None:
    import jax  # lazy: `prs --help` imports this module and must not pay for jax

    leaves, tree = jax.tree.flatten((args, dynamic))
    parts = [name, str(tree), repr(sorted(static.items()))]
    for leaf in leaves:
        if isinstance(leaf, jax.core.Tracer):
            return None          # called inside another trace: the plain jit inlines it
        aval = jax.typeof(leaf)
        parts.append(f"{aval.shape}{aval.dtype}{'w' if aval.weak_type else ''}")
    if any(callable(v) or " at 0x" in repr(v) for v in static.values()):
        return None              # no stable repr: cannot name it across processes
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:24]


class ExportedJit:
    """``jax.jit(fun, static_argnames=...)`` that keeps its exported programs on disk."""

    def __init__(self, fun, static_argnames=()):
        import jax  # lazy: `prs --help` imports this module and must not pay for jax

        self.jitted = jax.jit(fun, static_argnames=static_argnames)
        self.static_argnames = tuple(static_argnames)
        self.name = f"{fun.__module__}.{fun.__qualname__}"
        self._calls: dict = {}        # signature -> jitted Exported.call (or the plain jit)
        # threads that call one signature first at the same time (the priors' batches) load it
        # once: each load makes a jit of its own, which would compile the program again
        self._lock = threading.Lock()
        functools.update_wrapper(self, fun)

    def __call__(self, *args, **kwargs):
        if _EXPORT_DIR is None:
            return self.jitted(*args, **kwargs)
        static = {k: kwargs[k] for k in self.static_argnames if k in kwargs}
        dynamic = {k: v for k, v in kwargs.items() if k not in static}
        key = _signature(self.name, args, dynamic, static)
        if key is None:
            return self.jitted(*args, **kwargs)
        call = self._calls.get(key)
        if call is None:
            with self._lock:
                call = self._calls.get(key)
                if call is None:
                    call = self._load_or_export(key, args, kwargs)
                    self._calls[key] = call
        if call is self.jitted:
            return self.jitted(*args, **kwargs)
        # one placement for every call: the exported program's jit otherwise lowers (and looks
        # up) a program per mix of committed and uncommitted arguments (host arrays, device_put
        # arrays, outputs of other jitted calls)
        import jax  # lazy: `prs --help` imports this module and must not pay for jax

        placed, placed_dynamic = jax.device_put((args, dynamic), _device())
        try:
            return call(*placed, **placed_dynamic)
        except Exception:   # an export this jax cannot run: the plain jit from now on
            self._calls[key] = self.jitted
            return self.jitted(*args, **kwargs)

    def _load_or_export(self, key, args, kwargs):
        import jax  # lazy: `prs --help` imports this module and must not pay for jax

        path = _EXPORT_DIR / code_version() / f"{self.name}-{key}.jaxexport"
        # no lock: threads export different stages at once (the warm-up beside the priors); two
        # processes writing the same file write the same bytes, each through an atomic rename
        try:
            if path.exists():
                exp = jax.export.deserialize(bytearray(path.read_bytes()))
            else:
                exp = jax.export.export(self.jitted)(*args, **kwargs)
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
                tmp.write_bytes(exp.serialize())
                os.replace(tmp, path)          # atomic: readers never see half a file
            return jax.jit(exp.call)
        except Exception:   # corrupt file, no flatbuffers, unsupported pytree: plain jit
            return self.jitted

    # the jit's own API stays reachable (lower, trace, eval_shape, ...)
    def __getattr__(self, attr):
        return getattr(self.jitted, attr)


@functools.cache
def _device():
    import jax  # lazy: `prs --help` imports this module and must not pay for jax

    return jax.devices()[0]


def exported_jit(fun=None, *, static_argnames=()):
    """Decorator: ``jax.jit`` whose traced and lowered programs persist across processes.

    ``@exported_jit`` or ``@exported_jit(static_argnames=("limits",))``."""
    if fun is None:
        return functools.partial(exported_jit, static_argnames=static_argnames)
    return ExportedJit(fun, static_argnames)

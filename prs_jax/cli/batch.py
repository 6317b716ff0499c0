"""Batches of `prs remesh IN... -o OUTDIR`: a process pool that survives dead workers, Ray, resume."""

from __future__ import annotations

import json
import os
import sys

from prs_jax.cli.common import _check_folder, _enable_jax, _namespace_copy, make_provider
from prs_jax.cli.errors import CLIError
from prs_jax.cli.single import _remesh_one

_WORKER_PROVIDER: list = []   # the provider of this batch process, made on its first file


_MARKS: list = []   # the folder where this batch worker marks the file it is on (pool workers only)


def _pin_batch_worker(counter, jobs: int, marks: str | None = None) -> None:
    """Pool initializer: worker k of ``jobs`` runs on its own share of this machine's cores.
    Unpinned, every worker sizes its thread pools to all the cores, and on 2 cores two jobs
    were 1.85x slower than one (experiments/results/bench_batch.md). Workers ignore Ctrl-C:
    the driver stops them (a Ctrl-C to the whole process group would otherwise kill them
    mid-file and break the pool)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if marks:
        _MARKS[:] = [marks]
    try:
        cores = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):     # no affinity control here (not Linux): leave it
        return
    with counter.get_lock():
        k = counter.value
        counter.value += 1
    share = max(len(cores) // jobs, 1)
    mine = cores[(k % jobs) * share:(k % jobs) * share + share] or cores
    os.sched_setaffinity(0, mine)


# ``--jobs auto`` (auto_jobs): a file's bytes per face in each format, low enough that a face count
# from the file size is an upper bound for the usual encodings (binary STL: 50 bytes a face;
# binary PLY: 13 per face and 12 per vertex, about 19; OBJ and OFF text: about 15 per vertex
# line and 22 per face line, about 37; text encodings are larger, so their counts come out high)
BYTES_PER_FACE = {".stl": 50.0, ".ply": 19.0, ".obj": 30.0, ".off": 30.0}
BYTES_PER_FACE_OTHER = 16.0
AUTO_FACES_PER_JOB = 200_000
"""Faces of the batch per extra worker under ``--jobs auto``. A worker's start-up (imports, loading
the compiled stages: about 3 s warm, 15 s with an empty compilation cache) costs what remeshing
about 50k faces costs (``experiments/results/profile_remesh*.md``), so a worker starts only where it
has at least four times that to do: a batch of a few small meshes runs in one process."""
JOB_MEMORY_BASE = 1.0 * 2**30
JOB_MEMORY_PER_FACE = 1500.0
"""Peak memory of one worker, bytes: base plus this per face of its largest input (measured: 1.35
GiB for inputs of 30k-150k faces, 2.35 GiB at 1M faces; ``docs/decisions/speed-at-scale-and-batches.md``)."""


def _available_memory() -> float | None:
    """Bytes of memory available to new processes (``MemAvailable``), or None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def estimated_faces(path) -> float:
    """An upper bound on the faces of the mesh file ``path`` from its size (:data:`BYTES_PER_FACE`)."""
    from pathlib import Path

    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError:
        return 0.0
    return size / BYTES_PER_FACE.get(p.suffix.lower(), BYTES_PER_FACE_OTHER)


def auto_jobs(paths, *, cores: int | None = None, available: float | None = None) -> tuple[int, str]:
    """The worker count of ``--jobs auto`` for the mesh files ``paths``, and why, in words: one
    worker per usable core, no more than the files, than the batch's faces pay for
    (:data:`AUTO_FACES_PER_JOB`), or than the available memory holds (:data:`JOB_MEMORY_BASE`
    plus :data:`JOB_MEMORY_PER_FACE` per face of the largest file). On 2 cores two workers
    remesh a batch of 20 meshes of 30k-150k faces 1.61x faster than one
    (``docs/decisions/speed-at-scale-and-batches.md``); every count writes the same outputs."""
    from prs_jax.runtime import usable_cores

    cores = usable_cores() if cores is None else int(cores)
    available = _available_memory() if available is None else available
    faces = [estimated_faces(p) for p in paths]
    total = float(sum(faces))
    limits = {"cores": cores, "inputs": len(faces), "faces": max(1, int(total // AUTO_FACES_PER_JOB))}
    if available is not None and faces:
        limits["memory"] = max(1, int(available // (JOB_MEMORY_BASE + JOB_MEMORY_PER_FACE * max(faces))))
    jobs = max(1, min(limits.values()))
    binding = min(limits, key=lambda k: limits[k])
    why = (f"{cores} usable cores, {len(faces)} inputs of about {total / 1e6:.2g}M faces in all"
           + (f", {available / 2**30:.1f} GiB of memory available" if "memory" in limits else "")
           + f"; bound by the {binding}")
    return jobs, why


FAULT_KILL_WORKER = "PRS_FAULT_KILL_WORKER"
"""Fault injection for the fault tests (``tests/cli/test_faults.py``): a batch worker that takes the
input named ``STEM`` kills itself with SIGKILL, once per batch (``STEM:always``: every time)."""


def _maybe_die(input_path) -> None:
    spec = os.environ.get(FAULT_KILL_WORKER, "")
    stem, _, mode = spec.partition(":")
    if not stem or getattr(input_path, "stem", None) != stem:
        return
    import multiprocessing as mp

    if mp.parent_process() is None:      # only a pool worker, never the driver
        return
    import signal
    import tempfile
    from pathlib import Path

    marker = Path(tempfile.gettempdir()) / f"prs-fault-{stem}-{os.getppid()}"
    if mode != "always" and marker.exists():
        return
    marker.touch()
    os.kill(os.getpid(), signal.SIGKILL)


def _batch_worker(job) -> dict:
    """One file of a batch: never raises, the error becomes the row's one-line message."""
    args, input_path, output_path, *index = job     # a pool job also carries its index
    mark = None
    if _MARKS and index:
        from pathlib import Path

        mark = Path(_MARKS[0]) / str(os.getpid())
        mark.write_text(str(index[0]))
    _maybe_die(input_path)
    try:
        if not _WORKER_PROVIDER:
            _WORKER_PROVIDER.append(make_provider(args, lambda *a, **k: None))
        return _remesh_one(args, input_path, output_path, provider=_WORKER_PROVIDER[0], name_lines=True)
    except Exception as exc:  # noqa: BLE001 - one bad file must not stop the batch
        text = str(exc).strip()
        msg = text.splitlines()[0] if text else type(exc).__name__
        return dict(input=str(input_path), output=str(output_path), status="failed",
                    error=f"{type(exc).__name__}: {msg}"[:300], faces_in="", faces_out="",
                    voxel_size="", seconds="")
    finally:
        if mark is not None:
            mark.unlink(missing_ok=True)


def _ray_task(args, name: str, data: bytes | None, suffix: str):
    """One file of a batch on a Ray worker: the input travels as bytes and the output comes back
    as bytes (no shared file system needed). Returns ``(row, output bytes or None)``."""
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory(prefix="prs_ray_") as tmp:
        src = Path(tmp) / name
        dst = Path(tmp) / f"out{suffix}"
        if data is not None:
            src.write_bytes(data)
        row = _batch_worker((args, src, dst))
        return row, (dst.read_bytes() if row["status"] == "ok" and dst.exists() else None)


def _ray_preflight(args) -> None:
    """The optional package is there and the cluster answers (one-line errors, before any work)."""
    try:
        import ray  # noqa: F401 - optional extra [ray]
    except ImportError:
        raise CLIError("--ray needs the optional package ray (pip install 'prs_jax[ray]')") from None
    _check_reachable(args.ray)


def _ray_results(args, jobs):
    """The rows of a batch run as Ray tasks on the cluster at ``args.ray`` (outputs written here,
    atomically, in input order). A task whose worker dies is retried once by Ray."""
    import ray  # optional extra [ray]: _ray_preflight checked it

    from prs_jax.mesh.io import atomic_write_bytes

    try:
        ray.init(address=args.ray, log_to_driver=False, ignore_reinit_error=True)
    except Exception as exc:  # noqa: BLE001 - ray raises many types (connection, auth, version)
        text = str(exc).strip().splitlines()
        raise CLIError(f"cannot connect to the Ray cluster at {args.ray}: {type(exc).__name__}: "
                           f"{text[0] if text else ''}") from None
    task = ray.remote(num_cpus=1, max_retries=WORKER_RETRIES)(_ray_task)
    worker_args = _namespace_copy(args, ray=None, jobs=1)
    refs = [task.remote(worker_args, p.name, p.read_bytes() if p.is_file() else None, o.suffix)
            for _, p, o in jobs]
    try:
        for (_, p, o), ref in zip(jobs, refs):
            row, blob = ray.get(ref)
            row.update(input=str(p), output=str(o))
            if row["status"] == "failed" and not p.is_file():
                row["error"] = f"MeshError: {p}: file does not exist"
            if blob is not None:
                atomic_write_bytes(o, blob)
            yield row
    finally:
        ray.shutdown()


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """A one-line error, within ``timeout`` s, when a ``host:port`` (or ``ray://host:port``) Ray
    address accepts no connection (``ray.init`` would retry for minutes). Other forms
    (``auto``) are left to Ray."""
    import re
    import socket

    m = re.fullmatch(r"(?:ray://)?\[?([^\]/]+?)\]?:(\d+)", address.strip())
    if not m:
        return
    try:
        socket.create_connection((m.group(1), int(m.group(2))), timeout=timeout).close()
    except OSError as exc:
        raise CLIError(f"cannot connect to the Ray cluster at {address}: {exc.strerror or exc}; start it "
                           "(ray start --head) or check the address") from None


def _remesh_batch(args, inputs, out) -> int:
    """`prs remesh IN... -o OUTDIR`: every input to OUTDIR/<stem><format>, a summary CSV."""

    from prs_jax.mesh.io import SUPPORTED_SUFFIXES
    from prs_jax.results import write_csv

    if out.suffix.lower() in SUPPORTED_SUFFIXES:
        raise CLIError(f"{out}: several inputs need an output folder, not a mesh file")
    _check_folder(out, out, may_create=True)
    if args.report or args.save_fields:
        raise CLIError("--report and --save-fields take one input; a batch writes summary.csv")
    suffix = "." + args.format.lstrip(".").lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise CLIError(f"--format {args.format}: use one of {', '.join(SUPPORTED_SUFFIXES)}")
    stems = [p.stem for p in inputs]
    clash = sorted({s for s in stems if stems.count(s) > 1})
    if clash:
        raise CLIError(f"inputs share the name(s) {', '.join(clash)}: their outputs would collide; "
                           "remesh them in separate batches")
    # bad priors (missing, corrupt, --priors oracle without --gt) stop the batch before any work
    _enable_jax()
    _WORKER_PROVIDER[:] = [make_provider(args, lambda *a, **k: None)]
    outputs = [out / f"{p.stem}{suffix}" for p in inputs]
    for p, o in zip(inputs, outputs):
        if p.exists() and o.exists() and p.resolve() == o.resolve():
            raise CLIError(f"{o}: refusing to overwrite the input; choose another output folder")
    settings = _batch_settings_hash(args)
    done = _finished_rows(out, settings) if args.skip_existing else {}
    if getattr(args, "ray", None):
        _ray_preflight(args)           # a refused --ray run creates no folder
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(args, p, o) for p, o in zip(inputs, outputs)]
    rows: list = [None] * len(jobs)
    todo = []
    for k, (_, p, o) in enumerate(jobs):
        if str(p) in done and o.exists():
            rows[k] = dict(done[str(p)], status="ok")
            print(f"remesh [{k + 1}/{len(jobs)}] {p}: done before (--skip-existing)", file=sys.stderr, flush=True)
        else:
            todo.append(k)
    written = 0
    if args.jobs == "auto" and not getattr(args, "ray", None):
        args.jobs, why = auto_jobs([jobs[k][1] for k in todo])
        if not args.quiet:
            print(f"remesh: {args.jobs} job{'s' if args.jobs > 1 else ''} (--jobs auto: {why})",
                  file=sys.stderr, flush=True)

    def record(k, row):
        nonlocal written
        row["settings"] = settings
        rows[k] = row
        written += 1
        status = "ok" if row["status"] == "ok" else f"FAILED ({row['error']})"
        print(f"remesh [{k + 1}/{len(jobs)}] {row['input']}: {status}", file=sys.stderr, flush=True)
        # after every file, atomically: what summary.csv says is always what is on disk
        write_csv(out / "summary.csv", [r for r in rows if r is not None])

    try:
        if getattr(args, "ray", None):
            results = _ray_results(args, [jobs[k] for k in todo])
            for k, row in zip(todo, results):
                record(k, row)
        elif args.jobs == 1:
            for k in todo:
                record(k, _batch_worker(jobs[k]))
        else:
            from prs_jax.runtime import cache_is_cold

            if len(todo) > 1 and cache_is_cold():
                # an empty cache: the first file here, so that the workers load its programs
                # instead of each compiling them on its one core at the same time
                if not args.quiet:
                    print("remesh: the compilation cache is empty; the first input runs before the "
                          f"{args.jobs} workers start, which then load its compiled stages",
                          file=sys.stderr, flush=True)
                record(todo[0], _batch_worker(jobs[todo[0]]))
                todo = todo[1:]
            _pool_batch(args, jobs, todo, record)
    except KeyboardInterrupt:
        finished = sum(r is not None for r in rows)
        print(f"remesh: interrupted; {finished} of {len(jobs)} inputs are in {out / 'summary.csv'} "
              "(rerun with --skip-existing to go on)", file=sys.stderr, flush=True)
        raise
    rows = [r for r in rows if r is not None]
    failed = [r for r in rows if r["status"] != "ok"]
    print(f"remesh: {len(rows) - len(failed)} of {len(rows)} inputs remeshed -> {out} "
          f"(summary.csv)", flush=True)
    if failed:
        raise CLIError(f"{len(failed)} of {len(rows)} inputs failed (first: {failed[0]['input']}: "
                           f"{failed[0]['error']}); see {out / 'summary.csv'}")
    return 0


WORKER_RETRIES = 1
"""How often a file whose worker process died (killed, out of memory) is tried again, in a new
worker, before it is marked ``failed: worker died`` (Ray's ``max_retries`` for the Ray path)."""


def _pool_batch(args, jobs, todo, record) -> None:
    """``--jobs N``: one future per file on a process pool. A worker that dies breaks the pool
    (the executor then stops the other workers with SIGTERM): the file whose worker died
    another way is tried again, at most :data:`WORKER_RETRIES` times, and the other files that
    were in flight or queued go on in a new pool without counting a try. Each worker marks the
    file it is on in a folder of its own (``<pid>`` holds the file's index), which is how the
    file of a dead worker is known. Ctrl-C / SIGTERM cancels what is queued and stops the
    workers."""
    import concurrent.futures
    import multiprocessing as mp
    import signal
    import tempfile
    from concurrent.futures.process import BrokenProcessPool
    from pathlib import Path

    ctx = mp.get_context("spawn")
    counter = ctx.Value("i", 0)
    tries = {k: 0 for k in todo}
    pending = list(todo)
    with tempfile.TemporaryDirectory(prefix="prs-batch-") as marks:
        while pending:
            pool = concurrent.futures.ProcessPoolExecutor(args.jobs, mp_context=ctx, initializer=_pin_batch_worker,
                                                          initargs=(counter, args.jobs, marks))
            futures = {pool.submit(_batch_worker, (*jobs[k], k)): k for k in pending}
            processes = getattr(pool, "_processes", None)     # the dict; kept after shutdown
            pending, broken = [], []
            try:
                for fut in concurrent.futures.as_completed(futures):
                    try:
                        record(futures[fut], fut.result())
                    except BrokenProcessPool:
                        broken.append(futures[fut])
            except BaseException:
                _stop_pool(pool)
                raise
            pool.shutdown(wait=True)
            if not broken:
                continue
            exits = {pid: proc.exitcode for pid, proc in (processes or {}).items()}
            culprits = set()
            for mark in Path(marks).iterdir():
                pid, k = int(mark.name), int(mark.read_text() or -1)
                mark.unlink()
                if exits.get(pid) != -signal.SIGTERM:
                    culprits.add(k)
            for k in broken:
                if k in culprits or not culprits:      # unknown (no marks): every in-flight file counts
                    tries[k] += 1
                if tries[k] > WORKER_RETRIES:
                    _, p, o = jobs[k]
                    record(k, dict(input=str(p), output=str(o), status="failed",
                                   error="worker died (killed or out of memory) on every try",
                                   faces_in="", faces_out="", voxel_size="", seconds=""))
                else:
                    pending.append(k)
            if pending:
                print(f"remesh: a worker died; {len(pending)} file(s) go on in a new pool",
                      file=sys.stderr, flush=True)


def _stop_pool(pool) -> None:
    """Cancel the queued files and stop the workers now (they would finish their files first)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        try:
            proc.terminate()
        except Exception:  # noqa: BLE001 - already gone
            pass


def _batch_settings_hash(args) -> str:
    """A short hash of everything that decides a batch output: the remesh arguments (not the
    file lists, folders or job counts) and the priors' bytes. ``--skip-existing`` only skips
    files done with the same hash."""
    import hashlib
    from pathlib import Path

    skip = {"input", "output", "jobs", "ray", "skip_existing", "quiet", "func", "debug", "uses_jax", "command"}
    h = hashlib.sha256(json.dumps({k: v for k, v in sorted(vars(args).items()) if k not in skip},
                                  sort_keys=True, default=str).encode())
    if args.priors not in ("oracle",):
        from prs_jax.priors import WEIGHTS_DIR

        folder = WEIGHTS_DIR if args.priors in (None, "default") else Path(args.priors)
        for f in sorted(folder.glob("*.msgpack")):
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _finished_rows(out, settings: str) -> dict:
    """Rows of ``out/summary.csv`` that finished ok with these settings, by input."""
    import csv

    path = out / "summary.csv"
    if not path.is_file():
        return {}
    try:
        with open(path, newline="") as f:
            return {r["input"]: r for r in csv.DictReader(f)
                    if r.get("status") == "ok" and r.get("settings") == settings}
    except (OSError, csv.Error, KeyError):
        return {}

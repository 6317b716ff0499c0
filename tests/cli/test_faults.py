"""Faults lose nothing: a batch survives a dead worker and resumes, interrupts exit 130 cleanly
with the summary on disk, and damaged or wrong priors stop with one line (exit 2).

The batch and interrupt tests drive the CLI as a subprocess with real signals (slow job)."""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from flax import serialization

from prs_jax.cli import main
from prs_jax.coarse import make_coarse
from prs_jax.mesh.io import save_mesh
from prs_jax.priors import WEIGHTS_DIR
from prs_jax.shapes import box_shape

ROOT = Path(__file__).resolve().parents[2]


def _inputs(folder: Path, n: int, res: int = 16) -> list:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(n):
        c = make_coarse(box_shape((1.0, 0.8 - 0.05 * k, 0.6)), seed=k, resolution=res, collapse_fraction=None)
        p = folder / f"part{k}.obj"
        save_mesh(p, c.mc_verts, c.mc_faces)
        paths.append(p)
    return paths


def _prs(args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "prs_jax", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, env={**os.environ, **(env or {})}, timeout=600, **kw)


def _summary(folder: Path) -> dict:
    with open(folder / "summary.csv", newline="") as f:
        return {Path(r["input"]).stem: r for r in csv.DictReader(f)}


# ------------------------------------------------------------------------------ checked priors
def _priors_copy(tmp_path) -> Path:
    pri = tmp_path / "priors"
    shutil.copytree(WEIGHTS_DIR, pri, ignore=shutil.ignore_patterns("README.md"))
    return pri


def _refused(tmp_path, capsys, pri, *words):
    src = _inputs(tmp_path / "in", 1)[0]
    out = tmp_path / "out.obj"
    code = main(["remesh", str(src), "-o", str(out), "--priors", str(pri)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert all(w in err for w in words), err
    assert not out.exists()


def test_weights_whose_bytes_differ_from_the_card_are_refused(tmp_path, capsys):
    pri = _priors_copy(tmp_path)
    blob = bytearray((pri / "fields.msgpack").read_bytes())
    blob[-5] ^= 0x01                                   # one bit: still parses, other numbers
    (pri / "fields.msgpack").write_bytes(bytes(blob))
    _refused(tmp_path, capsys, pri, "sha256")


def test_weights_holding_nan_are_refused_even_without_a_checksum(tmp_path, capsys):
    pri = _priors_copy(tmp_path)
    params = serialization.msgpack_restore((pri / "fields.msgpack").read_bytes())

    def poison(tree):
        return {k: poison(v) for k, v in tree.items()} if hasattr(tree, "items") else np.full_like(tree, np.nan)

    (pri / "fields.msgpack").write_bytes(serialization.msgpack_serialize(poison(params)))
    card = json.loads((pri / "fields.msgpack.json").read_text())
    del card["sha256"]
    (pri / "fields.msgpack.json").write_text(json.dumps(card))
    _refused(tmp_path, capsys, pri, "NaN")


@pytest.mark.parametrize("change, words", [
    (dict(format="prs_jax.priors/99"), ("format",)),
    (dict(task="flip"), ("flip",)),
])
def test_a_wrong_card_is_refused(tmp_path, capsys, change, words):
    pri = _priors_copy(tmp_path)
    card = json.loads((pri / "fields.msgpack.json").read_text())
    card.update(change)
    (pri / "fields.msgpack.json").write_text(json.dumps(card))
    _refused(tmp_path, capsys, pri, *words)


def test_a_missing_flip_prior_is_an_error_only_where_it_is_needed(tmp_path, capsys):
    pri = _priors_copy(tmp_path)
    (pri / "flip.msgpack").unlink()
    src = _inputs(tmp_path / "in", 1)[0]
    code = main(["remesh", str(src), "-o", str(tmp_path / "o.obj"), "--priors", str(pri),
                 "--flip-scores", "learned"])
    err = capsys.readouterr().err
    assert code == 2 and "no flip prior" in err and not (tmp_path / "o.obj").exists()


# ----------------------------------------------------------------------- batches and interrupts
@pytest.mark.slow   # spawns pool workers that import jax
def test_a_batch_survives_a_killed_worker_and_resumes(tmp_path):
    inputs = _inputs(tmp_path / "in", 3)
    out = tmp_path / "out"
    # killed once: the file is tried again in a new worker, and every file is done
    res = _prs(["remesh", *inputs, "-o", out, "--jobs", "2", "-q"], env={"PRS_FAULT_KILL_WORKER": "part1"})
    assert res.returncode == 0, res.stderr[-2000:]
    assert "a worker died" in res.stderr
    rows = _summary(out)
    assert set(rows) == {"part0", "part1", "part2"} and all(r["status"] == "ok" for r in rows.values())
    assert all(Path(r["output"]).exists() for r in rows.values())
    # killed every time: that file fails, the others are done, and the summary says so
    out2 = tmp_path / "out2"
    res = _prs(["remesh", *inputs, "-o", out2, "--jobs", "2", "-q"], env={"PRS_FAULT_KILL_WORKER": "part1:always"})
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()[-1]) > 0
    rows = _summary(out2)
    assert rows["part1"]["status"] == "failed" and "worker died" in rows["part1"]["error"]
    assert rows["part0"]["status"] == rows["part2"]["status"] == "ok"
    assert not Path(rows["part1"]["output"]).exists()
    # resume: only the failed file is redone
    res = _prs(["remesh", *inputs, "-o", out2, "--skip-existing", "-q"])
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stderr.count("done before") == 2
    assert all(r["status"] == "ok" for r in _summary(out2).values()) and Path(rows["part1"]["output"]).exists()
    # other settings are not skipped
    res = _prs(["remesh", *inputs, "-o", out2, "--skip-existing", "--no-post", "-q"])
    assert res.returncode == 0 and "done before" not in res.stderr


def _interactive():
    # as a terminal starts a command: SIGINT delivered, not ignored (a CI job that runs in the
    # background inherits SIGINT ignored, and Python then never raises KeyboardInterrupt)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(args):
    return subprocess.Popen([sys.executable, "-m", "prs_jax", *map(str, args)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, process_group=0, preexec_fn=_interactive)


def _wait_for(predicate, timeout=300):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if predicate():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow   # real signals to CLI subprocesses
def test_an_interrupted_batch_exits_130_with_its_summary_and_resumes(tmp_path):
    # inputs large enough that the batch is still running when the signal comes (a warm
    # compilation cache remeshes a small one in a fraction of a second)
    inputs = _inputs(tmp_path / "in", 4, res=72)
    out = tmp_path / "out"
    proc = _start(["remesh", *inputs, "-o", out, "-q"])
    assert _wait_for(lambda: (out / "summary.csv").exists())
    proc.send_signal(signal.SIGINT)
    t0 = time.time()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and time.time() - t0 < 10, err[-2000:]
    done = _summary(out)
    assert 1 <= len(done) < 4 and all(Path(r["output"]).exists() for r in done.values())
    res = _prs(["remesh", *inputs, "-o", out, "--skip-existing", "-q"])
    assert res.returncode == 0 and res.stderr.count("done before") == len(done)
    assert len(_summary(out)) == 4


@pytest.mark.slow   # real signals to a CLI subprocess, three times
def test_sigint_and_sigterm_to_a_single_remesh_exit_130_without_a_crash(tmp_path):
    src = _inputs(tmp_path / "in", 1, res=96)[0]      # seconds of work after "prepare:", even warm
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
        out = tmp_path / "out.obj"
        proc = _start(["remesh", src, "-o", out])
        lines = []

        def priors_started():
            line = proc.stderr.readline()
            lines.append(line)
            return "prepare:" in line or proc.poll() is not None

        assert _wait_for(priors_started)
        time.sleep(0.3)                          # the priors run, the stages compile beside them
        proc.send_signal(sig)
        t0 = time.time()
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, (proc.returncode, "".join(lines) + err[-2000:])
        assert time.time() - t0 < 5
        assert "interrupted" in err and not out.exists()


# -------------------------------------------------------------- resources: memory, disk, paths
def test_an_input_too_large_for_the_memory_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    import prs_jax.mesh.info as info

    src = _inputs(tmp_path / "in", 1)[0]
    monkeypatch.setattr(info, "memory_limit_bytes", lambda: (info.BASE_BYTES // 2, "the test's limit"))
    t0 = time.time()
    code = main(["remesh", str(src), "-o", str(tmp_path / "o.obj")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "GiB" in err and "the test's limit" in err and len(err.splitlines()) == 1
    assert time.time() - t0 < 5 and not (tmp_path / "o.obj").exists()


def test_the_memory_limit_reads_the_address_space_limit():
    code = ("import resource; resource.setrlimit(resource.RLIMIT_AS, (3 << 30, resource.RLIM_INFINITY)); "
            "from prs_jax.mesh.info import memory_limit_bytes; print(*memory_limit_bytes(), sep='|')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 0, res.stderr
    limit, what = res.stdout.strip().split("|")
    assert int(limit) <= 3 << 30 and ("address-space" in what or "available" in what)


def test_an_output_below_a_file_is_a_one_line_error(tmp_path, capsys):
    src = _inputs(tmp_path / "in", 2)
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    for argv in (["remesh", str(src[0]), "-o", str(blocker / "out.obj")],
                 ["remesh", *map(str, src), "-o", str(blocker / "outdir")],
                 ["remesh", *map(str, src), "-o", str(blocker)]):
        code = main(argv)
        err = capsys.readouterr().err.strip()
        assert code == 2 and "is a file, not a folder" in err and len(err.splitlines()) == 1, (argv, err)
    assert blocker.read_text() == "x"


def test_a_full_disk_is_a_one_line_error_and_leaves_nothing_half_written(tmp_path):
    import resource

    s = box_shape((1.0, 0.8, 0.6))
    src = tmp_path / "part.ply"
    save_mesh(src, s.verts, s.faces)
    out = tmp_path / "out" / "part_mc.obj"
    out.parent.mkdir()
    res = subprocess.run([sys.executable, "-m", "prs_jax", "mc", str(src), "-o", str(out), "--resolution", "32"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120,
                         preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000)))
    assert res.returncode == 2, res.stderr[-2000:]
    line = res.stderr.strip().splitlines()
    assert len(line) == 1 and "larger than allowed" in line[0]
    assert list(out.parent.iterdir()) == []          # no output, no temporary file

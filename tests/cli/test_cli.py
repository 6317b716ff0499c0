"""The `prs` command: bad input gets one line and a non-zero exit code; nothing is written."""

import json
import os

import numpy as np
import pytest

from prs_jax.cli import main
from tests.support import meshes
from tests.support.meshes import write_obj


def run_cli(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_one_line_error(code, err, *words):
    assert code == 2
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("prs: error")]
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], lines[0]


def test_info_on_a_cube(tmp_path, capsys):
    p = write_obj(tmp_path / "cube.obj", *meshes.cube())
    code, out, _ = run_cli(["info", p], capsys)
    assert code == 0
    assert "8 / 12" in out and "watertight:           yes" in out and "(>30°):  12" in out
    code, out, _ = run_cli(["info", p, "--json"], capsys)
    info = json.loads(out)
    assert info["sharp_edges"] == 12 and info["components"] == 1 and info["boundary_edges"] == 0


def test_info_on_an_open_mesh_with_two_components(tmp_path, capsys):
    v1, f1 = meshes.grid(3, 3)
    v2, f2 = meshes.tetrahedron()
    v = np.concatenate([v1, v2 + 10])
    f = np.concatenate([f1, f2 + len(v1)])
    p = write_obj(tmp_path / "two.obj", v, f)
    code, out, _ = run_cli(["info", p, "--json"], capsys)
    info = json.loads(out)
    assert code == 0 and info["components"] == 2 and info["boundary_edges"] == 8
    assert not info["watertight"]


@pytest.mark.parametrize("case", ["garbage", "empty", "nan", "quad", "missing", "nofaces"])
def test_info_rejects_bad_input(tmp_path, capsys, case):
    p = tmp_path / "bad.obj"
    if case == "garbage":
        p = tmp_path / "bad.stl"
        p.write_bytes(b"\x00\x01 this is not a mesh" * 10)
    elif case == "empty":
        p.write_text("")
    elif case == "nan":
        p.write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    elif case == "quad":
        p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    elif case == "nofaces":
        p.write_text("v 0 0 0\nv 1 0 0\n")
    else:
        p = tmp_path / "missing.obj"
    code, out, err = run_cli(["info", p], capsys)
    words = {"empty": ["empty"], "nan": ["NaN"], "quad": ["not triangles"],
             "missing": ["no such file"], "garbage": [], "nofaces": []}[case]
    assert_one_line_error(code, err, *words)
    assert out == ""


def _small_case(tmp_path):
    from prs_jax.coarse import make_coarse
    from prs_jax.mesh import save_mesh
    from prs_jax.shapes import box_shape

    c = make_coarse(box_shape((1.0, 0.8, 0.6)), seed=3, resolution=28, collapse_fraction=None)
    inp = tmp_path / "mc.ply"
    save_mesh(inp, c.mc_verts, c.mc_faces)
    gt = tmp_path / "gt.stl"
    save_mesh(gt, c.gt_verts, c.gt_faces)
    return inp, gt, c


@pytest.mark.slow   # 70 s end to end: the slow job runs it
def test_remesh_oracle_end_to_end(tmp_path, capsys):
    inp, gt, c = _small_case(tmp_path)
    before = inp.read_bytes()
    out = tmp_path / "out.obj"
    rep = tmp_path / "report.json"
    fields = tmp_path / "fields.npz"
    code, stdout, err = run_cli(["remesh", inp, "-o", out, "--priors", "oracle", "--gt", gt,
                                 "--voxel-size", c.voxel_size, "--report", rep,
                                 "--save-fields", fields], capsys)
    assert code == 0, err
    assert "faces in ->" in stdout and "snaps" in stdout
    assert inp.read_bytes() == before
    from prs_jax.mesh import allocate, check_invariants, load_mesh

    v, f = load_mesh(out)
    assert check_invariants(allocate(v, f)).summary()["valid"]
    r = json.loads(rep.read_text())
    assert r["snap"]["applied"] > 0 and r["invariants"]["valid"]
    assert r["guard"]["remaining_bad_samples"] == 0 and not r["prepare"]["collapsed"]
    z = np.load(fields)
    assert {"vertices", "faces", "distance", "direction", "edges",
            "surface_improvement"} <= set(z.files)
    assert z["distance"].shape == (len(z["vertices"]),)
    assert z["direction"].shape == (len(z["vertices"]), 3)
    assert z["surface_improvement"].shape == (len(z["edges"]),)
    # deterministic: same input and seed give the same output bytes
    out2 = tmp_path / "out2.obj"
    code, _, _ = run_cli(["remesh", inp, "-o", out2, "--priors", "oracle", "--gt", gt,
                          "--voxel-size", c.voxel_size, "-q"], capsys)
    assert code == 0 and out2.read_bytes() == out.read_bytes()
    # the paper's pipeline: collapse, no guard
    rep3 = tmp_path / "report3.json"
    code, _, err = run_cli(["remesh", inp, "-o", tmp_path / "out3.obj", "--priors", "oracle", "--gt", gt,
                            "--voxel-size", c.voxel_size, "-q", "--no-guard", "--uniform-collapse", "0.33",
                            "--report", rep3], capsys)
    r3 = json.loads(rep3.read_text())
    assert code == 0, err
    assert "guard" not in r3 and r3["prepare"]["collapse_harm"] is not None
    # the feature-aware collapse is the default: fewer faces than the input, reported; a larger
    # fraction keeps more, and --collapse none keeps the input's faces (flips keep the count)
    n_in = len(load_mesh(inp)[1])
    assert r["collapse"]["applied"] > 0 and len(f) < n_in
    counts = {}
    for arg in ("0.5", "none"):
        rep4 = tmp_path / f"report_{arg}.json"
        code, stdout, err = run_cli(["remesh", inp, "-o", tmp_path / f"out_{arg}.obj", "--priors", "oracle",
                                     "--gt", gt, "--voxel-size", c.voxel_size, "--collapse", arg, "-q",
                                     "--report", rep4], capsys)
        assert code == 0, err
        v4, f4 = load_mesh(tmp_path / f"out_{arg}.obj")
        assert check_invariants(allocate(v4, f4)).summary()["valid"]
        counts[arg] = (len(f4), "collapse" in json.loads(rep4.read_text()))
    assert len(f) < counts["0.5"][0] < n_in and counts["0.5"][1]
    assert counts["none"] == (n_in, False)
    # a fraction outside (0, 1] is a one-line usage error, and nothing is written
    with pytest.raises(SystemExit) as exc:
        run_cli(["remesh", inp, "-o", tmp_path / "out5.obj", "--priors", "oracle", "--gt", gt,
                 "--collapse", "2"], capsys)
    assert exc.value.code == 2 and "fraction of the faces" in capsys.readouterr().err
    assert not (tmp_path / "out5.obj").exists()


def test_remesh_refuses_bad_requests_and_writes_nothing(tmp_path, capsys):
    inp, gt, c = _small_case(tmp_path)
    files = set(tmp_path.iterdir())
    cases = [
        (["remesh", inp, "-o", inp, "--priors", "oracle", "--gt", gt], "overwrite the input"),
        (["remesh", inp, "-o", tmp_path / "nodir" / "x.ply", "--priors", "oracle", "--gt", gt],
         "does not exist"),
        (["remesh", inp, "-o", tmp_path / "x.xyz", "--priors", "oracle", "--gt", gt],
         "unsupported output format"),
        (["remesh", inp, "-o", tmp_path / "x.ply", "--priors", "oracle"], "--gt"),
        (["remesh", inp, "-o", tmp_path / "x.ply", "--priors", tmp_path / "nope"],
         "does not exist"),
        (["remesh", tmp_path / "missing.ply", "-o", tmp_path / "x.ply", "--priors", "oracle",
          "--gt", gt], "no such file"),
        (["remesh", inp, "-o", tmp_path / "x.ply", "--priors", "oracle", "--gt", gt,
          "--voxel-size", "1e-9"], "absurdly small"),
    ]
    for argv, words in cases:
        code, _, err = run_cli(argv, capsys)
        assert_one_line_error(code, err, words)
    assert set(tmp_path.iterdir()) == files


def test_remesh_rejects_corrupt_priors(tmp_path, capsys):
    inp, gt, c = _small_case(tmp_path)
    pri = tmp_path / "priors"
    pri.mkdir()
    (pri / "fields.msgpack").write_bytes(b"\x93not msgpack at all")
    (pri / "fields.msgpack.json").write_text("{\"format\": \"prs_jax.priors/1\"}")
    code, _, err = run_cli(["remesh", inp, "-o", tmp_path / "x.ply", "--priors", pri,
                            "--no-flip"], capsys)
    assert_one_line_error(code, err, "cannot load priors")
    assert not (tmp_path / "x.ply").exists()


def test_remesh_rejects_non_manifold_input(tmp_path, capsys):
    v, f = meshes.cube()
    v = np.concatenate([v, [[0.5, 0.5, -1.0]]])
    f = np.concatenate([f, [[0, 2, 8]]])
    p = write_obj(tmp_path / "nm.obj", v, f)
    gt = write_obj(tmp_path / "gt.obj", *meshes.cube())
    code, _, err = run_cli(["remesh", p, "-o", tmp_path / "x.ply", "--priors", "oracle",
                            "--gt", gt], capsys)
    assert_one_line_error(code, err, "non-manifold")
    assert not (tmp_path / "x.ply").exists()


def test_train_and_eval_priors_report_missing_data_in_one_line(tmp_path, capsys):
    code, _, err = run_cli(["train", "--config", "experiments/configs/tiny.py", "--data",
                            tmp_path / "nodata", "--workdir", tmp_path / "run"], capsys)
    assert_one_line_error(code, err)
    code, _, err = run_cli(["eval-priors", "--data", tmp_path / "nodata", "--priors",
                            tmp_path / "missing.msgpack"], capsys)
    assert_one_line_error(code, err, "cannot load priors")


def test_internal_error_is_one_line_and_debug_shows_the_traceback(tmp_path, capsys, monkeypatch):
    """An unexpected exception (a bug, not bad input) is one line with exit 1; --debug re-raises."""
    import prs_jax.mesh as mesh_mod

    def broken(*_args, **_kwargs):
        raise ZeroDivisionError("simulated bug\nsecond line")

    monkeypatch.setattr(mesh_mod, "mesh_info", broken)
    p = write_obj(tmp_path / "cube.obj", *meshes.cube())
    code, out, err = run_cli(["info", p], capsys)
    assert code == 1 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "internal error in 'info'" in lines[0] and "ZeroDivisionError: simulated bug" in lines[0]
    assert "--debug" in lines[0] and "Traceback" not in err
    with pytest.raises(ZeroDivisionError, match="simulated bug"):
        main(["--debug", "info", str(p)])


def _batch_inputs(tmp_path):
    from prs_jax.coarse import make_coarse
    from prs_jax.mesh import save_mesh
    from prs_jax.shapes import box_shape

    shape = box_shape((1.0, 0.8, 0.6))
    folder = tmp_path / "in"
    folder.mkdir()
    for res in (20, 24):
        c = make_coarse(shape, seed=0, resolution=res, rotate=False, collapse_fraction=None)
        save_mesh(folder / f"box{res}.ply", c.mc_verts, c.mc_faces)
    (folder / "broken.stl").write_bytes(b"\x00\x01 not a mesh" * 10)
    gt = tmp_path / "gt.stl"
    save_mesh(gt, c.gt_verts, c.gt_faces)
    return folder, gt


def test_batch_remesh_skips_a_bad_file_and_writes_a_summary(tmp_path, capsys):
    import csv

    folder, gt = _batch_inputs(tmp_path)
    out = tmp_path / "out"
    code, stdout, err = run_cli(["remesh", folder, "-o", out, "--priors", "oracle", "--gt", gt], capsys)
    assert code == 2
    assert "remesh: 1 job (--jobs auto:" in err      # a few small meshes: a worker would not pay its start-up
    assert "1 of 3 inputs failed" in err and "broken.stl" in err
    assert "box20.ply: prepare:" in err and "box24.ply: snap:" in err     # each log line names its file
    assert (out / "box20.ply").exists() and (out / "box24.ply").exists() and not (out / "broken.ply").exists()
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert [r["status"] for r in rows] == ["ok", "ok", "failed"]      # sorted: box20, box24, broken
    assert rows[2]["error"] and "\n" not in rows[2]["error"]
    assert int(rows[0]["faces_out"]) > 0 and float(rows[0]["seconds"]) > 0
    # a batch's log lines name their file; --skip-existing redoes only what is not done
    code, _, err = run_cli(["remesh", folder, "-o", out, "--priors", "oracle", "--gt", gt, "--skip-existing"],
                           capsys)
    assert code == 2 and err.count("done before") == 2
    assert "box20.ply: prepare:" not in err                 # skipped: not remeshed again
    # the batch refuses what would collide or cannot be written, before any work
    code, _, err = run_cli(["remesh", folder, "-o", tmp_path / "x.ply", "--priors", "oracle", "--gt", gt],
                           capsys)
    assert_one_line_error(code, err, "output folder")
    code, _, err = run_cli(["remesh", folder, "-o", out, "--report", tmp_path / "r.json", "--priors", "oracle",
                            "--gt", gt], capsys)
    assert_one_line_error(code, err, "--report")
    code, _, err = run_cli(["remesh", folder, "-o", tmp_path / "never", "--priors", tmp_path / "nope"], capsys)
    assert_one_line_error(code, err, "nope")
    assert not (tmp_path / "never").exists()        # refused before anything was written


@pytest.mark.slow   # spawns worker processes (each imports jax and compiles)
def test_batch_with_two_jobs_gives_the_same_bytes(tmp_path, capsys):
    folder, gt = _batch_inputs(tmp_path)
    (folder / "broken.stl").unlink()
    code1, _, _ = run_cli(["remesh", folder, "-o", tmp_path / "a", "--priors", "oracle", "--gt", gt, "-q",
                           "--jobs", "1"], capsys)
    code2, _, _ = run_cli(["remesh", folder, "-o", tmp_path / "b", "--priors", "oracle", "--gt", gt, "-q",
                           "--jobs", "2"], capsys)
    assert code1 == 0 and code2 == 0
    for name in ("box20.ply", "box24.ply"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


@pytest.mark.slow   # starts a local Ray head (a few seconds) and Ray workers that import jax
def test_batch_on_a_local_ray_cluster_gives_the_same_bytes(tmp_path, capsys, monkeypatch):
    """`--ray ADDRESS` runs the batch as Ray tasks (inputs and outputs travel as bytes); on a
    local head at 127.0.0.1 the outputs are byte-identical to the local run, and the bad file is
    still one failed row."""
    pytest.importorskip("ray", reason="the optional extra [ray] is not installed")
    import csv
    import secrets
    import shutil
    import socket
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    folder, gt = _batch_inputs(tmp_path)
    token = tmp_path / "ray_token"
    token.write_text(secrets.token_hex(32))
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))   # Ray >= 2.5x requires token auth
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ray_bin = str(Path(sys.executable).parent / "ray")
    ray_tmp = tempfile.mkdtemp(prefix="prsray")   # short: Ray's socket paths must fit 107 bytes
    head = [ray_bin, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=2",
            "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={ray_tmp}"]
    started = subprocess.run(head, capture_output=True, text=True, timeout=120)
    assert started.returncode == 0, started.stderr[-2000:]
    try:
        common = ["--priors", "oracle", "--gt", gt, "-q"]
        code1, _, _ = run_cli(["remesh", folder, "-o", tmp_path / "local", *common], capsys)
        code2, _, err = run_cli(["remesh", folder, "-o", tmp_path / "ray", "--ray", f"127.0.0.1:{port}", *common],
                                capsys)
    finally:
        subprocess.run([ray_bin, "stop", "--force"], capture_output=True, timeout=120)
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert code1 == 2 and code2 == 2 and "1 of 3 inputs failed" in err   # broken.stl, in both
    for name in ("box20.ply", "box24.ply"):
        assert (tmp_path / "local" / name).read_bytes() == (tmp_path / "ray" / name).read_bytes()
    rows = list(csv.DictReader(open(tmp_path / "ray" / "summary.csv")))
    assert [r["status"] for r in rows] == ["ok", "ok", "failed"]
    assert rows[0]["input"] == str(folder / "box20.ply") and rows[0]["output"] == str(tmp_path / "ray" / "box20.ply")
    # a cluster that is not there: one line, nothing written
    code, _, err = run_cli(["remesh", folder, "-o", tmp_path / "none", "--ray", "127.0.0.1:1", *common], capsys)
    assert_one_line_error(code, err, "Ray cluster")


def _sized_files(folder, sizes: dict):
    """Files of the given byte sizes (sparse: nothing is written), by name."""
    folder.mkdir(exist_ok=True)
    for name, size in sizes.items():
        with open(folder / name, "wb") as fh:
            fh.truncate(int(size))
    return [folder / name for name in sizes]


def test_auto_jobs_takes_a_worker_per_core_where_the_batch_and_memory_pay_for_it(tmp_path):
    from prs_jax.cli.batch import (
        AUTO_FACES_PER_JOB,
        BYTES_PER_FACE,
        JOB_MEMORY_BASE,
        JOB_MEMORY_PER_FACE,
        auto_jobs,
        estimated_faces,
    )

    big = 4 * AUTO_FACES_PER_JOB * BYTES_PER_FACE[".ply"]          # each file alone pays for 4 workers
    many = _sized_files(tmp_path / "many", {f"m{i}.ply": big for i in range(6)})
    jobs, why = auto_jobs(many, cores=4, available=None)
    assert jobs == 4 and "bound by the cores" in why
    jobs, why = auto_jobs(many[:2], cores=8, available=None)
    assert jobs == 2 and "bound by the inputs" in why
    # a few small meshes: one process (a worker's start-up would cost more than it saves)
    small = _sized_files(tmp_path / "small", {"a.stl": 50 * 3000, "b.obj": 30 * 4000, "c.off": 30 * 1000})
    jobs, why = auto_jobs(small, cores=8, available=None)
    assert jobs == 1 and "bound by the faces" in why
    # memory for two workers of the largest file, not three
    per_job = JOB_MEMORY_BASE + JOB_MEMORY_PER_FACE * 4 * AUTO_FACES_PER_JOB
    jobs, why = auto_jobs(many, cores=8, available=2.5 * per_job)
    assert jobs == 2 and "bound by the memory" in why and "GiB of memory available" in why
    jobs, _ = auto_jobs(many, cores=8, available=0.5 * per_job)
    assert jobs == 1                                     # never fewer than one
    # faces from bytes by format (binary STL spends 50 bytes a face, binary PLY about 19), any case
    stl, ply = _sized_files(tmp_path / "fmt", {"x.STL": 5_000_000, "y.ply": 5_000_000})
    assert estimated_faces(stl) == 100_000 and estimated_faces(ply) > 2.5 * estimated_faces(stl)


@pytest.mark.parametrize("value", ["0", "-2", "two"])
def test_remesh_refuses_a_bad_job_count_in_one_line(tmp_path, capsys, value):
    # a usage error (argparse's usage and one error line), and nothing is written
    with pytest.raises(SystemExit) as exc:
        run_cli(["remesh", tmp_path / "a.ply", tmp_path / "b.ply", "-o", tmp_path / "out", "--jobs", value], capsys)
    errors = [ln for ln in capsys.readouterr().err.splitlines() if "error:" in ln]
    assert exc.value.code == 2 and len(errors) == 1 and "argument --jobs" in errors[0]
    assert not (tmp_path / "out").exists()


def _affinity_after_a_pause(_):
    import time

    time.sleep(0.3)
    return os.getpid(), tuple(sorted(os.sched_getaffinity(0)))


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs CPU affinity control and at least 2 cores")
def test_batch_workers_are_pinned_to_disjoint_cores():
    """--jobs N gives each worker its own share of the cores (unpinned, two workers on two cores
    were 1.85x slower than one)."""
    import concurrent.futures
    import multiprocessing as mp

    from prs_jax.cli.batch import _pin_batch_worker

    ctx = mp.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=ctx, initializer=_pin_batch_worker,
                                                initargs=(ctx.Value("i", 0), 2)) as pool:
        seen = dict(pool.map(_affinity_after_a_pause, range(6)))
    assert len(seen) == 2
    a, b = seen.values()
    assert a and b and not set(a) & set(b)
    assert set(a) | set(b) <= set(os.sched_getaffinity(0))


def test_remesh_refuses_a_tta_below_one_in_one_line(tmp_path, capsys):
    from prs_jax.coarse import make_coarse
    from prs_jax.mesh.io import save_mesh
    from prs_jax.shapes import generate_shape

    c = make_coarse(generate_shape(1), seed=1, resolution=28)
    save_mesh(tmp_path / "in.obj", c.mc_verts, c.mc_faces)
    code, _, err = run_cli(["remesh", tmp_path / "in.obj", "-o", tmp_path / "out.ply", "--tta", "0", "-q"], capsys)
    assert_one_line_error(code, err, "--tta")
    assert not (tmp_path / "out.ply").exists()

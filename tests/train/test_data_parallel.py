"""Data-parallel training (prs_jax.train.trainer): 2 forced CPU devices give the losses of 1 device.

Each run is a subprocess, because the device count is fixed when jax starts
(``XLA_FLAGS=--xla_force_host_platform_device_count=N``). The 2-device run also checks that the
batch really is split over both devices, that params stay replicated, that a data-parallel
checkpoint resumes, that a 1-device checkpoint resumes on 2 devices, and the error for a batch
that does not split.
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.support.synthetic import write_synthetic_shards

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STEPS, SPLIT = 6, 3

WORKER = r'''
import json, os, shutil, sys, time
t_start = time.perf_counter()
import jax
import numpy as np
from experiments.configs import tiny
from prs_jax.runtime import enable_compilation_cache
from prs_jax.train.trainer import Trainer

enable_compilation_cache()  # the pytest run's cache: resumed Trainers load the step compiled by the first
data_dir, workdir, steps, split = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
cfg = tiny.get_config("joint", data_dir).replace(num_steps=steps, eval_every=steps, checkpoint_every=split,
                                                 log_every=1)
lines = []
say = lambda s, **k: lines.append(s)
quiet = lambda *a, **k: None
out = {"device_count": jax.device_count()}
tr = Trainer(cfg, workdir, print_fn=say)
b = tr.example_batch()["verts"]
out["batch_devices"] = len(b.sharding.device_set)
out["batch_shard_shape"] = list(b.sharding.shard_shape(b.shape))
if jax.device_count() > 1:
    tr.train(split)  # interrupted: the checkpoint at `split` was written by the 2-device run
    tr = Trainer(cfg, workdir, print_fn=quiet)
    out["resumed_at"] = tr.step
tr.train()
out["losses"] = [r["loss"] for r in tr.records if r["split"] == "train"]
out["steps"] = [r["step"] for r in tr.records if r["split"] == "train"]
out["val_loss"] = [r["loss"] for r in tr.records if r["split"] == "val"]
leaves = jax.tree_util.tree_leaves(tr.state["params"])
out["params_replicated"] = all(x.sharding.is_fully_replicated for x in leaves)
out["params_devices"] = len(leaves[0].sharding.device_set)
np.savez(os.path.join(workdir, "params.npz"), *[np.asarray(x) for x in leaves])
with open(os.path.join(workdir, "done.tmp"), "w") as f:
    f.write("done")
os.replace(os.path.join(workdir, "done.tmp"), os.path.join(workdir, "done"))  # atomic: the run is complete
if jax.device_count() > 1:
    # a checkpoint of the 1-device run (argv[5], running alongside), restored at `split` on this mesh
    one = sys.argv[5]
    t_wait = time.perf_counter()
    while not os.path.exists(os.path.join(one, "done")) and time.perf_counter() - t_wait < 240:
        time.sleep(0.2)
    cross = workdir + "_from1"
    shutil.copytree(one, cross)
    for name in os.listdir(os.path.join(cross, "checkpoints")):
        if name.isdigit() and int(name) > split:
            shutil.rmtree(os.path.join(cross, "checkpoints", name))
    tr = Trainer(cfg, cross, print_fn=quiet)
    out["cross_resumed_at"] = tr.step
    tr.train()
    out["cross_losses"] = [r["loss"] for r in tr.records if r["split"] == "train"]
    try:
        Trainer(cfg.replace(batch_size=3), workdir + "_bad", print_fn=quiet)
    except ValueError as e:
        out["error"] = str(e)
out["first_line"] = lines[0]
out["seconds"] = time.perf_counter() - t_start
print("RESULT " + json.dumps(out))
'''


def _start(n_devices: int, data_dir: str, workdir: str, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=f"--xla_force_host_platform_device_count={n_devices}")
    return subprocess.Popen([sys.executable, "-c", WORKER, data_dir, workdir, str(STEPS), str(SPLIT), *extra],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(proc: subprocess.Popen) -> dict:
    try:
        stdout, stderr = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    assert proc.returncode == 0, stderr[-3000:]
    line = [x for x in stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("shards"))
    write_synthetic_shards(d, n_shards=2, patches_per_shard=16, n_shapes=4, seed=0)
    return d


@pytest.mark.slow  # two jax processes at once: 36 s on 2 free cores, 60-65 s on a loaded machine
def test_two_devices_match_one(data_dir, tmp_path):
    # both at once (each compiles mostly on one core); the 2-device run waits for the 1-device
    # run's checkpoints only for its last part
    one_dir, two_dir = str(tmp_path / "one"), str(tmp_path / "two")
    procs = [_start(1, data_dir, one_dir), _start(2, data_dir, two_dir, one_dir)]
    try:
        one, two = [_result(p) for p in procs]
    finally:  # a failed 1-device run must not leave the 2-device one waiting for it
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    # really one device, and really two
    assert one["device_count"] == 1 and one["batch_devices"] == 1
    assert one["first_line"] == "single device (cpu), batch 4", one["first_line"]
    assert two["device_count"] == 2 and two["batch_devices"] == 2 and two["batch_shard_shape"][0] == 2
    assert two["first_line"] == "data parallel: 2 cpu devices, batch 4 = 2 per device", two["first_line"]
    assert two["params_replicated"] and two["params_devices"] == 2
    # the same losses, step by step (the 2-device run was interrupted at SPLIT and resumed)
    assert one["steps"] == two["steps"] == list(range(1, STEPS + 1)) and two["resumed_at"] == SPLIT
    np.testing.assert_allclose(two["losses"], one["losses"], rtol=1e-4)
    np.testing.assert_allclose(two["val_loss"][-1], one["val_loss"][-1], rtol=1e-4)  # validation: sharded too
    with np.load(tmp_path / "one" / "params.npz") as a, np.load(tmp_path / "two" / "params.npz") as b:
        for k in a.files:
            np.testing.assert_allclose(b[k], a[k], rtol=1e-3, atol=1e-5)
    # a 1-device checkpoint resumes on 2 devices
    assert two["cross_resumed_at"] == SPLIT
    np.testing.assert_allclose(two["cross_losses"], one["losses"], rtol=1e-4)
    # a batch that does not split: one line that says what to do
    assert "not divisible by the 2 devices" in two["error"] and "\n" not in two["error"]

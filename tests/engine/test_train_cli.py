"""`planeseg train` in a subprocess: one tiny epoch, a loadable model file, one-line errors."""
import os
import subprocess
import sys

from toy_planes import TINY_MODEL, write_toy_dataset

from planesegnet.api import PlaneSegNet

# PASSIVE: OpenMP threads sleep instead of spinning, much faster on a CPU shared with other jobs
ENV = dict(os.environ, PYTHONWARNINGS="ignore", OMP_WAIT_POLICY="PASSIVE")


def _train(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "planesegnet", "train", *args], capture_output=True, text=True,
                          env=ENV, timeout=timeout)


def test_one_tiny_epoch_writes_a_loadable_model(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=4, seed=3)
    out = tmp_path / "run"
    proc = _train("planesegnet_lite", "model.backbone.pretrained=null", *TINY_MODEL, f"train.data={data}",
                  f"train.out={out}", "train.batch_size=2", "train.epochs=1", "train.workers=1",
                  "train.log_every=1", "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "2 iterations" in proc.stdout and "model:" in proc.stdout
    model = PlaneSegNet.from_pretrained(out / "model.safetensors")
    assert model.trained and model.cfg.input.width == 128 and model.cfg.fpn.channels == 32
    meta = model.metadata
    assert meta["iterations"] == 2 and meta["seed"] == 0 and meta["data"] == str(data.resolve())
    assert set(meta["final_losses"]) >= {"conf", "box", "mask", "semantic", "total"}
    planes = model.predict(__import__("numpy").zeros((96, 128, 3), "uint8"), score_threshold=0.0)
    assert planes.masks.shape[1:] == (96, 128)
    for name in ("config.yaml", "train_log.csv", "checkpoints/last.pt"):
        assert (out / name).is_file(), name


def test_errors_are_one_line(tmp_path):
    proc = _train("planesegnet_lite", "train.no_such_key=1")
    assert proc.returncode == 1 and "unknown config key train.no_such_key" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = _train("planesegnet_lite", f"train.data={tmp_path / 'missing'}")
    assert proc.returncode == 1 and "no such dataset folder" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = _train("--help")
    assert proc.returncode == 0 and "torchrun --nproc_per_node" in proc.stdout


def test_ctrl_c_writes_a_checkpoint_and_resume_finishes(tmp_path):
    import signal
    import time

    data = write_toy_dataset(tmp_path / "data", count=4, seed=3)
    out = tmp_path / "run"
    args = ["planesegnet_lite", "model.backbone.pretrained=null", *TINY_MODEL, f"train.data={data}",
            f"train.out={out}", "train.batch_size=2", "train.max_iters=400", "train.workers=0", "train.log_every=1",
            "--no-progress"]
    proc = subprocess.Popen([sys.executable, "-m", "planesegnet", "train", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not ((out / "train_log.csv").is_file()
                                              and len((out / "train_log.csv").read_text().splitlines()) > 3):
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr[-2000:]
    assert "continue with --resume" in stdout
    import torch

    stopped_at = torch.load(out / "checkpoints" / "last.pt", weights_only=True)["step"]
    assert 3 <= stopped_at < 400 and not (out / "model.safetensors").exists()
    # --resume before the overrides: the override is not taken for a checkpoint path
    done = _train("planesegnet_lite", "--resume", *args[1:-1], f"train.max_iters={stopped_at + 2}", "--no-progress")
    assert done.returncode == 0, done.stderr[-2000:]
    assert PlaneSegNet.from_pretrained(out / "model.safetensors").metadata["iterations"] == stopped_at + 2

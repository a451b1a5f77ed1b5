"""Device choice and multi-process training (training.devices): ``--device`` errors, two gloo ranks that
stay bit-identical and the torchrun command line (rank 0 alone writes, resume); a recipe run end to end
(``training.pipeline``, its machine.txt and train.log) is in test_recipes.py. Synthetic pieces stand in for the data (test_train's face)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from test_train import synth_landmarks, write_npz_folder
from training import data, devices, export, train

ROOT = Path(__file__).resolve().parents[2]


def synth_pieces(n=4, frames=220):
    """Pieces long enough for the slow window D (200 frames)."""
    return [data.Piece(name=f"p{i}#0", person=f"p{i}", clip=f"p{i}", start=0,
                       landmarks=synth_landmarks(i, frames)) for i in range(n)]


def no_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


# ---------------------------------------------------------------------------------------------- --device
def test_resolve_auto_is_the_cpu_without_a_gpu_and_cuda_names_the_fix(monkeypatch):
    no_gpu(monkeypatch)
    assert devices.resolve("cpu") == torch.device("cpu")
    assert devices.resolve("auto") == torch.device("cpu")
    with pytest.raises(devices.DeviceError, match="--device cpu"):
        devices.resolve("cuda")
    with pytest.raises(devices.DeviceError, match="use one of auto, cpu, cuda"):
        devices.resolve("tpu")
    assert devices.current() == devices.Ranks(0, 1) and devices.current().main and not devices.current().on


def test_cli_device_cuda_without_a_gpu_is_a_clear_error(monkeypatch, capsys, tmp_path):
    no_gpu(monkeypatch)
    write_npz_folder(tmp_path / "npz", n=3, frames=80)
    rc = train.main(["--device", "cuda", "--preset", "tiny", "--data", str(tmp_path / "npz"), "--max-iters", "1",
                     "--out", str(tmp_path / "r"), "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--device cuda" in err and "--device cpu" in err
    with pytest.raises(train.TrainError, match="--device"):
        train.TrainConfig(device="gpu")


# ---------------------------------------------------------------------------------------------- two gloo ranks
def _rank_worker(rank, world, init, out, kw):
    import torch.distributed as dist

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world)
    try:
        pieces = synth_pieces()
        tr = train.Trainer(train.TrainConfig(**kw), pieces, pieces)
        first = tr.sampler.sample(2)["pos"]                  # this rank's data stream
        summary = tr.run()
        torch.save({"gen": tr.gen.state_dict(), "ds": tr.ds.state_dict(), "first": torch.from_numpy(first),
                    "opt_g": tr.opt_g.state_dict()["state"], "summary": summary, "iter": tr.iter},
                   Path(out) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


@pytest.mark.parametrize("streams", [0, 2], ids=["classic", "long-horizon"])
def test_two_gloo_ranks_hold_identical_weights(tmp_path, streams):
    kw = dict(preset="tiny", batch_pairs=2, val_n=8, val_frames=10, out=str(tmp_path / "run"), progress=False,
              val_every=2, log_every=1, max_iters=3, seed=5, streams=streams, device="cpu",
              **({"horizon": 10, "stream_mean_s": 1.0} if streams else {}))
    init = f"file://{tmp_path / 'rendezvous'}"
    mp.spawn(_rank_worker, args=(2, init, str(tmp_path), kw), nprocs=2, join=True)
    a, b = (torch.load(tmp_path / f"rank{r}.pt", weights_only=False) for r in (0, 1))
    assert not torch.equal(a["first"], b["first"]), "the ranks drew the same data"
    for net in ("gen", "ds"):
        assert a[net].keys() == b[net].keys()
        for k in a[net]:
            assert torch.equal(a[net][k], b[net][k]), f"{net}.{k} differs between the ranks"
    for i in a["opt_g"]:
        assert torch.equal(a["opt_g"][i]["exp_avg"], b["opt_g"][i]["exp_avg"])
    assert a["iter"] == b["iter"] == 3
    assert a["summary"]["rank_weight_spread"] == 0.0 and a["summary"]["world_size"] == 2
    # rank 0 alone wrote the run folder: one start record, the checkpoint holds both ranks' streams
    recs = train.read_log(tmp_path / "run")
    assert [r["type"] for r in recs].count("start") == 1 and recs[-1]["type"] == "end"
    assert [r["iter"] for r in recs if r["type"] == "train"] == [1, 2, 3]
    ck = train.load_checkpoint(tmp_path / "run" / "last.pt")
    assert ck["world_size"] == 2 and len(ck["rng_ranks"]) == 2
    assert ck["rng_ranks"][0]["sampler"] == ck["rng"]["sampler"] != ck["rng_ranks"][1]["sampler"]
    for k, v in ck["gen"].items():
        assert torch.equal(v, a["gen"][k])


# ---------------------------------------------------------------------------------------------- torchrun
def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


def test_torchrun_two_cpu_processes_write_once_and_resume(tmp_path):
    write_npz_folder(tmp_path / "npz")
    out, w = tmp_path / "run", tmp_path / "w.safetensors"
    common = ["--data", str(tmp_path / "npz"), "--out", str(out), "--no-progress", "--val-every", "2",
              "--device", "cpu"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "training.train"]
    r = subprocess.run(cmd + common + ["--preset", "tiny", "--max-iters", "3", "--batch-pairs", "2", "--val-n", "8",
                                       "--val-frames", "10", "--log-every", "1", "--export", str(w)],
                       cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.count("done:") == 1, r.stdout                  # rank 0 alone reports
    recs = train.read_log(out)
    assert [x["type"] for x in recs].count("start") == 1
    end = recs[-1]
    assert end["type"] == "end" and end["iter"] == 3 and end["rank_weight_spread"] == 0.0 and end["world_size"] == 2
    assert json.loads((out / "config.json").read_text())["world_size"] == 2
    assert export.load(str(w)) is not None
    r = subprocess.run(cmd + common + ["--resume", "--max-iters", "4"], cwd=ROOT, env=_env(), capture_output=True,
                       text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    ck = train.load_checkpoint(out / "last.pt")
    assert ck["iter"] == 4 and len(ck["rng_ranks"]) == 2
    assert train.read_log(out)[-1]["rank_weight_spread"] == 0.0

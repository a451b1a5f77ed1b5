"""Weights export (SPEC.md section 7) and the parity fixtures (section 8)."""
import json

import numpy as np
import pytest
import torch
from safetensors import safe_open

from training import data, export, fixtures, models
from training import state as face_state


def trained_like(kind, **kw):
    """A generator as training leaves it: train mode, spectral norm on, a few power iterations done."""
    torch.manual_seed(3)
    gen = models.build_generator(models.GenConfig.preset(kind, "tiny", **kw))
    frames = 0.5 + 0.1 * torch.randn(2, 2, 136)
    vel0 = 0.01 * torch.randn(2, 136)
    for _ in range(3):
        gen(frames, vel0, 2)
    return gen


def run(gen, n=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    frames = 0.5 + 0.1 * torch.randn(4, 2, 136, generator=g)
    vel0 = 0.01 * torch.randn(4, 136, generator=g)
    gen.eval()
    with torch.no_grad():
        out = gen(frames, vel0, n)
    return torch.cat([out["recon"], out["pos"]], 1)


@pytest.mark.parametrize("kind", models.KINDS)
@pytest.mark.parametrize("variant", ["gan", "delta"])
def test_round_trip_f32(tmp_path, kind, variant):
    gen = trained_like(kind, variant=variant)
    meta = export.save(gen, tmp_path / "w.safetensors", train_info={"seed": 3, "preset": "tiny"})
    back, meta2 = export.load_with_meta(tmp_path / "w.safetensors")
    assert meta2 == meta
    assert back.cfg == gen.cfg
    assert torch.allclose(run(back), run(gen), atol=1e-6, rtol=0)
    with safe_open(str(tmp_path / "w.safetensors"), framework="pt") as f:
        assert sorted(f.keys()) == sorted(gen.tensor_names())
        assert all(f.get_tensor(k).dtype == torch.float32 for k in f.keys())
        m = f.metadata()
    assert m["format"] == "headmotion-weights" and m["version"] == "1" and m["kind"] == kind
    assert m["variant"] == variant and m["ablation"] == "none" and m["fps"] == "25" and m["landmarks"] == "68"
    assert json.loads(m["config"]) == gen.cfg.to_meta()
    assert json.loads(m["norm"]) == {"face_size": 0.45}
    assert json.loads(m["train"]) == {"seed": 3, "preset": "tiny"}


@pytest.mark.parametrize("kind", models.KINDS)
@pytest.mark.parametrize("variant", ["gan", "delta"])
def test_standardisation_is_folded(tmp_path, kind, variant):
    """Training-time input/output standardisation is folded into the exported tensors: the file loads
    as a plain generator (identity standardisation) that computes the same frames."""
    gen = trained_like(kind, variant=variant)
    gen.set_io(0.48, 0.2, 0.0045, 0.027 if variant == "delta" else 0.0045)
    ref = run(gen)
    meta = export.save(gen, tmp_path / "w.safetensors")
    back = export.load(tmp_path / "w.safetensors")
    assert back.io_meta() == {"pos_centre": 0.0, "pos_std": 1.0, "vel_std": 1.0, "out_std": 1.0, "basis": 0}
    # folding rescales the weights, so the float rounding differs: 2.3e-6 on an AMD EPYC's PyTorch kernels
    # (1.2e-7 to 3e-7 for the other cases), well below the 1e-4 the standardisation itself makes
    assert torch.allclose(run(back), ref, atol=1e-5, rtol=0)
    assert json.loads(meta["train"])["standardisation_folded"]["vel_std"] == pytest.approx(0.0045)
    plain = trained_like(kind, variant=variant)                      # same weights, identity standardisation
    assert not torch.allclose(run(plain), ref, atol=1e-4)            # so the standardisation mattered


@pytest.mark.parametrize("kind", models.KINDS)
def test_motion_basis_is_folded(tmp_path, kind):
    """A head in a motion basis exports as the ordinary (136, M) head computing the same frames."""
    gen = trained_like(kind, basis=6)
    torch.manual_seed(5)
    gen.set_basis(torch.randn(136, 6) * 0.5)
    gen.set_io(0.48, 0.2, 0.0045, 0.0045)
    ref = run(gen)
    export.save(gen, tmp_path / "w.safetensors")
    back = export.load(tmp_path / "w.safetensors")
    assert back.cfg.basis == 0 and back.cfg.to_meta() == gen.cfg.to_meta()
    assert torch.allclose(run(back), ref, atol=2e-6, rtol=0)
    with safe_open(str(tmp_path / "w.safetensors"), framework="pt") as f:
        head = "out.fc3.weight" if kind == "suhmo-rnn" else "head.fc2.weight"
        assert f.get_tensor(head).shape[0] == 136
    with pytest.raises(models.ModelConfigError, match="basis"):
        gen.set_basis(torch.randn(136, 5))
    with pytest.raises(models.ModelConfigError, match="basis"):
        models.GenConfig.preset(kind, "tiny", basis=137)


def test_set_io_rejects_bad_statistics():
    gen = trained_like("suhmo-rnn")
    for bad in ((0.5, 0.0, 1.0, 1.0), (0.5, 1.0, -1.0, 1.0), (float("nan"), 1.0, 1.0, 1.0)):
        with pytest.raises(models.ModelConfigError, match="set_io"):
            gen.set_io(*bad)


def test_spectral_norm_is_folded(tmp_path):
    gen = trained_like("suhmo-rnn")
    export.save(gen, tmp_path / "w.safetensors")
    with safe_open(str(tmp_path / "w.safetensors"), framework="pt") as f:
        for name in ("out.fc1.weight", "out.fc2.weight", "out.fc3.weight"):
            sigma = torch.linalg.matrix_norm(f.get_tensor(name), ord=2)
            assert abs(float(sigma) - 1.0) < 0.2, f"{name}: folded weights have spectral norm ~1, got {sigma}"
        raw = gen.out.fc1.parametrizations.weight.original
        assert not torch.allclose(f.get_tensor("out.fc1.weight"), raw)


@pytest.mark.parametrize("kind", models.KINDS)
def test_round_trip_f16(tmp_path, kind):
    gen = trained_like(kind)
    export.save(gen, tmp_path / "h.safetensors", dtype="f16")
    with safe_open(str(tmp_path / "h.safetensors"), framework="pt") as f:
        assert all(f.get_tensor(k).dtype == torch.float16 for k in f.keys())
    back = export.load(tmp_path / "h.safetensors")
    a, b = run(back), run(gen)
    moved = (b - b[:, :1]).abs().max()                   # untrained tiny models move a lot per frame
    diff = (a - b).abs().max()
    assert diff < 5e-3 * moved, f"f16 export drifts by {diff} (motion {moved})"
    size32 = export.save(gen, tmp_path / "f.safetensors") and (tmp_path / "f.safetensors").stat().st_size
    assert (tmp_path / "h.safetensors").stat().st_size < 0.6 * size32


def test_save_is_deterministic(tmp_path):
    gen = trained_like("suhmo-transformer")
    export.save(gen, tmp_path / "a.safetensors", train_info={"b": 1, "a": [1, 2]})
    export.save(gen, tmp_path / "b.safetensors", train_info={"a": [1, 2], "b": 1})
    assert (tmp_path / "a.safetensors").read_bytes() == (tmp_path / "b.safetensors").read_bytes()


def test_ablation_metadata(tmp_path):
    gen = trained_like("suhmo-rnn", pair_mixing=False)
    meta = export.save(gen, tmp_path / "w.safetensors", ablation="no-pair-g,no-joint-d")
    assert meta["ablation"] == "no-joint-d,no-pair-g"
    assert json.loads(meta["config"])["pair_mixing"] is False
    with pytest.raises(export.ExportError, match="pair_mixing"):
        export.save(gen, tmp_path / "x.safetensors", ablation="none")
    with pytest.raises(export.ExportError, match="unknown ablation"):
        export.save(trained_like("suhmo-rnn"), tmp_path / "x.safetensors", ablation="no-frame-d")


def test_save_refuses_bad_values(tmp_path):
    gen = trained_like("suhmo-rnn")
    with pytest.raises(export.ExportError, match="dtype"):
        export.save(gen, tmp_path / "x.safetensors", dtype="bf16")
    with pytest.raises(export.ExportError, match="variant"):
        export.save(gen, tmp_path / "x.safetensors", variant="delta")
    with torch.no_grad():
        gen.lstm.weight_hh[0, 0] = float("nan")
    with pytest.raises(export.ExportError, match="NaN"):
        export.save(gen, tmp_path / "x.safetensors")
    gen2 = trained_like("suhmo-rnn")
    with torch.no_grad():
        gen2.init.fc1.weight[0, 0] = 1e6
    with pytest.raises(export.ExportError, match="f16"):
        export.save(gen2, tmp_path / "x.safetensors", dtype="f16")
    assert not (tmp_path / "x.safetensors").exists()


def test_load_rejects_bad_files(tmp_path):
    with pytest.raises(export.ExportError, match="not found"):
        export.load(tmp_path / "missing.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all!")
    with pytest.raises(export.ExportError, match="not a readable"):
        export.load(tmp_path / "junk.safetensors")
    gen = trained_like("suhmo-rnn")
    tensors = gen.export_tensors()
    meta = export.save(gen, tmp_path / "ok.safetensors")
    cases = {
        "version": ({**meta, "version": "2"}, tensors, "version"),
        "format": ({**meta, "format": "other"}, tensors, "format"),
        "config": ({**meta, "config": "{"}, tensors, "JSON"),
        "missing": (meta, {k: v for k, v in tensors.items() if k != "lstm.bias_hh"}, "missing"),
        "extra": (meta, {**tensors, "spare": torch.zeros(2)}, "unexpected"),
        "shape": (meta, {**tensors, "out.fc3.bias": torch.zeros(135)}, "shape"),
        "size": ({**meta, "config": json.dumps({**json.loads(meta["config"]), "hidden": 0})}, tensors, "hidden"),
    }
    for name, (m, t, match) in cases.items():
        export.write_safetensors(tmp_path / f"{name}.safetensors", t, m)
        with pytest.raises(export.ExportError, match=match):
            export.load(tmp_path / f"{name}.safetensors")


def test_export_cli_from_checkpoint(tmp_path):
    gen = trained_like("suhmo-rnn", variant="delta")
    ck = {"gen_config": {**gen.cfg.to_meta(), "kind": "suhmo-rnn", "variant": "delta", "ablation": "none"},
          "gen": gen.state_dict(), "train_info": {"iterations": 3, "preset": "tiny"}}
    torch.save(ck, tmp_path / "ck.pt")
    assert export.main([str(tmp_path / "ck.pt"), str(tmp_path / "out.safetensors")]) == 0
    back, meta = export.load_with_meta(tmp_path / "out.safetensors")
    assert meta["variant"] == "delta" and json.loads(meta["train"])["iterations"] == 3
    assert torch.allclose(run(back), run(gen), atol=1e-6, rtol=0)
    assert export.main([str(tmp_path / "ck.pt"), str(tmp_path / "h.safetensors"), "--f16"]) == 0
    assert export.main([str(tmp_path / "nope.pt"), str(tmp_path / "x.safetensors")]) == 2
    torch.save({"something": 1}, tmp_path / "bad.pt")
    assert export.main([str(tmp_path / "bad.pt"), str(tmp_path / "x.safetensors")]) == 2


# --------------------------------------------------------------------------------------------------
# fixtures
# --------------------------------------------------------------------------------------------------
def test_fixtures_are_current():
    problems = fixtures.check(fixtures.DEFAULT_OUT)
    assert not problems, "run `python -m training.fixtures` and commit tests/fixtures/: " + "; ".join(problems)


def _fixture_files():
    """The model-run fixtures (noise-pair and face-norm hold no model run; they have their own tests)."""
    return sorted(p for p in fixtures.DEFAULT_OUT.glob("*.fixture.safetensors")
                  if p.name not in ("noise-pair.fixture.safetensors", "face-norm.fixture.safetensors"))


def test_fixture_set_is_complete():
    names = {p.name for p in _fixture_files()}
    for spec in fixtures.FIXTURES:
        assert f"{spec.name}.fixture.safetensors" in names
        assert (fixtures.DEFAULT_OUT / f"{spec.name}.safetensors").is_file()
    total = sum(p.stat().st_size for p in fixtures.DEFAULT_OUT.iterdir())
    # 4.4 MB with the latent fixtures, 5.7 MB with the shipped Transformer head sizes (E 64, 1.3 MB),
    # 6.6 MB with the slow and mode-origin fixtures (rnn-semantic-origin: 0.23 MB), 6.8 MB with the activity
    # envelope's (rnn-semantic-activity: 0.23 MB)
    assert total < 7e6, f"fixture folder grew to {total / 1e6:.1f} MB"


@pytest.mark.parametrize("path", _fixture_files(), ids=lambda p: p.name)
def test_fixture_replays(path):
    """Re-running each fixture's inputs through its weights (read back) gives its recorded outputs."""
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
        t = {k: f.get_tensor(k) for k in f.keys()}
    assert meta["format"] == "headmotion-fixture" and meta["version"] == "1"
    k = int(meta["observed"])
    assert t["input.frames"].shape == (2, k, 136) and t["input.vel0"].shape == (2, 136)
    stages = json.loads(meta["stages"])
    assert stages and all(s in t and t[s].dim() in (1, 2) and t[s].shape[0] == 2 for s in stages)
    gen = export.load(fixtures.DEFAULT_OUT / meta["weights"])
    expected = {"step0", "step1"} | ({"encode"} if gen.cfg.semantic else set())
    assert {s.split(".")[0] for s in stages} == expected
    trace = {}
    latent = {}
    if "latent_keys" in meta:                         # latent / slow models (SPEC 9.7-9.8): the rows' keys
        latent = dict(latent_keys=np.array([int(k) for k in json.loads(meta["latent_keys"])], np.uint64),
                      latent_scale=float(meta.get("latent_scale", 1.0)),
                      slow_scale=float(meta.get("slow_scale", 1.0)),
                      activity_scale=float(meta.get("activity_scale", 1.0)))
    assert (gen.slow_layer is not None) == ("slow_scale" in meta)
    assert gen.cfg.has_activity == ("activity_scale" in meta)      # the activity envelope (SPEC 9.9)
    # the mode origin (SPEC 9.5, issue 27 item 5): the weights' own config key; the replay passes none
    assert float(meta.get("mode_origin", 0.0)) == gen.cfg.mode_origin
    with torch.no_grad():
        stream, recon = gen.begin(t["input.frames"], t["input.vel0"], trace, 2, ref=t.get("input.ref"), **latent)
        frames, states = [], []
        for _ in range(120):
            frames.append(stream.advance())
            states.append(stream.shown)
        frames = torch.stack(frames, 1)
    if gen.cfg.semantic:
        assert torch.allclose(torch.stack(states, 1), t["output.states"], atol=1e-5, rtol=0)
        assert torch.equal(stream.engaged.float(), t["output.engaged"])
        probe, _ = face_state.bound(t["bound.probe_in"], gen.face.lo, gen.face.hi, gen.face.margin)
        assert torch.allclose(probe, t["bound.probe_out"], atol=1e-6, rtol=0)
    assert torch.allclose(frames, t["output.frames"], atol=1e-5, rtol=0)
    assert set(trace) == set(stages)
    for s in stages:
        assert torch.allclose(trace[s], t[s], atol=1e-5, rtol=0), s
    if k > 1:
        assert torch.allclose(recon, t["output.recon"], atol=1e-5, rtol=0)
    out = t["output.frames"]
    assert torch.isfinite(out).all() and out.abs().max() < 3
    assert (out[:, -1] - t["input.frames"][:, -1]).abs().max() > 0.02, "fixture motion must be visible"


def test_fixture_partner_is_augmented_copy():
    ref = fixtures.reference_face(fixtures.DEFAULT_OUT)
    with safe_open(str(fixtures.DEFAULT_OUT / "rnn-gan.fixture.safetensors"), framework="pt") as f:
        frames = f.get_tensor("input.frames").numpy()
        meta = f.metadata()
    draws = json.loads(meta["draws"])
    assert np.array_equal(frames[0, 0], ref)
    again, vel0, d = models.make_pair(ref, fixtures.NOISE, np.random.default_rng(int(meta["seed"])))
    assert np.array_equal(again[1], frames[1, 0]) and d["flip"] == draws["flip"]
    assert np.allclose(d["vel"], draws["vel"])


def test_noise_pair_fixture_matches_make_pair():
    """The partner-augmentation fixture (read by the Rust tests) is what make_pair computes from its draws."""
    with safe_open(str(fixtures.DEFAULT_OUT / "noise-pair.fixture.safetensors"), framework="np") as f:
        t = {k: f.get_tensor(k) for k in f.keys()}
    ref = t["ref"]
    for i, (fp, rm, tr, iv) in enumerate(t["settings"]):
        p = ref.astype(np.float64).reshape(68, 2)
        if t["draws.flip"][i]:
            p = data.flip(p)
        p = 0.5 + (p - 0.5) * float(t["draws.rescale"][i])
        lo, hi = np.maximum(p.min(0), 0), np.maximum(0.99 - p.max(0), 0)
        off = -tr * lo + t["draws.u"][i] * tr * (lo + hi)
        assert np.allclose(off, t["draws.offset"][i], atol=1e-6)
        assert np.allclose((p + off).reshape(-1), t["partner"][i], atol=1e-6)
        assert np.allclose(t["vel0"][i], np.tile(t["draws.vel"][i], (1, 68)), atol=0)
        assert np.abs(t["draws.vel"][i]).max() <= iv + 1e-7


def test_face_norm_fixture_matches_spec2():
    with safe_open(str(fixtures.DEFAULT_OUT / "face-norm.fixture.safetensors"), framework="np") as f:
        t = {k: f.get_tensor(k) for k in f.keys()}
    for pix, norm, (cx, cy, sc) in zip(t["pixels"], t["normalised"], t["mapping"]):
        prm = data.fit_norm(pix)
        assert np.allclose([prm.cx, prm.cy], [cx, cy], rtol=1e-6) and np.isclose(prm.scale, sc, rtol=1e-5)
        assert np.allclose(data.normalise(pix, prm).reshape(-1), norm, atol=1e-5)
        box = norm.reshape(68, 2)
        assert np.isclose((box.max(0) - box.min(0)).max(), 0.45, atol=1e-5)

"""The vision policy, Python side: the state without the cube and the goal, camera
frames through a conv stem per view, trained from a dataset's frames dir and exported as a
bundle whose encoder takes the frames as uint8 [1, V, H, W, 3] and whose manifest names them.

Everything runs on the tiny synthetic dataset of ``vision_data.py`` (no simulator, no renderer):
a sample's frame is the one of the data.parquet row it starts at; a vision config on a dataset
without frames is a clear error naming the command that renders them; training a few steps and
exporting gives the contract's graph and manifest; ONNX Runtime runs the exported graphs as
PyTorch does; a state config trains and exports exactly as before.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CORRIDOR_STRICT"):
    import torch  # noqa: E402  (a hard requirement under make test)
else:
    torch = pytest.importorskip("torch")

from corridor_vla import export as ex  # noqa: E402
from corridor_vla import train as tr  # noqa: E402
from corridor_vla import wire  # noqa: E402
from corridor_vla.data import FramesMissingError, load_dataset, load_frames, random_shift  # noqa: E402

import vision_data as vd  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
FIELDS = ["q", "gripper", "ee_pos"]
SIZE = 16

VISION = {
    "data": {"state_fields": FIELDS},
    "model": {"enc_dim": 32, "enc_layers": 1, "enc_heads": 2, "exp_dim": 48, "exp_layers": 2, "exp_heads": 2, "patch": 5},
    "train": {"steps": 12, "batch": 32, "lr": 1e-3, "warmup": 4, "log_every": 4, "eval_every": 8, "ckpt_every": 100, "threads": 1},
    "image": {"cameras": vd.CAMERAS, "width": SIZE, "height": SIZE, "shift": 2, "channels": [8, 16], "keypoints": 8, "tokens": 2,
              "max_age_ms": 60.0},
}


def _cfg(**over):
    raw = {k: dict(v) for k, v in VISION.items()}
    for sec, d in over.items():
        raw.setdefault(sec, {}).update(d)
    return tr._merge(raw)


@pytest.fixture(scope="module")
def vdata(tmp_path_factory) -> Path:
    return vd.make_dataset(tmp_path_factory.mktemp("vision") / "ds", n_episodes=8, seed=3, size=SIZE)


@pytest.fixture(scope="module")
def trained(vdata, tmp_path_factory):
    out = tmp_path_factory.mktemp("vision-run")
    final = tr.train(_cfg(), str(vdata), str(out))
    return out, final


# ---------------------------------------------------------------------------------------------
# Data
def test_a_samples_frame_is_the_row_it_starts_at(vdata, tmp_path):
    import pyarrow.parquet as pq

    ds = load_dataset(vdata, state_fields=FIELDS, frames=True)
    tab = pq.read_table(vdata / "data.parquet")
    ee = np.stack(tab.column("observation.ee_pos").to_numpy(zero_copy_only=False))
    expert = tab.column("action.expert").to_numpy(zero_copy_only=False)
    assert ds.state.shape == (len(ds), 11) and ds.state_fields == FIELDS
    im = ds.images(np.arange(len(ds)))
    assert im.dtype == np.uint8 and im.shape == (len(ds), 2, SIZE, SIZE, 3)
    rows = np.array([vd.frame_row(x) for x in im])
    assert np.array_equal(rows, ds.row)  # each frame is its sample's row, though the file order is shuffled
    assert np.allclose(ds.state[:, 8:11], ee[ds.row])  # ... which is the row the state was read from
    assert expert[ds.row].all() and not np.array_equal(ds.row, np.sort(ds.row))
    # a random subset in random order, and two datasets together (rows index each one's own frames)
    pick = np.random.default_rng(0).permutation(len(ds))[:40]
    assert np.array_equal([vd.frame_row(x) for x in ds.images(pick)], ds.row[pick])
    other = vd.make_dataset(tmp_path / "other", n_episodes=4, seed=9, size=SIZE)
    both = load_dataset([vdata, other], state_fields=FIELDS, frames=True)
    assert len(both) == len(ds) + len(load_dataset(other, state_fields=FIELDS))
    assert set(both.source.tolist()) == {0, 1}
    sel = np.flatnonzero(both.source == 1)[:10]
    got = both.images(sel)
    want = np.load(other / "frames" / "frames.npy")[both.row[sel]]
    assert np.array_equal(got, want)
    # the state policy's state is unchanged by the field mechanism
    full = load_dataset(vdata)
    assert full.state.shape[1] == 17 and np.array_equal(full.state[:, :11], ds.state)


def test_frames_that_do_not_match_their_dataset_are_refused(vdata, tmp_path):
    d = vd.make_dataset(tmp_path / "d", n_episodes=3, seed=1, size=SIZE)
    meta = json.loads((d / "frames" / "meta.json").read_text())
    np.save(d / "frames" / "frames.npy", np.zeros((meta["rows"] - 1, 2, SIZE, SIZE, 3), np.uint8))
    with pytest.raises(ValueError, match="its meta.json says"):
        load_frames(d)
    (d / "frames" / "meta.json").write_text(json.dumps({**meta, "rows": meta["rows"] - 1}))
    with pytest.raises(ValueError, match=r"rows of frames for the \d+ rows .*render-dataset"):
        load_dataset(d, frames=True)
    small = vd.make_dataset(tmp_path / "small", n_episodes=3, seed=1, size=8)
    with pytest.raises(ValueError, match="same cameras and size"):
        load_dataset([vdata, small], frames=True)
    # Same cameras and size, frames of another scene (an older goal marker): refused too.
    other = vd.make_dataset(tmp_path / "other", n_episodes=3, seed=1, size=SIZE)
    m = json.loads((other / "frames" / "meta.json").read_text())
    (other / "frames" / "meta.json").write_text(json.dumps({**m, "scene_hash": 12345}))
    with pytest.raises(ValueError, match="shows an older scene"):
        load_dataset([vdata, other], frames=True)
    load_dataset([vdata, vd.make_dataset(tmp_path / "same", n_episodes=3, seed=1, size=SIZE)], frames=True)


def test_a_vision_config_on_a_dataset_without_frames_names_the_render_command(tmp_path):
    d = vd.make_dataset(tmp_path / "noframes", n_episodes=3, seed=2, size=SIZE, frames=False)
    with pytest.raises(FramesMissingError, match=rf"{d}: no camera frames .*render them first: corridor-camera render-dataset {d}"):
        tr.train(_cfg(), str(d), str(tmp_path / "run"))
    # the command line: exit 2 and one line
    assert tr.main(["--data", str(d), "--out", str(tmp_path / "run2"), "--set", "image.cameras=[\"front\", \"side\"]",
                    "--set", "image.width=16", "--set", "image.height=16"]) == 2
    # a state config does not need frames
    tr.train(tr._merge({"model": VISION["model"], "train": {**VISION["train"], "steps": 2}}), str(d), str(tmp_path / "state"))


def test_image_config_keys_are_checked(vdata, tmp_path):
    with pytest.raises(SystemExit, match=r"\[image\]: missing \['width', 'height'\]"):
        tr._merge({"image": {"cameras": ["front"]}})
    with pytest.raises(SystemExit, match=r"\[image\]: unknown keys \['colour'\]"):
        tr._merge({"image": {"cameras": ["front"], "width": 8, "height": 8, "colour": True}})
    with pytest.raises(SystemExit, match=r"\[model\]: `image` is set by the \[image\] table"):
        tr._merge({"model": {"image": {}}})
    with pytest.raises(SystemExit, match=r"state fields \['q', 'qd', 'q'\]"):
        tr._merge({"data": {"state_fields": ["q", "qd", "q"]}})
    # cameras or size other than the frames'
    with pytest.raises(SystemExit, match=r"cameras \['side', 'front'\] of 16x16, but the datasets' frames are \['front', 'side'\]"):
        tr.train(_cfg(image={"cameras": ["side", "front"]}), str(vdata), str(tmp_path / "run"))
    with pytest.raises(SystemExit, match="of 32x16"):
        tr.train(_cfg(image={"width": 32}), str(vdata), str(tmp_path / "run"))


def test_random_shift_moves_each_view_by_at_most_pad_pixels():
    rng = np.random.default_rng(0)
    im = rng.integers(0, 256, (6, 2, 12, 12, 3), dtype=np.uint8)
    assert random_shift(im, 0, rng) is im
    out = random_shift(im, 3, np.random.default_rng(1))
    assert out.shape == im.shape and out.dtype == np.uint8
    padded = np.pad(im, ((0, 0), (0, 0), (3, 3), (3, 3), (0, 0)), mode="edge")
    moved = 0
    for i in range(6):
        for j in range(2):
            hits = [(y, x) for y in range(7) for x in range(7) if np.array_equal(padded[i, j, y : y + 12, x : x + 12], out[i, j])]
            assert hits, "every view is a crop of its edge-padded self"
            moved += hits[0] != (3, 3)
    assert moved > 6  # the views are shifted independently, most of them off centre


# ---------------------------------------------------------------------------------------------
# Model
def test_the_encoder_reads_every_view_and_the_state_encoder_is_unchanged():
    cfg = _cfg()
    torch.manual_seed(0)
    m = tr.build_model(cfg)
    st, tk = torch.randn(2, 11), torch.tensor([0, 2])
    im = torch.randint(0, 256, (2, 2, SIZE, SIZE, 3), dtype=torch.uint8)
    with torch.no_grad():
        ctx, anc = m.encoder(st, tk, im)
        assert m.encoder.n_tokens == 3 + 2 * 2 + 1 + 3  # fields, 2 tokens x 2 views, task, anchors
        assert ctx.shape == (2, m.encoder.n_tokens, 32) and anc.shape == (2, 3, 3)
        for v in range(2):
            im2 = im.clone()
            im2[:, v] = 255 - im2[:, v]
            assert not torch.allclose(m.encoder(st, tk, im2)[0], ctx, atol=1e-4), f"view {v} changes nothing"
    with pytest.raises(ValueError, match="needs the camera frames"):
        m.encoder(st, tk)
    # The state policy: the same parameters, in the same order and initialization, as without the
    # vision code (a training of the state recipe gives the same weights with or without it; test_training
    # and make train check the rest).
    state_cfg = tr._merge({"model": VISION["model"]})
    torch.manual_seed(0)
    a = tr.build_model(state_cfg)
    assert not any("stems" in k for k in a.state_dict())
    assert tr.dump_toml(state_cfg) == tr.dump_toml(tr._merge({"model": VISION["model"]}))
    assert "image" not in state_cfg and "state_fields" not in state_cfg["data"]
    with pytest.raises(ValueError, match="takes no image"):
        a.encoder(torch.randn(1, 17), torch.tensor([0]), im[:1])


# ---------------------------------------------------------------------------------------------
# Training and export
def test_vision_training_and_export(trained, tmp_path):
    import onnx

    out, final = trained
    assert final["step"] == 12 and np.isfinite(final["ema_loss"])
    ck = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ck["frames"] == {"cameras": vd.CAMERAS, "width": SIZE, "height": SIZE, "cameras_hash": wire.cameras_hash(vd.CAMERAS)}
    saved = tomllib.loads((out / "train_config.toml").read_text())
    assert saved["image"]["cameras"] == vd.CAMERAS and saved["data"]["state_fields"] == FIELDS

    bundle = tmp_path / "bundle"
    ex.export_bundle(out / "checkpoint.pt", bundle)
    g = onnx.load(str(bundle / "encoder.onnx"))
    ins = {i.name: i.type.tensor_type for i in g.graph.input}
    assert list(ins) == ["state", "task", "image"]
    assert ins["image"].elem_type == onnx.TensorProto.UINT8
    assert [d.dim_value for d in ins["image"].shape.dim] == [1, 2, SIZE, SIZE, 3]
    assert [d.dim_value for d in ins["state"].shape.dim] == [1, 11]
    assert [o.name for o in g.graph.output] == ["context", "anchors"]
    exp = onnx.load(str(bundle / "expert.onnx"))
    assert [i.name for i in exp.graph.input] == ["context", "z", "s"]

    man = tomllib.loads((bundle / "manifest.toml").read_text())
    assert man["image"] == {"input": "image", "cameras": vd.CAMERAS, "width": SIZE, "height": SIZE,
                            "cameras_hash": wire.cameras_hash(vd.CAMERAS), "max_age_ms": 60.0}
    assert man["state"]["fields"] == FIELDS and len(man["state"]["mean"]) == len(man["state"]["std"]) == 11
    assert set(man) == {"format", "name", "version", "chunk", "flow", "state", "action", "anchors", "image", "corridor"}


def test_vision_bundle_frames_hash_is_the_datasets(trained, vdata):
    meta = json.loads((vdata / "frames" / "meta.json").read_text())
    ck = torch.load(trained[0] / "checkpoint.pt", weights_only=False)
    assert ck["frames"]["cameras_hash"] == meta["cameras_hash"]


def test_onnx_runtime_runs_the_vision_graphs_as_pytorch(trained, tmp_path):
    from corridor_vla.ort import BundleSessions, OrtUnavailable

    out, _ = trained
    bundle = tmp_path / "bundle"
    ex.export_bundle(out / "checkpoint.pt", bundle)
    try:
        sess = BundleSessions(bundle)
    except OrtUnavailable as e:
        pytest.fail(str(e)) if os.environ.get("CORRIDOR_STRICT") else pytest.skip(str(e))
    model, cfg, stats, _, _ = ex.load_checkpoint(out / "checkpoint.pt")
    rng = np.random.default_rng(5)
    for _ in range(3):
        st = rng.standard_normal(11).astype(np.float32)
        im = rng.integers(0, 256, (2, SIZE, SIZE, 3), dtype=np.uint8)
        task = int(rng.integers(0, 3))
        ctx, anc = sess.encode(st, task, im)
        with torch.no_grad():
            tctx, tanc = model.encoder(torch.from_numpy(st)[None], torch.tensor([task]), torch.from_numpy(im)[None])
        np.testing.assert_allclose(ctx, tctx.numpy(), atol=1e-5)
        np.testing.assert_allclose(anc, tanc[0].numpy(), atol=1e-5)
    # the whole sampler on the probes, through verify_bundle (ONNX Runtime against PyTorch)
    rep = ex.verify_bundle(out / "checkpoint.pt", bundle, n_probe=4)
    assert rep["ort_parity"] == "pass", rep
    assert rep["ort_max_abs_diff_actions"] <= 1e-4 and rep["ort_max_abs_diff_anchors"] <= 1e-4
    assert rep["encoder_inputs"] == ["state", "task", "image"]
    # The Rust policy (corridor-policy, the frames published on {prefix}/image before each
    # observation) gives the same chunks; a binary without the camera path says why it did not run.
    if rep["rust_parity"] == "skipped":
        msg = f"Rust parity of the vision bundle not run: {rep['reason']}"
        pytest.fail(msg) if os.environ.get("CORRIDOR_STRICT") else pytest.skip(msg)
    assert rep["rust_parity"] == "pass", rep
    assert rep["max_abs_diff_actions"] <= 1e-4 and rep["max_abs_diff_anchors"] <= 1e-4
    # the comparison sees the frames: the same noise with another image gives another chunk
    assert rep["control_other_image_min_diff"] > 1e-3 and rep["control_other_seed_min_diff"] > 1e-3, rep


def test_a_state_model_exports_as_before(vdata, tmp_path):
    cfg = tr._merge({"model": VISION["model"], "train": {**VISION["train"], "steps": 3}})
    tr.train(cfg, str(vdata), str(tmp_path / "run"))
    bundle = tmp_path / "bundle"
    ex.export_bundle(tmp_path / "run" / "checkpoint.pt", bundle)
    import onnx

    assert [i.name for i in onnx.load(str(bundle / "encoder.onnx")).graph.input] == ["state", "task"]
    text = (bundle / "manifest.toml").read_text()
    assert "[image]" not in text and 'fields = ["q", "gripper", "ee_pos", "object", "goal"]' in text
    assert "image" not in tomllib.loads((bundle / "train_config.toml").read_text())


def test_the_shipped_manifest_is_what_the_exporter_writes_for_its_config():
    """manifest_text on the shipped bundle's training config and its own statistics gives the
    shipped manifest.toml byte for byte (the vision additions change nothing for a state
    bundle)."""
    from corridor_vla.data import Stats

    b = REPO / "model" / "bundles" / "default"
    with open(b / "train_config.toml", "rb") as f:
        cfg = tr._merge(tomllib.load(f))
    text = (b / "manifest.toml").read_text()
    man = tomllib.loads(text)
    stats = Stats(np.asarray(man["state"]["mean"], np.float32), np.asarray(man["state"]["std"], np.float32),
                  np.asarray(man["action"]["mean"], np.float32), np.asarray(man["action"]["std"], np.float32),
                  float(man["anchors"]["std"][0]))
    got = ex.manifest_text(cfg, stats, man["chunk"]["step_period_ms"])
    got += ex.monitor_section(json.loads((b / "corridor_calibration.json").read_text()))
    assert got == text


def test_serve_samples_a_vision_checkpoint_from_the_observations_frame(trained, tmp_path):
    """corridor_vla.serve's TorchPolicy on a vision checkpoint: the chunk for an observation and
    its frame is the export check's PyTorch chunk (same state fields, noise and image); without
    a frame, or with another observation's, it refuses; its manifest is the export's."""
    import corridor_sdk as sdk
    from corridor_vla.noise import SamplerNoise
    from corridor_vla.serve import TorchPolicy

    out, _ = trained
    pol = TorchPolicy(out / "checkpoint.pt", seed=3)
    assert pol.state_fields == FIELDS and pol.frame_spec == sdk.FrameSpec(wire.cameras_hash(vd.CAMERAS), 2, SIZE, SIZE, 60_000_000)
    model, cfg, stats, _, _ = ex.load_checkpoint(out / "checkpoint.pt")
    rng = np.random.default_rng(4)
    states = ex._probe_states(stats, 3, rng, FIELDS)
    obs = ex.probe_observations(states, np.array([0, 1, 2]), fields=FIELDS)
    images = rng.integers(0, 256, (3, 2, SIZE, SIZE, 3), dtype=np.uint8)
    frames = ex.probe_frames(obs, images, wire.cameras_hash(vd.CAMERAS))
    noise = SamplerNoise(3)
    for o, f, st, im in zip(obs, frames, states, images):
        view = sdk.ObservationView(o, sdk.FrameView(f))
        if o.flags & wire.OBS_FLAG_EPISODE_START:
            pol.reset()
            noise.reset()
        got = pol.act(view)
        a, k = ex.torch_chunk(model, stats, st, int(o.task_id), noise.draw(o, 500) * np.float32(1.0), int(cfg["export"]["flow_steps"]),
                              None, 0.0, image=im)
        np.testing.assert_allclose(got.actions, a[:, :7], atol=1e-6)
        np.testing.assert_allclose(got.anchors, k, atol=1e-6)
    with pytest.raises(ValueError, match="needs the observation's camera frame"):
        pol.act(sdk.ObservationView(obs[1]))
    with pytest.raises(ValueError, match="frame is not usable: .*later than"):
        pol.act(sdk.ObservationView(obs[1], sdk.FrameView(frames[2])))
    bundle = tmp_path / "b"
    ex.export_bundle(out / "checkpoint.pt", bundle)
    assert pol.manifest() == (bundle / "manifest.toml").read_text()


def test_the_vision_recipe():
    """configs/vision.toml: the state without the cube and the goal, no relative tokens, the two
    cameras at 64 x 64, the default recipe's model otherwise."""
    cfg = tr.load_config(REPO / "model" / "train" / "configs" / "vision.toml")
    default = tr.load_config(REPO / "model" / "train" / "configs" / "default.toml")
    assert tr.state_fields(cfg) == FIELDS and cfg["model"]["relative"] == []
    assert cfg["image"]["cameras"] == ["front", "side"] and (cfg["image"]["width"], cfg["image"]["height"]) == (64, 64)
    assert {k: v for k, v in cfg["model"].items() if k != "relative"} == {k: v for k, v in default["model"].items() if k != "relative"}
    assert cfg["loss"] == default["loss"]
    m = tr.build_model(cfg)
    assert m.cfg.field_names == FIELDS and m.cfg.image.views == 2 and m.encoder.n_tokens == 3 + 4 + 1 + 3

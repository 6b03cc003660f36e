"""Training smoke run: a few hundred steps on a small recorded dataset, the loss decreases, then
export the bundle and check that the Rust ort sampler (the real `corridor-policy` binary, over
iceoryx2) and the PyTorch sampler give the same chunk for the same noise (max abs diff <= 1e-4).

Needs the `sim-bridge` and `corridor-policy` binaries (release or debug build) and the
`iceoryx2` Python package; without them the affected tests are skipped with the reason.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np

import pytest

def _missing(reason: str) -> None:
    """Skip for a developer without the prerequisite; fail under `make test` (CORRIDOR_STRICT=1),
    which builds everything first, so a missing piece there is a bug, not a skip."""
    if os.environ.get("CORRIDOR_STRICT"):
        pytest.fail(reason)
    pytest.skip(reason)


if os.environ.get("CORRIDOR_STRICT"):
    import torch  # noqa: E402  (a hard requirement under make test)
else:
    torch = pytest.importorskip("torch")

from corridor_vla import export as ex  # noqa: E402
from corridor_vla import train as tr  # noqa: E402
from corridor_vla.data import load_dataset  # noqa: E402
from corridor_vla.wire import DP, DPOS, DROT, GRIPPER  # noqa: E402

REPO = Path(__file__).resolve().parents[3]


def _binary(name: str) -> Path | None:
    for prof in ("release", "debug"):
        p = REPO / "target" / prof / name
        if p.exists():
            return p
    return None


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    sb = _binary("sim-bridge")
    if sb is None:
        _missing("sim-bridge not built (cargo build --release -p corridor-record --bin sim-bridge)")
    out = tmp_path_factory.mktemp("demos")
    subprocess.run([str(sb), "record", "-n", "6", "--seed", "11", "--out", str(out)], check=True, capture_output=True, timeout=300)
    assert (out / "data.parquet").exists()
    return out


SMALL = {
    "model": {"enc_dim": 32, "enc_layers": 1, "enc_heads": 2, "exp_dim": 48, "exp_layers": 2, "exp_heads": 2, "patch": 5},
    "train": {"steps": 300, "batch": 64, "lr": 1e-3, "warmup": 20, "log_every": 10, "eval_every": 100, "ckpt_every": 150,
              "threads": 1},
}


def _cfg(**over):
    raw = {k: dict(v) for k, v in SMALL.items()}
    for sec, d in over.items():
        raw.setdefault(sec, {}).update(d)
    return tr._merge(raw)


def test_dataset_chunks_and_anchors(demos):
    ds = load_dataset(demos, t=50, k=3)
    n = len(ds)
    assert ds.chunk.shape == (n, 50, 10) and ds.state.shape == (n, 17) and ds.anchors.shape == (n, 3)
    assert np.all(ds.anchors[:, -1] == 49) and np.all(np.diff(ds.anchors, axis=1) > 0)
    # the chunk of frame t starts with frame t's action; the padded tail does not move
    last = np.flatnonzero(np.diff(ds.episode) != 0)[0]  # last frame of the first episode
    assert np.all(ds.chunk[last, 1:, : DROT.stop] == 0) and np.all(ds.chunk[last, 1:, DP] == 0)
    assert np.all(ds.chunk[last, 1:, GRIPPER] == ds.chunk[last, 0, GRIPPER])
    assert ds.state[0, 7] == -1.0  # gripper command in force at the episode start: open
    rl = load_dataset(demos, t=50, k=3, dpos_source="realized")
    assert np.array_equal(rl.chunk[..., DPOS], rl.chunk[..., DP])
    assert np.array_equal(rl.chunk[..., DROT.start : GRIPPER + 1], ds.chunk[..., DROT.start : GRIPPER + 1])


def test_windows_are_the_rows_the_executor_executed(demos):
    """Recorded through the executor, a window is the next T executed *rows*: the start ramp
    stretches a chunk's first row over several frames, which are one row of the window (its
    realized dp summed over them), not repeated rows."""
    import pyarrow.parquet as pq

    tab = pq.read_table(demos / "data.parquet")
    ep = tab.column("episode_index").to_numpy()
    rows = np.stack([tab.column("action.chunk_seq").to_numpy(), tab.column("action.chunk_row").to_numpy()], 1)[ep == ep[0]]
    stretched = int(((rows[1:] == rows[:-1]).all(1)).sum())
    assert stretched > 0, "the first chunk's first row spans several frames (the ramp)"
    ds = load_dataset(demos, t=50, k=3)
    e0 = ds.episode == ds.episode[0]
    c = ds.chunk[e0]
    # frames 0 and 1 execute the same row: the same window
    assert (rows[0] == rows[1]).all() and np.array_equal(c[0, :, DPOS], c[1, :, DPOS])
    # no window starts with a repeated row: consecutive rows of the first window differ
    assert not np.any(np.all(c[0, 1:5, DPOS] == c[0, :4, DPOS], axis=1))
    # the realized dp of the stretched first row is the sum over its frames
    rdp = np.stack(tab.column("action.realized_delta_pos").to_numpy(zero_copy_only=False))[ep == ep[0]]
    n0 = int(np.argmax(~(rows == rows[0]).all(1)))
    assert np.allclose(c[0, 0, DP], rdp[:n0].sum(0), atol=1e-6)
    # commanded and realized are different columns (extra-A is not degenerate)
    assert not np.allclose(ds.chunk[..., DPOS], ds.chunk[..., DP], atol=1e-4)


def test_segment_mean_anchor_targets():
    import torch

    from corridor_vla.torch_ops import anchor_targets

    dp = torch.arange(2 * 6 * 3, dtype=torch.float64).reshape(2, 6, 3)
    idx = torch.tensor([[1, 3, 5], [0, 4, 5]])
    got = anchor_targets(dp, idx, target="segment_mean")
    want = torch.stack([torch.stack([dp[b, lo : hi + 1].mean(0) for lo, hi in zip([0] + [int(i) + 1 for i in idx[b, :-1]], idx[b].tolist())]) for b in range(2)])
    assert torch.allclose(got, want)
    assert torch.equal(anchor_targets(dp, idx), dp.gather(1, idx[..., None].expand(-1, -1, 3)))
    with pytest.raises(ValueError):
        anchor_targets(dp, idx, target="median")


def test_rust_noise_is_deterministic_and_normal():
    a = ex.rust_noise(3, 20000)
    assert np.array_equal(a[500:1000], ex.rust_noise(3, 500, skip_values=500))
    assert abs(a.mean()) < 0.03 and abs(a.std() - 1) < 0.03
    assert not np.array_equal(a[:500], ex.rust_noise(4, 500))


def _loss_curve(out: Path):
    recs = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    return [r["loss"] for r in recs if "loss" in r and not r.get("final")], recs[-1]


def test_train_smoke_loss_decreases_then_export_parity(demos, tmp_path):
    out = tmp_path / "run"
    final = tr.train(_cfg(), str(demos), str(out))
    losses, last = _loss_curve(out)
    assert last["final"] and last["step"] == 300
    first, end = np.mean(losses[:3]), np.mean(losses[-5:])
    assert end < 0.7 * first, f"loss did not decrease enough: {first:.3f} -> {end:.3f}"
    assert (out / "checkpoint.pt").exists() and (out / "train_config.toml").exists()
    assert final["loss_backend"] in ("rust", "torch")

    bundle = tmp_path / "bundle"
    info = ex.export_bundle(out / "checkpoint.pt", bundle)
    assert {"encoder.onnx", "expert.onnx", "manifest.toml"} <= {p.name for p in bundle.iterdir()}
    assert info["bytes"] < 5 * 1024 * 1024
    # The export writes portable graphs (no CPU-dependent operator; corridor_vla.portable), and the
    # Rust parity below is checked on them.
    import onnx

    from corridor_vla import portable

    for g in portable.GRAPHS:
        assert portable.cpu_dependent_ops(onnx.load(str(bundle / g))) == [], g
    pb = _binary("corridor-policy")
    if pb is None:
        _missing("corridor-policy not built: parity not checked")
    try:
        import iceoryx2  # noqa: F401
    except ImportError:
        _missing("the iceoryx2 Python package is missing (make setup-train)")
    rep = ex.verify_bundle(out / "checkpoint.pt", bundle, policy_bin=pb, n_probe=4)
    assert rep["rust_parity"] == "pass", rep
    assert rep["max_abs_diff_actions"] <= 1e-4 and rep["max_abs_diff_anchors"] <= 1e-4
    # the comparison is sensitive to the noise: another seed's noise gives another chunk
    assert rep["control_other_seed_min_diff"] > 1e-3, rep


@pytest.mark.parametrize(
    "over",
    [
        {"model": {"anchors": "off"}},
        {"model": {"anchors": "pos"}},
        {"data": {"extra_a": False, "anchor_mode": "uniform"}},
        {"loss": {"buffer": False}},
        {"loss": {"consistency": False, "loss_backend": "torch"}},
        {"data": {"dpos_source": "commanded"}},
        {"loss": {"anchor_target": "step"}},
        {"loss": {"anchor_target": "segment_mean"}},
        {"data": {"dpos_source": "realized"}, "loss": {"corridor_space": "position"}},
        {"model": {"relative": ["goal-ee_pos", "object-ee_pos"]}},
    ],
    ids=["anchors-off", "anchors-pos", "no-extra-a-uniform", "no-buf", "no-cons-torch", "dpos-commanded", "anchor-step", "anchor-segment-mean", "dpos-realized-pos-space", "relative-tokens"],
)
def test_ablation_switches_train(demos, tmp_path, over):
    cfg = _cfg(**over)
    cfg["train"]["steps"] = 20
    final = tr.train(cfg, str(demos), str(tmp_path / "run"))
    assert np.isfinite(final["ema_loss"])


def test_weight_average_leaves_the_raw_weights_alone_and_exports(demos, tmp_path):
    """train.ema_decay keeps a moving average beside the weights: the raw weights of the run are
    bit-identical to the same run without it (it draws no random numbers), the average differs
    from them, and export picks either; asking a checkpoint without one for it is a clear error."""
    import torch

    def run(name, **train_over):
        cfg = _cfg(train={"steps": 60, **train_over})
        tr.train(cfg, str(demos), str(tmp_path / name))
        return torch.load(tmp_path / name / "checkpoint.pt", weights_only=False)

    plain, avg = run("plain"), run("avg", ema_decay=0.9)
    assert "model_ema" not in plain and "model_ema" in avg
    for k, v in plain["model"].items():
        assert torch.equal(v, avg["model"][k]), f"raw weight {k} changed by the average"
    moved = [k for k, v in avg["model"].items() if v.is_floating_point() and not torch.allclose(v, avg["model_ema"][k])]
    assert moved, "the averaged weights equal the raw ones: the average was never updated"

    raw_model = ex.load_checkpoint(tmp_path / "avg" / "checkpoint.pt", "raw")[0]
    ema_model = ex.load_checkpoint(tmp_path / "avg" / "checkpoint.pt", "ema")[0]
    k = moved[0]
    assert torch.equal(raw_model.state_dict()[k], avg["model"][k])
    assert torch.equal(ema_model.state_dict()[k], avg["model_ema"][k])
    with pytest.raises(ValueError, match="no averaged weights"):
        ex.load_checkpoint(tmp_path / "plain" / "checkpoint.pt", "ema")
    with pytest.raises(SystemExit):
        tr.train(_cfg(train={"steps": 5, "ema_decay": 1.0}), str(demos), str(tmp_path / "bad"))
    # --weights ema through the CLI, without the parity run (test_train_smoke covers it)
    assert ex.main(["--checkpoint", str(tmp_path / "avg" / "checkpoint.pt"), "--out", str(tmp_path / "b"), "--weights", "ema",
                    "--no-verify"]) == 0
    assert ex.main(["--checkpoint", str(tmp_path / "plain" / "checkpoint.pt"), "--out", str(tmp_path / "b2"), "--weights", "ema",
                    "--no-verify"]) == 2


REL = {"relative": ["goal-ee_pos", "object-ee_pos"]}


def test_relative_tokens_see_raw_differences_only():
    """A relative-position token reads A - B in metres from the de-normalized state: moving the
    EE and the goal by the same raw offset leaves it unchanged, moving the goal alone does not;
    an entry naming no 3-wide field is refused."""
    import torch
    from corridor_vla.data import FIELD_WIDTHS, STATE_FIELDS

    cfg = _cfg(model=REL)
    model = tr.build_model(cfg)
    s_dim = sum(FIELD_WIDTHS[f] for f in STATE_FIELDS)
    mean, std = torch.linspace(-0.3, 0.4, s_dim), torch.linspace(0.05, 0.3, s_dim)
    model.encoder.set_state_stats(mean, std)
    off = {f: sum(FIELD_WIDTHS[g] for g in STATE_FIELDS[: STATE_FIELDS.index(f)]) for f in STATE_FIELDS}
    raw = mean + std * torch.randn(s_dim, generator=torch.Generator().manual_seed(3))

    def enc_input(raw_state):
        return ((raw_state - mean) / std)[None]

    shifted = raw.clone()
    for f in ("ee_pos", "goal"):
        shifted[off[f] : off[f] + 3] += torch.tensor([0.05, -0.02, 0.03])
    with torch.no_grad():
        # the relative token's input, as the encoder forms it through its buffers
        def rel_in(x):
            r = x * model.encoder.state_std + model.encoder.state_mean
            a, b = model.encoder.rel[0]
            return r[0, a : a + 3] - r[0, b : b + 3]

        assert torch.allclose(rel_in(enc_input(raw)), rel_in(enc_input(shifted)), atol=1e-5)
        moved = raw.clone()
        moved[off["goal"] : off["goal"] + 3] += 0.05
        assert not torch.allclose(rel_in(enc_input(raw)), rel_in(enc_input(moved)), atol=1e-3)
        # in metres, not normalized units: moving the goal by 5 cm moves goal - EE by 5 cm
        assert torch.allclose(rel_in(enc_input(moved))[:3] - rel_in(enc_input(raw))[:3], torch.full((3,), 0.05), atol=1e-5)
    with pytest.raises(ValueError, match="3-wide state fields"):
        tr.build_model(_cfg(model={"relative": ["goal-q"]}))


def test_ensemble_of_two_trainings_exports_with_parity(demos, tmp_path):
    """Two trainings (seeds 0 and 1, relative tokens on) exported as one bundle: the ensemble's
    velocity is the members' mean, the Rust sampler reproduces it, and a member of another
    config is refused."""
    import torch

    runs = []
    for seed in (0, 1):
        cfg = _cfg(model=REL, train={"steps": 40, "seed": seed})
        tr.train(cfg, str(demos), str(tmp_path / f"s{seed}"))
        runs.append(tmp_path / f"s{seed}" / "checkpoint.pt")
    ens, *_ = ex.load_checkpoint(runs)
    members = [ex.load_checkpoint(r)[0] for r in runs]
    st, tk = torch.randn(2, sum(ens.cfg.field_widths)), torch.tensor([0, 2])
    z, s = torch.randn(2, ens.cfg.t, ens.cfg.d), torch.tensor([0.7, 0.3])
    with torch.no_grad():
        ctx, anc = ens.encoder(st, tk)
        outs = [m.encoder(st, tk) for m in members]
        assert torch.allclose(anc, (outs[0][1] + outs[1][1]) / 2, atol=1e-6)
        v = ens.expert(ctx, z, s)
        want = (members[0].expert(outs[0][0], z, s) + members[1].expert(outs[1][0], z, s)) / 2
        assert torch.allclose(v, want, atol=1e-5)
        assert not torch.allclose(v, members[0].expert(outs[0][0], z, s), atol=1e-3), "the members are the same model"

    bundle = tmp_path / "bundle"
    info = ex.export_bundle(runs, bundle)
    assert info["context_shape"][1] == 2 * members[0].encoder.n_tokens
    assert "An ensemble of 2 trainings (training seeds 0, 1)" in (bundle / "manifest.toml").read_text()
    assert (bundle / "metrics.member2.jsonl").exists()
    pb = _binary("corridor-policy")
    if pb is None:
        _missing("corridor-policy not built: parity not checked")
    rep = ex.verify_bundle(runs, bundle, policy_bin=pb, n_probe=4)
    assert rep["rust_parity"] == "pass", rep

    other = tmp_path / "other"
    tr.train(_cfg(train={"steps": 5}), str(demos), str(other))
    with pytest.raises(ValueError, match="config differs"):
        ex.load_checkpoint([runs[0], other / "checkpoint.pt"])


def test_chunk_anchors_agree_with_the_training_labels():
    """The anchors an anchor-free policy reads off its own chunk (data.chunk_anchors, numpy) are
    the training labels of that chunk (torch_ops.anchor_targets on the same selection)."""
    from corridor_vla.data import chunk_anchors, select_anchors_np
    from corridor_vla.torch_ops import anchor_targets

    rng = np.random.default_rng(3)
    for trial in range(20):
        dp = np.cumsum(rng.normal(0, 1e-3, (50, 3)), axis=0)
        for mode in ("rdp", "uniform"):
            idx = select_anchors_np(dp[None], 3, mode, 1e-3)[0]
            for label in ("step", "segment_mean"):
                want = anchor_targets(torch.from_numpy(dp[None]), torch.from_numpy(idx[None]), target=label)[0].numpy()
                np.testing.assert_allclose(chunk_anchors(dp, 3, mode, 1e-3, label), want, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError):
        chunk_anchors(dp, 3, "rdp", 1e-3, "median")


def test_anchor_free_model_exports_with_anchors_from_its_chunk(demos, tmp_path):
    """model.anchors = "off" (the ablations without an anchor head) exports: the manifest says
    the anchors come from the chunk, and the Rust policy derives the same anchors as PyTorch."""
    cfg = _cfg(model={"anchors": "off"})
    cfg["train"]["steps"] = 20
    tr.train(cfg, str(demos), str(tmp_path / "run"))
    bundle = tmp_path / "bundle"
    ex.export_bundle(tmp_path / "run" / "checkpoint.pt", bundle)
    text = (bundle / "manifest.toml").read_text()
    assert 'source = "chunk"' in text and f'label = "{cfg["loss"].get("anchor_target", "step")}"' in text
    pb = _binary("corridor-policy")
    if pb is None:
        _missing("corridor-policy not built: parity not checked")
    rep = ex.verify_bundle(tmp_path / "run" / "checkpoint.pt", bundle, policy_bin=pb, n_probe=4)
    assert rep["rust_parity"] == "pass", rep
    assert rep["control_other_seed_min_diff"] > 1e-3, rep


def test_rust_and_torch_loss_backends_agree(demos):
    from corridor_vla.policy import backend_available

    if not backend_available("rust"):
        _missing("corridor_vla._corridor not built")
    cfg = _cfg()
    _, _, st, task, ch, anc = tr.prepare(cfg, str(demos))
    vals = {}
    for be in ("rust", "torch"):
        c = _cfg(loss={"loss_backend": be})
        torch.manual_seed(0)
        m = tr.build_model(c)
        torch.manual_seed(1)
        loss, logs = m.loss(st[:32], task[:32], ch[:32], anc[:32])
        loss.backward()
        vals[be] = (logs, torch.cat([p.grad.reshape(-1) for p in m.parameters() if p.grad is not None]))
    for k in ("l_fm", "l_dp", "l_corr", "loss"):
        assert vals["rust"][0][k] == pytest.approx(vals["torch"][0][k], rel=1e-4, abs=1e-6), k
    torch.testing.assert_close(vals["rust"][1], vals["torch"][1], rtol=1e-3, atol=1e-6)


def test_takeover_episodes_give_states_from_the_policy_and_labels_from_the_expert(tmp_path):
    """`sim-bridge record --takeover-bundle`: the shipped policy drives the first part of each
    takeover episode, the expert the rest. The policy's frames are recorded (flag
    `action.expert` false) and come before the expert's; `load_dataset` builds samples from
    the expert's frames only, each window holding expert rows only."""
    import pyarrow.parquet as pq

    sb = _binary("sim-bridge")
    if sb is None:
        _missing("sim-bridge not built (cargo build --release -p corridor-record --bin sim-bridge)")
    out = tmp_path / "tk"
    cmd = [str(sb), "record", "-n", "1", "--tasks", "push", "--seed", "5", "--settle-s", "0.5",
           "--takeover-bundle", str(REPO / "model/bundles/default"), "--takeover-episodes", "4", "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    tab = pq.read_table(out / "data.parquet")
    ep = tab.column("episode_index").to_numpy()
    expert = tab.column("action.expert").to_numpy(zero_copy_only=False).astype(bool)
    ok = tab.column("episode_success").to_numpy(zero_copy_only=False).astype(bool)
    seq = tab.column("action.chunk_seq").to_numpy()
    assert expert[ep == 0].all(), "the plain episode is the expert's throughout"
    policy_frames = 0
    for e in range(1, 5):
        m = expert[ep == e]
        # policy frames first, then (if the policy did not finish alone) the expert's
        first = int(np.argmax(m)) if m.any() else len(m)
        assert not m[:first].any() and m[first:].all(), f"episode {e}: one hand-over"
        policy_frames += first
        if 0 < first < len(m):
            s = seq[ep == e]
            assert s[first] > s[:first].max(), "the expert's chunks follow the policy's"
    assert policy_frames > 20, "the policy drove part of the takeover episodes"
    ds = load_dataset(out, t=50, k=3)
    want = sum(int((expert & (ep == e)).sum()) for e in np.unique(ep) if ok[ep == e][0])
    assert len(ds) == want, "one sample per expert frame of the successful episodes"
    # Non-vacuity: without the flag the policy's frames would be samples too.
    assert want < sum(int((ep == e).sum()) for e in np.unique(ep) if ok[ep == e][0])


def test_sim_bridge_calibrate_gives_the_policys_floors_and_combines_them_with_the_experts(demos, tmp_path):
    """`sim-bridge calibrate`: the shipped policy's own floors from its successful episodes
    (monitor observing only), written alone and, with `--with`, combined with an expert
    calibration (each floor the larger); bad input is refused with a clear line."""
    sb = _binary("sim-bridge")
    if sb is None:
        _missing("sim-bridge not built (cargo build --release -p corridor-record --bin sim-bridge)")
    out = tmp_path / "cal"
    cmd = [str(sb), "calibrate", "-n", "3", "--tasks", "reach", "--seed", "2", "--bundle", str(REPO / "model/bundles/default"),
           "--with", str(demos / "corridor_calibration.json"), "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    pol = json.loads((out / "policy_calibration.json").read_text())
    both = json.loads((out / "corridor_calibration.json").read_text())
    exp = json.loads((demos / "corridor_calibration.json").read_text())
    assert pol["episodes"] >= 1 and pol["checks"] > 0 and "observing only" in pol["source"]
    for k in ("delta_min", "drift_min"):
        assert both[k] == max(pol[k], exp[k]), (k, both[k], pol[k], exp[k])
    assert "expert" in both["source"] and "policy" in both["source"]
    bad = subprocess.run([str(sb), "calibrate", "-n", "1", "--bundle", str(tmp_path / "nope"), "--out", str(out)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "--bundle" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def test_resume_continues_and_a_finished_checkpoint_resumes_to_its_end(demos, tmp_path):
    # The corridor study continues an interrupted training with --resume: from a checkpoint
    # before the end it trains on to the step count; from one already at the end (killed after
    # the last save, before its final record) it only writes that record.
    out = tmp_path / "run"
    tr.train(_cfg(train={"steps": 6, "ckpt_every": 3}), str(demos), str(out))
    final = tr.train(_cfg(train={"steps": 6, "ckpt_every": 3}), str(demos), str(out), resume=True)
    assert final["step"] == 6 and final["final"]
    final = tr.train(_cfg(train={"steps": 9, "ckpt_every": 3}), str(demos), str(out), resume=True)
    assert final["step"] == 9

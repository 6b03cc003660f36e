"""End to end: a recording converted, a tiny ACT trained by lerobot-train for a few steps, served
through corridor_sdk (no compiled extension in this process) to the real corridor-executor
for one lockstep episode. It proves the plumbing, not a success rate (model/train/lerobot/README.md
has that)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import binary

TINY_ACT = ["--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.chunk_size=10",
            "--policy.n_action_steps=10", "--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64",
            "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.n_vae_encoder_layers=1"]


@pytest.fixture(scope="module")
def checkpoint(recording, tmp_path_factory):
    from corridor_lerobot import export

    root = tmp_path_factory.mktemp("lr")
    export.export(recording, root / "ds", tasks=["reach"], log=lambda *_: None)
    out = root / "train"
    lerobot_train = Path(sys.executable).with_name("lerobot-train")
    r = subprocess.run([str(lerobot_train), "--dataset.repo_id=corridor/demos", f"--dataset.root={root / 'ds'}",
                        "--dataset.video_backend=pyav", *TINY_ACT, "--steps=3", "--batch_size=4", "--num_workers=0",
                        "--save_freq=3", "--log_freq=1", f"--output_dir={out}", "--wandb.enable=false"],
                       capture_output=True, text=True, timeout=600, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert r.returncode == 0, r.stderr[-3000:]
    ck = out / "checkpoints" / "last" / "pretrained_model"
    assert (ck / "model.safetensors").exists() and (ck / "policy_preprocessor.json").exists()
    return ck


def test_the_checkpoint_answers_a_chunk_of_the_wire_shape(checkpoint):
    """The worker maps an SDK observation to the LeRobot features and returns T x 7 within bounds."""
    import numpy as np

    from corridor_lerobot.serve import make, observation_features, sdk

    S = sdk()
    pol = make(checkpoint)
    raw = S.Observation()
    raw.n_joints, raw.task_id, raw.gripper = 7, 0, -1.0
    for name, v in (("ee_pos", [0.4, 0.0, 0.4]), ("goal", [0.5, 0.1, 0.3]), ("object", [0.5, -0.1, 0.02])):
        getattr(raw, name)[:] = v
    raw.q[0:7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]
    raw.ee_quat[:] = [1, 0, 0, 0]
    raw.ee_cmd_quat[:] = [1, 0, 0, 0]
    obs = S.ObservationView(raw)
    feats = observation_features(obs)
    np.testing.assert_array_equal(feats["observation.state"],
                                  np.float32([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, -1.0, 0.4, 0.0, 0.4]))
    assert feats["observation.state"].shape == (11,) and feats["observation.environment_state"].shape == (6,)
    np.testing.assert_array_equal(feats["observation.environment_state"], np.float32([0.5, -0.1, 0.02, 0.5, 0.1, 0.3]))
    a = pol.act(obs)
    assert a.shape == (10, 7) and np.all(np.isfinite(a))
    pc = S.prepare_chunk(a)  # what serve() sends: raises if a row broke the executor's bounds
    assert pc.t == 10 and pc.anchors_derived


def test_a_lerobot_policy_drives_one_episode_through_the_sdk(checkpoint, tmp_path):
    from corridor_lerobot.evaluate import evaluate

    exe = binary("corridor-executor")
    res = evaluate(checkpoint, "reach", 1, 1000, out_dir=tmp_path, executor=exe, timeout_s=300)
    assert res["episodes"] == 1, res
    # an untrained policy's chunks may be refused (corridor, IK) but some must get through
    assert res["chunks_sent"] > 0 and 1 <= res["chunks_accepted"] <= res["chunks_sent"], res
    assert res["stop_reason"].startswith("the executor left"), res
    assert res["successes"] in (0, 1) and res["wilson95"][0] <= res["success_rate"] <= res["wilson95"][1]
    rep = json.loads(Path(res["executor_summary"]).read_text())
    assert len(rep["episodes"]) == 1


def test_serve_cli_refuses_a_folder_without_a_checkpoint(tmp_path):
    r = subprocess.run([sys.executable, "-m", "corridor_lerobot.serve", "--checkpoint", str(tmp_path), "--prefix", "x",
                        "--connect-timeout-s", "0.5"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "corridor_lerobot.serve: error:" in r.stderr and "no config.json" in r.stderr and "Traceback" not in r.stderr


def test_serve_cli_without_executor_exits_3(checkpoint):
    r = subprocess.run([sys.executable, "-m", "corridor_lerobot.serve", "--checkpoint", str(checkpoint), "--prefix",
                        f"lr-none-{os.getpid()}", "--connect-timeout-s", "0.5"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 3, (r.returncode, r.stderr[-2000:])
    assert "no executor" in r.stderr

"""corridor_lerobot.export: a sim-bridge recording becomes a LeRobot 0.6 dataset that
``LeRobotDataset`` reads unchanged, frame for frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import synth


def _load(root: Path, **kw):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("corridor/demos", root=root, video_backend="pyav", **kw)


def _export(src: Path, out: Path, **kw):
    from corridor_lerobot import export

    return export.export(src, out, log=lambda *_: None, **kw)


def test_every_frame_arrives_as_recorded(tmp_path):
    from corridor_lerobot.features import ENV_NAMES, STATE_NAMES

    lengths, tasks = [5, 9, 4], [0, 1, 2]
    cols = synth.columns(lengths, tasks, seed=3)
    src = synth.write(tmp_path / "rec", cols)
    s = _export(src, tmp_path / "out")
    assert s["episodes"] == 3 and s["frames"] == sum(lengths) and s["tasks"] == {"reach": 1, "push": 1, "pick_place": 1}

    ds = _load(tmp_path / "out")
    assert len(ds) == sum(lengths) and ds.num_episodes == 3 and ds.fps == 20
    assert ds.meta.info.codebase_version.startswith("v3"), ds.meta.info.codebase_version
    assert ds.features["observation.state"]["names"] == STATE_NAMES and len(STATE_NAMES) == 11
    assert ds.features["observation.environment_state"]["names"] == ENV_NAMES and len(ENV_NAMES) == 6
    for i in range(len(ds)):
        f = ds[i]
        env = cols["observation.environment_state"][i]
        want_state = np.concatenate([cols["observation.joint_pos"][i], cols["observation.gripper_cmd"][i],
                                     cols["observation.ee_pos"][i]])
        np.testing.assert_array_equal(f["observation.state"].numpy(), want_state)
        np.testing.assert_array_equal(f["observation.environment_state"].numpy(), np.concatenate([env[0:3], env[7:10]]))
        np.testing.assert_array_equal(f["action"].numpy(), cols["action"][i])
        np.testing.assert_array_equal(f["corridor.planned_delta_pos"].numpy(), cols["action.planned_delta_pos"][i])
        np.testing.assert_array_equal(f["corridor.environment_state"].numpy(), env)
        assert int(f["episode_index"]) == cols["episode_index"][i] and int(f["frame_index"]) == cols["frame_index"][i]
        assert f["task"] == cols["task"][i]
        assert int(f["corridor.task_id"]) == cols["task_index"][i] and int(f["corridor.seed"]) == cols["seed"][i]
        assert abs(float(f["timestamp"]) - cols["frame_index"][i] / 20) < 1e-6


def test_lerobot_types_only_state_environment_and_action_as_policy_features(tmp_path):
    from lerobot.configs.types import FeatureType
    from lerobot.utils.feature_utils import dataset_to_policy_features

    src = synth.write(tmp_path / "rec", synth.columns([6, 6], [0, 0]))
    _export(src, tmp_path / "out")
    pf = dataset_to_policy_features(_load(tmp_path / "out").meta.features)
    got = {k: (v.type, tuple(v.shape)) for k, v in pf.items()}
    assert got == {"observation.state": (FeatureType.STATE, (11,)), "observation.environment_state": (FeatureType.ENV, (6,)),
                   "action": (FeatureType.ACTION, (7,))}, got


def test_action_chunks_by_delta_timestamps_and_stats(tmp_path):
    """What lerobot-train asks for an ACT chunk: the next T actions, padded past the episode end."""
    cols = synth.columns([8, 5], [0, 0])
    src = synth.write(tmp_path / "rec", cols)
    _export(src, tmp_path / "out")
    ds = _load(tmp_path / "out", delta_timestamps={"action": [t / 20 for t in range(6)]})
    f = ds[10]  # episode 1, frame 2: 3 frames left
    assert tuple(f["action"].shape) == (6, 7)
    np.testing.assert_array_equal(f["action"][:3].numpy(), cols["action"][10:13])
    assert f["action_is_pad"].tolist() == [False, False, False, True, True, True]
    st = ds.meta.stats["observation.state"]
    want = np.concatenate([cols["observation.joint_pos"], cols["observation.gripper_cmd"], cols["observation.ee_pos"]], axis=1)
    np.testing.assert_allclose(np.asarray(st["mean"]).reshape(-1), want.mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(st["max"]).reshape(-1), want.max(0), rtol=1e-6)


def test_task_filter_success_filter_and_renumbering(tmp_path):
    cols = synth.columns([4, 5, 6, 7], [1, 0, 0, 2], success=[True, True, False, True])
    src = synth.write(tmp_path / "rec", cols)
    s = _export(src, tmp_path / "out", tasks=["reach"], only_success=True)
    assert s["episodes"] == 1 and s["frames"] == 5
    ds = _load(tmp_path / "out")
    assert len(ds) == 5 and ds.num_episodes == 1
    f = ds[0]
    assert int(f["episode_index"]) == 0 and int(f["corridor.source_episode"]) == 1 and int(f["corridor.seed"]) == 101
    np.testing.assert_array_equal(f["action"].numpy(), cols["action"][4])

    s = _export(src, tmp_path / "out2", max_episodes=2)
    assert s["episodes"] == 2 and s["frames"] == 9 and s["tasks"] == {"push": 1, "reach": 1}


def test_without_the_gripper_command_column_it_is_the_previous_action(tmp_path):
    cols = synth.columns([5], [0])
    src = synth.write(tmp_path / "rec", cols, drop=["observation.gripper_cmd"])
    _export(src, tmp_path / "out")
    ds = _load(tmp_path / "out")
    g = [float(ds[i]["observation.state"][7]) for i in range(5)]
    assert g == [-1.0, *cols["action"][:4, 6].tolist()]


@pytest.mark.parametrize("case, match", [
    ("fps", r"fps = 10, the executor's chunk-step rate is 20 Hz"),
    ("missing", r"missing column\(s\) observation.ee_pos"),
    ("gap", r"episode 0: frame_index is not 0..4"),
    ("timestamps", r"timestamps are not frame_index / 20"),
    ("task", r"unknown task\(s\) stack"),
    ("nothing", r"no episode of .* matched"),
    ("exists", r"exists; remove it or pass --overwrite"),
    ("absent", r"nowhere not found \(record demonstrations with `sim-bridge record"),
])
def test_bad_input_is_an_export_error(tmp_path, case, match):
    from corridor_lerobot.export import ExportError

    cols = synth.columns([5, 3], [0, 0])
    kw = {}
    if case == "gap":
        cols["frame_index"][2] = 7
    if case == "timestamps":
        cols["timestamp"][1] = 0.3
    src = synth.write(tmp_path / "rec", cols, fps=10.0 if case == "fps" else 20.0,
                      drop=["observation.ee_pos"] if case == "missing" else ())
    out = tmp_path / "out"
    if case == "task":
        kw["tasks"] = ["stack"]
    if case == "nothing":
        kw["tasks"] = ["push"]
    if case == "exists":
        out.mkdir()
    if case == "absent":
        src = tmp_path / "nowhere"
    with pytest.raises(ExportError, match=match):
        _export(src, out, **kw)
    if case == "nothing":
        assert not out.exists()


def test_cli_writes_a_json_summary_and_overwrites_on_request(tmp_path, capsys):
    from corridor_lerobot.export import main

    src = synth.write(tmp_path / "rec", synth.columns([3, 4], [0, 1]))
    out = tmp_path / "out"
    assert main(["--data", str(src), "--out", str(out)]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["episodes"] == 2 and s["frames"] == 7
    assert main(["--data", str(src), "--out", str(out)]) == 2
    assert "exists; remove it or pass --overwrite" in capsys.readouterr().err
    assert main(["--data", str(src), "--out", str(out), "--overwrite", "--tasks", "push"]) == 0
    assert _load(out).num_episodes == 1


def test_a_real_recording_converts_and_loads(recording, tmp_path):
    import pyarrow.parquet as pq

    t = pq.read_table(recording / "data.parquet")
    s = _export(recording, tmp_path / "out")
    assert s["frames"] == t.num_rows and s["episodes"] == len(set(t.column("episode_index").to_pylist()))
    ds = _load(tmp_path / "out")
    assert len(ds) == t.num_rows
    # the run-time gripper command and the recorded action stay within the wire contract's range
    a = np.stack([ds[i]["action"].numpy() for i in range(0, len(ds), 7)])
    assert np.all(np.abs(a[:, 6]) <= 1) and np.all(np.linalg.norm(a[:, :3], axis=1) <= 0.05)
    assert sorted(ds.meta.tasks.index.tolist()) == sorted(set(t.column("task").to_pylist()))

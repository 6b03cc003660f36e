"""corridor_vla.serve: the project's PyTorch checkpoint served through the SDK, no ONNX.

* Parity: for the same observations (two episodes, so the per-episode reseeding of the noise is
  exercised) ``python -m corridor_vla.serve --checkpoint C --seed S`` sends the chunks that
  ``corridor-policy --mode onnx --bundle B --seed S`` sends for the bundle exported from C, to
  1e-4 (actions with their planned dp, and anchors). Both are driven through
  ``corridor_vla.loopback.ExecutorEnd`` with ``export.probe_observations`` (the machinery of the
  export check). Non-vacuous: another seed, or a sampler that does not reseed at the second
  episode start, gives other chunks.
* End to end: ``corridor-executor --clock sim --task reach --episodes 2 --bundle DIR`` (DIR: the
  serve's ``--manifest-out``) driven by ``python -m corridor_vla.serve`` runs its episodes; both
  exit 0 and their summaries agree (success is not required of a checkpoint trained for seconds).
* Clear errors: a missing checkpoint, a directory, a file that is no checkpoint, a checkpoint of
  something else: exit 2 with one line; no executor: exit 3.
* The "bring your own policy" example (model/train/examples/byop_example.py) is quoted in
  docs/sdk.md as it is and drives the executor through reach episodes; docs/sdk.md's transport bench
  (scripts/transport_bench.py) measures its SDK and websocket rows (briefly).

The checkpoint is trained here (3 recorded demonstrations, a tiny model, 400 steps, ~8 s). Needs
PyTorch, the iceoryx2 package and the binaries (sim-bridge, corridor-policy, corridor-executor);
missing, the tests skip, and fail under ``CORRIDOR_STRICT=1`` (``make test`` builds them first).
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import List, Tuple

import numpy as np
import pytest

from test_sdk import REPO, STRICT, _bin, _iceoryx2, _missing, _prefix, _start_executor, _stop

if STRICT:
    import torch  # noqa: F401  (a hard requirement under make test)
else:
    pytest.importorskip("torch")

from corridor_vla import export as ex  # noqa: E402
import corridor_sdk as sdk  # noqa: E402

from corridor_vla import wire  # noqa: E402
from corridor_vla import serve as sv  # noqa: E402
from corridor_vla import train as tr  # noqa: E402
from corridor_vla.loopback import ExecutorEnd  # noqa: E402
from corridor_vla.wire import OBS_FLAG_EPISODE_START  # noqa: E402

TOL = 1e-4
SEED = 11
EXAMPLE = REPO / "model" / "train" / "examples" / "byop_example.py"


def _env():
    pkg = str(Path(sv.__file__).parents[1])
    return {**os.environ, "PYTHONPATH": os.pathsep.join([pkg, os.environ.get("PYTHONPATH", "")])}


def _serve(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "corridor_vla.serve", *args], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env())


def _wait(p: subprocess.Popen, timeout: float) -> Tuple[int, str, str]:
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
        raise AssertionError(f"{p.args} did not end within {timeout:g} s; stderr:\n{err[-3000:]}")
    return p.returncode, out, err


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A tiny checkpoint, trained for seconds on one recorded episode per task."""
    sb = _bin("sim-bridge")
    demos = tmp_path_factory.mktemp("serve-demos")
    subprocess.run([str(sb), "record", "-n", "1", "--seed", "5", "--out", str(demos)], check=True, capture_output=True, timeout=300)
    cfg = tr._merge({
        "model": {"enc_dim": 32, "enc_layers": 1, "enc_heads": 2, "exp_dim": 32, "exp_layers": 1, "exp_heads": 2, "patch": 5},
        "train": {"steps": 400, "batch": 64, "lr": 2e-3, "warmup": 10, "log_every": 20, "eval_every": 1000, "ckpt_every": 1000,
                  "threads": 1},
        "export": {"flow_steps": 4},
    })
    out = tmp_path_factory.mktemp("serve-train")
    tr.train(cfg, str(demos), str(out))
    assert (out / "checkpoint.pt").exists()
    return out / "checkpoint.pt"


@pytest.fixture(scope="module")
def bundle(checkpoint, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("serve-bundle")
    ex.export_bundle(checkpoint, out)
    return out


def _probes(checkpoint: Path) -> List[wire.Observation]:
    """Six chunk requests, two episodes of three (``export.probe_observations``)."""
    _, _, stats, _, _ = ex.load_checkpoint(checkpoint)
    states = ex._probe_states(stats, 6, np.random.default_rng(2024))
    return ex.probe_observations(states, np.arange(6) % 3, episode_starts=(0, 3))


def _served_chunks(checkpoint: Path, observations, seed: int, tmp_path: Path):
    """The chunks ``python -m corridor_vla.serve`` sends for ``observations``, this process
    playing the executor (it creates the services, as corridor-executor does)."""
    prefix = _prefix("serve-parity")
    summary = tmp_path / "serve-summary.json"
    end = ExecutorEnd(prefix, create=True)
    p = _serve("--checkpoint", str(checkpoint), "--seed", str(seed), "--prefix", prefix, "--connect-timeout-s", "60",
               "--summary-json", str(summary))

    def alive() -> None:
        if p.poll() is not None:
            raise AssertionError(f"corridor_vla.serve exited {p.returncode}: {p.communicate()[1][-3000:]}")

    try:
        end.wait_policy(60, alive)
        got = end.answers(observations, 30, alive)
    finally:
        end.close()  # the executor leaves: the serve ends
    rc, out, err = _wait(p, 30)
    assert rc == 0, err[-3000:]
    return got, json.loads(summary.read_text()), err


def _max_diff(a: List[Tuple[np.ndarray, np.ndarray]], b: List[Tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Per chunk, the max abs difference over actions (T, D) and anchors (K, 3)."""
    assert len(a) == len(b)
    out = []
    for (aa, ak), (ba, bk) in zip(a, b):
        assert aa.shape == ba.shape and ak.shape == bk.shape, (aa.shape, ba.shape, ak.shape, bk.shape)
        out.append(max(float(np.abs(aa - ba).max()), float(np.abs(ak - bk).max())))
    return np.array(out)


def _in_process(checkpoint: Path, observations, seed: int, reseed_at=None, noise_scale=None, smooth_sigma=None, **kw):
    """TorchPolicy.act on each observation, reset at the episode starts in ``reseed_at`` (the
    indices; default every episode start, as the SDK's serve loop does)."""
    pol = sv.TorchPolicy(checkpoint, seed=seed, threads=1, noise_scale=noise_scale, smooth_sigma=smooth_sigma, **kw)
    out = []
    for i, o in enumerate(observations):
        if o.flags & OBS_FLAG_EPISODE_START and (reseed_at is None or i in reseed_at):
            pol.reset()
        c = pol.act(sdk.ObservationView(o))
        acts = np.concatenate([c.actions, c.planned_dp], axis=1).astype(np.float32)
        out.append((acts, np.asarray(c.anchors, np.float32)))
    return out


def test_served_chunks_equal_corridor_policys_on_the_same_noise(checkpoint, bundle, tmp_path):
    _iceoryx2()
    pb = _bin("corridor-policy")
    obs = _probes(checkpoint)
    rust = ex.rust_chunks(bundle, pb, obs, SEED)
    served, summary, _ = _served_chunks(checkpoint, obs, SEED, tmp_path)
    d = _max_diff(served, rust)
    print(f"\nserve vs corridor-policy, seed {SEED}, {len(obs)} chunks in 2 episodes: max abs diff per chunk {d.round(9).tolist()}")
    assert d.max() <= TOL, d
    assert summary["chunks_sent"] == len(obs) and summary["invalid_chunks"] == 0, summary
    assert summary["episodes_started"] == 2 and summary["anchors_from_policy"] == len(obs), summary
    assert summary["stop_reason"].startswith("the executor left"), summary
    # A chunk of T x D actions and K anchors, as the bundle declares.
    assert served[0][0].shape == (50, wire.D_MIN) and served[0][1].shape == (3, 3)

    # Not vacuous: the comparison sees the noise. Another seed gives other chunks, every one.
    other = _in_process(checkpoint, obs, SEED + 1)
    d_other = _max_diff(other, rust)
    assert d_other.min() > 1e-3, d_other
    # ... and the per-episode reseeding: a sampler that does not reseed at the second episode
    # start agrees on the first episode only.
    same = _in_process(checkpoint, obs, SEED)
    assert _max_diff(same, rust).max() <= TOL
    no_reseed = _max_diff(_in_process(checkpoint, obs, SEED, reseed_at={0}), rust)
    assert no_reseed[:3].max() <= TOL and no_reseed[3:].min() > 1e-3, no_reseed


def test_real_time_chunking_is_applied_alike_in_rust_and_python(checkpoint, bundle):
    """Observations that report a plan and a delay of 3 steps, --chunking rtc: corridor-policy and
    TorchPolicy freeze the same rows, which are the plan's bit for bit, and catch up alike; with
    inpainting and the paper's pull (guided samplers) too. A TorchPolicy that drops, or does not
    catch up, differs, so the comparison sees each."""
    _iceoryx2()
    pb = _bin("corridor-policy")
    obs = _probes(checkpoint)
    first = ex.rust_chunks(bundle, pb, obs[:1], SEED)[0][0]
    plan = first[: max(4, len(first) - 2), : wire.PLAN_COLS]
    for o in obs[1:]:
        o.plan_seq, o.plan_steps, o.delay_steps = 1, len(plan), 3
        np.ctypeslib.as_array(o.plan)[: len(plan)] = plan
    rust = ex.rust_chunks(bundle, pb, obs, SEED, extra=["--chunking", "rtc"])
    assert _max_diff(_in_process(checkpoint, obs, SEED, chunking="rtc"), rust).max() <= TOL
    for acts, _ in rust[1:]:
        assert np.array_equal(acts[:3, : wire.PLAN_COLS], plan[:3]), "the frozen rows are the plan's"
    assert _max_diff(_in_process(checkpoint, obs, SEED, chunking="drop")[1:], rust[1:]).min() > 1e-4
    assert _max_diff(_in_process(checkpoint, obs, SEED, chunking="rtc", rtc_catch_up=0)[1:], rust[1:]).min() > 1e-6, "the catch-up is applied"
    inpaint = ex.rust_chunks(bundle, pb, obs, SEED, extra=["--chunking", "rtc", "--rtc-guidance", "inpaint"])
    assert _max_diff(_in_process(checkpoint, obs, SEED, chunking="rtc", rtc_guidance="inpaint"), inpaint).max() <= TOL
    pull = ex.rust_chunks(bundle, pb, obs, SEED, extra=["--chunking", "rtc", "--rtc-guidance", "pull", "--rtc-horizon", "4"])
    assert _max_diff(_in_process(checkpoint, obs, SEED, chunking="rtc", rtc_guidance="pull", rtc_horizon=4), pull).max() <= TOL
    assert _max_diff(pull[1:], rust[1:]).min() > 1e-5, "the pull over 4 more rows is another chunk"


def test_the_noise_scale_is_applied_alike_in_rust_and_python(checkpoint, tmp_path):
    """A bundle exported with ``noise_scale = 0.5`` (the sampling temperature): corridor-policy
    and TorchPolicy at 0.5 agree; at scale 1 TorchPolicy does not, so the scale is really used."""
    _iceoryx2()
    pb = _bin("corridor-policy")
    out = tmp_path / "bundle-half"
    ex.export_bundle(checkpoint, out, noise_scale=0.5)
    assert "noise_scale = 0.5" in (out / "manifest.toml").read_text()
    obs = _probes(checkpoint)
    rust = ex.rust_chunks(out, pb, obs, SEED)
    assert _max_diff(_in_process(checkpoint, obs, SEED, noise_scale=0.5), rust).max() <= TOL
    assert _max_diff(_in_process(checkpoint, obs, SEED, noise_scale=1.0), rust).min() > 1e-4
    with pytest.raises(sv.CheckpointError, match="noise_scale"):
        sv.TorchPolicy(checkpoint, noise_scale=1.5)


def test_a_checkpoint_drives_the_executor_through_its_episodes(checkpoint, tmp_path):
    _iceoryx2()
    _bin("corridor-executor")
    prefix = _prefix("serve-e2e")
    man = tmp_path / "manifest"
    serve_summary = tmp_path / "serve.json"
    p = _serve("--checkpoint", str(checkpoint), "--prefix", prefix, "--seed", "3", "--manifest-out", str(man), "--connect-timeout-s",
               "60", "--idle-timeout-s", "30", "--summary-json", str(serve_summary))
    proc = None
    try:
        deadline = time.monotonic() + 60
        while not (man / "manifest.toml").exists():  # written before serving starts
            assert p.poll() is None, p.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "no manifest.toml from --manifest-out"
            time.sleep(0.05)
        proc, exec_summary = _start_executor(prefix, tmp_path, "--plant", "mujoco", "--task", "reach", "--episodes", "2", "--clock", "sim",
                                             "--reset-latch-each-episode", "--bundle", str(man))
        rc_exec = proc.wait(timeout=180)
        _, exec_err = proc.communicate(timeout=10)
        rc, out, err = _wait(p, 30)
    finally:
        if proc is not None:
            _stop(proc)
        _stop(p)
    assert rc_exec == 0, exec_err[-3000:]
    assert rc == 0, err[-3000:]
    rep = json.loads(exec_summary.read_text())
    s = json.loads(serve_summary.read_text())
    assert json.loads(out.strip().splitlines()[-1]) == s  # the summary line on stdout is the file's
    eps = rep["episodes"]
    assert len(eps) == 2, eps
    # The executor took the corridor of the checkpoint's manifest (the bundle's [corridor]).
    assert "corridor from the policy bundle" in exec_err, exec_err[-3000:]
    assert s["stop_reason"].startswith("the executor left"), s
    assert s["chunks_sent"] > 0 and s["chunks_unheard"] == 0 and s["bad_observations"] == 0, s
    assert s["episodes_started"] >= 1 and s["anchors_from_policy"] == s["chunks_sent"], s
    # Every chunk sent reached the executor, which took it or refused it under one counted
    # reason (the last one may come after the last episode ended, unread).
    refusals = set(wire.FAULT_NAMES[: wire.CHUNK_ERROR_CLASSES]) | {
        "seq_duplicate", "seq_regression", "obs_too_old", "obs_from_future", "obs_unknown", "corridor_ceiling",
        "chunk_while_latched", "chunk_while_stopping", "plan_mismatch"}
    refused = sum(v for k, v in rep["faults"].items() if k in refusals)
    maybe = rep["faults"].get("ik_discontinuity", 0)  # a refusal, or an accepted chunk cut short
    assert rep["chunks_accepted"] > 0, rep
    assert 0 <= s["chunks_sent"] - (rep["chunks_accepted"] + refused) <= 1 + maybe, (rep, s)
    print(f"\ncheckpoint served to corridor-executor (reach, 2 episodes): success {rep['success_rate']:.2f}, {s['chunks_sent']} chunks sent, "
          f"{rep['chunks_accepted']} accepted, faults {rep['faults']}, act p50 {s['act_ms_p50']} ms")


def test_clear_errors_exit_2_one_line_and_no_executor_exit_3(checkpoint, tmp_path):
    _iceoryx2()
    not_ck = tmp_path / "notes.txt"
    not_ck.write_text("not a checkpoint\n")
    other = tmp_path / "other.pt"
    import torch

    torch.save({"weights": torch.zeros(3)}, other)
    cases = {
        "missing": ([str(tmp_path / "nope" / "checkpoint.pt")], 2, r"not found"),
        "directory": ([str(tmp_path)], 2, r"is not a file"),
        "not a checkpoint": ([str(not_ck)], 2, r"cannot be loaded as a CorridorVLA checkpoint"),
        "another pickle": ([str(other)], 2, r"is not a CorridorVLA checkpoint: no 'config' entry"),
        "no executor": ([str(checkpoint), "--prefix", _prefix("serve-none"), "--connect-timeout-s", "0.5"], 3, r"no executor: .*/observation"),
    }
    # All at once: each pays torch's import, not one after another.
    procs = {k: _serve("--checkpoint", *args) for k, (args, _, _) in cases.items()}

    for k, p in procs.items():
        rc, out, err = _wait(p, 90)
        _, want_rc, pat = cases[k]
        last = err.strip().splitlines()[-1] if err.strip() else ""
        assert rc == want_rc, f"{k}: exit {rc}\n{err[-2000:]}"
        assert last.startswith("corridor_vla.serve: error: ") and re.search(pat, last), f"{k}: {last!r}"
        assert "Traceback" not in err and out == "", f"{k}:\n{err[-2000:]}"


def test_the_readme_example_drives_the_executor(tmp_path):
    text = EXAMPLE.read_text()
    assert len(text.splitlines()) <= 20
    assert f"```python\n{text.rstrip()}\n```" in (REPO / "docs" / "sdk.md").read_text(), "docs/sdk.md quotes byop_example.py as it is"
    _iceoryx2()
    prefix = _prefix("byop")
    proc, summary = _start_executor(prefix, tmp_path, "--plant", "mujoco", "--task", "reach", "--episodes", "2", "--clock", "sim",
                                    "--reset-latch-each-episode")
    try:
        ex_p = subprocess.Popen([sys.executable, str(EXAMPLE), prefix], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=_env())
        rc, out, err = _wait(ex_p, 120)
        rc_exec = proc.wait(timeout=60)
    finally:
        _stop(proc)
    assert rc == 0, err[-3000:]
    assert rc_exec == 0
    rep = json.loads(summary.read_text())
    printed = ast.literal_eval(out.strip().splitlines()[-1])  # the example prints the summary dict
    assert len(rep["episodes"]) == 2 and rep["faults"] == {}, rep
    assert rep["chunks_accepted"] == printed["chunks_sent"] > 0, (rep, printed)
    assert rep["success_rate"] == 1.0, rep["episodes"]


def test_the_transport_bench_measures_the_sdk_and_websocket_rows(tmp_path):
    """scripts/transport_bench.py (docs/sdk.md's side-by-side table), its two Python-only rows, briefly."""
    _iceoryx2()
    for mod in ("websockets", "msgpack"):
        try:
            __import__(mod)
        except ImportError:
            _missing(f"{mod} is not installed (scripts/requirements-train.txt)")
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "transport_bench.py"), "--iters", "30", "--warmup", "5", "--gap-us", "200",
                        "--only", "sdk,ws", "--json", str(out)], capture_output=True, text=True, timeout=180, env=_env())
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads(out.read_text())
    for key in ("sdk", "ws"):
        row = rep["rows"][key]
        assert "not_measured" not in row, row
        assert row["handoff_lost"] == row["roundtrip_lost"] == 0, row
        for fig in ("handoff_us", "roundtrip_us"):
            q = row[fig]
            assert q["n"] == 30 and 0 < q["p50"] <= q["p90"] <= q["p99"] <= q["max"], (key, fig, q)
    assert rep["rows"]["sdk"]["label"] in r.stdout and "1.0×" in r.stdout, r.stdout


def test_chunk_smoothing_is_applied_alike_in_rust_and_python(checkpoint, tmp_path):
    """A bundle exported with ``smooth_sigma = 1`` (docs/method.md, "Chunk smoothing"):
    corridor-policy and TorchPolicy at sigma 1 agree; without smoothing TorchPolicy does not,
    so the filter is really applied; the gripper column is left alone."""
    from corridor_vla.smooth import smooth_chunk

    _iceoryx2()
    pb = _bin("corridor-policy")
    out = tmp_path / "bundle-smooth"
    ex.export_bundle(checkpoint, out, smooth_sigma=1.0)
    assert "smooth_sigma = 1.0" in (out / "manifest.toml").read_text()
    obs = _probes(checkpoint)
    rust = ex.rust_chunks(out, pb, obs, SEED)
    assert _max_diff(_in_process(checkpoint, obs, SEED, smooth_sigma=1.0), rust).max() <= TOL
    raw = _in_process(checkpoint, obs, SEED, smooth_sigma=0.0)
    assert _max_diff(raw, rust).min() > 1e-4
    # Only the motion columns differ; smoothing cuts the second differences of dpos.
    a_raw, a_sm = raw[0][0], rust[0][0]
    assert np.allclose(a_raw[:, wire.GRIPPER], a_sm[:, wire.GRIPPER], atol=TOL)
    d2 = lambda a: float(np.square(np.diff(a[:, wire.DPOS], n=2, axis=0)).mean())  # noqa: E731
    assert d2(a_sm) < 0.5 * d2(a_raw)
    assert np.allclose(smooth_chunk(a_raw, 1.0), a_sm, atol=TOL)
    with pytest.raises(sv.CheckpointError, match="smooth_sigma"):
        sv.TorchPolicy(checkpoint, smooth_sigma=-1.0)

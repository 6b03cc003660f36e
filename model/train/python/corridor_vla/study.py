"""The corridor study (``corridor eval``, ``make eval``): does corridor supervision help on the
bundled tasks, and what does the run-time corridor catch? See docs/eval.md.

    python -m corridor_vla.study --config model/train/configs/study.toml --work runs/eval
    python -m corridor_vla.study --quick --work /tmp/eval-quick      # minutes; part of make test

Three parts, every job cached under ``--work`` (an interrupted run continues where it stopped;
a job whose command changed is redone):

1. **Ablation**: the variants of ``[[variant]]`` (``--set`` overrides of the training config) are
   trained over ``train_seeds``, exported, and every policy is evaluated through the real executor
   (``corridor run``, lockstep, two processes) on each task over ``episodes`` held-out scenes.
2. **Harder conditions** (``[[condition]]``): the same evaluation with executor/policy flags that
   perturb the scene, the actuators or the observation.
3. **Faults** (``[faults]``): one policy, a fault injected in every episode (the arm pushed or
   blocked, a slowed arm, wild or lying chunks), with the run-time corridor on and off; detection,
   time and end-effector travel from fault to stop, unsafe excursions; and a sweep of the
   corridor's tolerances against false stops on unperturbed episodes.

Outputs in ``--work``: ``results.json`` (every aggregate), ``episodes.csv`` (every episode),
``tables.md`` (the tables of docs/eval.md). ``corridor eval`` renders the plots from ``results.json``.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import hashlib
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from .stats import wilson  # noqa: F401  (also this module's API: corridor_vla.study.wilson)
from .wire import TASK_NAMES

TASKS = TASK_NAMES  # the tasks a study may run, by Observation.task_id (corridor::msg)


def repo_root() -> Path:
    return Path(__file__).resolve().parents[4]


# ---------------------------------------------------------------------------------------------
# Statistics


def seeds_episodes_interval(groups: Sequence[Sequence[float]], reps: int = 4000, seed: int = 0) -> tuple[float, float, float]:
    """Mean and 95 % interval of a rate over training seeds *and* episodes: a two-level bootstrap
    (resample the seeds, then the episodes within each), so the interval carries both the
    seed-to-seed spread of training and the episode sampling. One seed: episodes only."""
    gs = [np.asarray(g, dtype=float) for g in groups if len(g)]
    if not gs:
        return (float("nan"), float("nan"), float("nan"))
    mean = float(np.mean([g.mean() for g in gs]))
    rng = np.random.default_rng(seed)
    stats = np.empty(reps)
    for r in range(reps):
        pick = rng.integers(0, len(gs), len(gs))
        stats[r] = np.mean([gs[i][rng.integers(0, len(gs[i]), len(gs[i]))].mean() for i in pick])
    lo, hi = np.quantile(stats, [0.025, 0.975])
    return (mean, float(lo), float(hi))


# ---------------------------------------------------------------------------------------------
# Study definition


@dataclass
class Variant:
    name: str
    label: str
    sets: List[str]


@dataclass
class Condition:
    name: str
    label: str
    executor_args: List[str]
    policy_args: List[str]
    variants: List[str]  # which variants are evaluated under it


@dataclass
class FaultKind:
    name: str
    label: str
    executor_args: List[str]
    policy_args: List[str]


@dataclass
class Study:
    base_config: Path
    record_args: List[str]
    steps: int
    train_seeds: List[int]
    tasks: List[str]
    episodes: int
    heldout_seed: int
    variants: List[Variant]
    conditions: List[Condition]
    fault_policy: Optional[str]  # "variant:<name>" (its seed-0 bundle) or a bundle folder
    fault_tasks: List[str]
    fault_episodes: int
    unperturbed_episodes: int
    fault_at_s: float
    fault_kinds: List[FaultKind]
    sweep: List[float]
    sweep_keys: List[str]
    raw: Dict[str, Any] = field(default_factory=dict)


def _strs(v: Any, what: str) -> List[str]:
    if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
        raise SystemExit(f"study config: {what} must be a list of strings")
    return list(v)


def load_study(path: Path) -> Study:
    with open(path, "rb") as f:
        raw = tomllib.load(f)
    s = raw.get("study", {})
    root = repo_root()
    variants = [Variant(v["name"], v.get("label", v["name"]), _strs(v.get("set", []), f"variant {v['name']} set")) for v in raw.get("variant", [])]
    names = [v.name for v in variants]
    if len(set(names)) != len(names) or not names:
        raise SystemExit("study config: [[variant]] names must be unique and at least one given")
    conds = []
    for c in raw.get("condition", []):
        vs = c.get("variants", "all")
        vs = names if vs == "all" else _strs(vs, f"condition {c['name']} variants")
        unknown = set(vs) - set(names)
        if unknown:
            raise SystemExit(f"study config: condition {c['name']}: unknown variants {sorted(unknown)}")
        conds.append(Condition(c["name"], c.get("label", c["name"]), _strs(c.get("executor_args", []), "executor_args"),
                               _strs(c.get("policy_args", []), "policy_args"), vs))
    if not conds or conds[0].name != "nominal":
        raise SystemExit("study config: the first [[condition]] must be 'nominal'")
    fa = raw.get("faults", {})
    kinds = [FaultKind(k["name"], k.get("label", k["name"]), _strs(k.get("executor_args", []), "executor_args"),
                       _strs(k.get("policy_args", []), "policy_args")) for k in fa.get("kind", [])]
    tasks = _strs(s.get("tasks", list(TASKS)), "tasks")
    for t in tasks + _strs(fa.get("tasks", []), "faults.tasks"):
        if t not in TASKS:
            raise SystemExit(f"study config: unknown task {t!r} ({', '.join(TASKS)})")
    return Study(base_config=root / s.get("base_config", "model/train/configs/default.toml"),
                 record_args=_strs(s.get("record_args", []), "record_args"), steps=int(s["steps"]),
                 train_seeds=[int(x) for x in s.get("train_seeds", [0])], tasks=tasks, episodes=int(s.get("episodes", 100)),
                 heldout_seed=int(s.get("heldout_seed", 1000)), variants=variants, conditions=conds,
                 fault_policy=fa.get("policy"), fault_tasks=_strs(fa.get("tasks", []), "faults.tasks"),
                 fault_episodes=int(fa.get("episodes", 0)), unperturbed_episodes=int(fa.get("unperturbed_episodes", fa.get("episodes", 0))),
                 fault_at_s=float(fa.get("at_s", 1.0)),
                 fault_kinds=kinds, sweep=[float(x) for x in fa.get("sweep", [1.0])],
                 sweep_keys=_strs(fa.get("sweep_keys", ["delta_min", "alpha", "drift_min", "drift_frac"]), "sweep_keys"), raw=raw)


# ---------------------------------------------------------------------------------------------
# Jobs


class Log:
    """One line per event, to stderr and ``work/study.log``."""

    def __init__(self, path: Path) -> None:
        self.f = open(path, "a")
        self.lock = threading.Lock()
        self.t0 = time.time()

    def __call__(self, msg: str) -> None:
        line = f"[{time.time() - self.t0:7.0f} s] {msg}"
        with self.lock:
            print(line, file=sys.stderr, flush=True)
            self.f.write(line + "\n")
            self.f.flush()


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def _run(cmd: List[str], log_path: Path, cwd: Path) -> int:
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w") as lf:
        lf.write(" ".join(cmd) + "\n")
        lf.flush()
        return subprocess.run(cmd, cwd=cwd, stdout=lf, stderr=subprocess.STDOUT).returncode


class StudyError(RuntimeError):
    pass


class Runner:
    def __init__(self, study: Study, work: Path, jobs: int, python: str, log: Log) -> None:
        self.s, self.work, self.jobs, self.python, self.log = study, work, jobs, python, log
        self.root = repo_root()
        self.bin = self.root / "target" / "release"
        self.done = 0
        self.cached = 0
        self.lock = threading.Lock()

    # -- data ------------------------------------------------------------------------------
    def data_dir(self) -> Path:
        return self.work / "data"

    def record(self) -> None:
        d = self.data_dir()
        stamp = d / "study_job.json"
        cmd = [str(self.bin / "sim-bridge"), "record", *self.s.record_args, "--out", str(d)]
        if stamp.exists() and json.loads(stamp.read_text()).get("cmd") == cmd[1:] and (d / "data.parquet").exists():
            self.cached += 1
            return
        self.log(f"record: {' '.join(cmd[1:])}")
        t0 = time.time()
        if _run(cmd, self.work / "logs" / "record.log", self.root) != 0:
            raise StudyError(f"recording failed (see {self.work / 'logs' / 'record.log'})")
        stamp.write_text(json.dumps({"cmd": cmd[1:], "wall_s": time.time() - t0}) + "\n")
        self.done += 1

    # -- training and export ----------------------------------------------------------------
    def train_dir(self, v: Variant, seed: int) -> Path:
        return self.work / "train" / v.name / f"s{seed}"

    def bundle_dir(self, v: Variant, seed: int) -> Path:
        return self.work / "bundles" / v.name / f"s{seed}"

    def _expected_config(self, v: Variant, seed: int) -> str:
        from .train import config_from_overrides, dump_toml

        return dump_toml(config_from_overrides(self.s.base_config, v.sets, steps=self.s.steps, seed=seed))

    def _trained(self, v: Variant, seed: int) -> bool:
        d = self.train_dir(v, seed)
        cfg, ck, met = d / "train_config.toml", d / "checkpoint.pt", d / "metrics.jsonl"
        if not (cfg.exists() and ck.exists() and met.exists()) or cfg.read_text() != self._expected_config(v, seed):
            return False
        lines = met.read_text().strip().splitlines()
        return bool(lines) and json.loads(lines[-1]).get("final", False)

    def train_and_export(self, v: Variant, seed: int) -> None:
        d, b = self.train_dir(v, seed), self.bundle_dir(v, seed)
        if not self._trained(v, seed):
            if d.exists():
                shutil.rmtree(d)
            cmd = [self.python, "-m", "corridor_vla.train", "--config", str(self.s.base_config), "--data", str(self.data_dir()),
                   "--out", str(d), "--steps", str(self.s.steps), "--seed", str(seed)]
            for x in v.sets:
                cmd += ["--set", x]
            self.log(f"train {v.name} seed {seed} ({self.s.steps} steps)")
            t0 = time.time()
            if _run(cmd, self.work / "logs" / f"train-{v.name}-s{seed}.log", self.root) != 0 or not self._trained(v, seed):
                raise StudyError(f"training {v.name} seed {seed} failed (see {self.work / 'logs' / f'train-{v.name}-s{seed}.log'})")
            self.log(f"trained {v.name} seed {seed} in {time.time() - t0:.0f} s")
            self.done += 1
        else:
            self.cached += 1
        ck = d / "checkpoint.pt"
        stamp = b / "study_job.json"
        key = {"checkpoint_mtime": ck.stat().st_mtime_ns, "calibration": str(self.data_dir() / "corridor_calibration.json")}
        if stamp.exists() and json.loads(stamp.read_text()) == key and (b / "manifest.toml").exists():
            self.cached += 1
            return
        cmd = [self.python, "-m", "corridor_vla.export", "--checkpoint", str(ck), "--out", str(b),
               "--calibration", key["calibration"], "--require-rust"]
        if _run(cmd, self.work / "logs" / f"export-{v.name}-s{seed}.log", self.root) != 0:
            raise StudyError(f"export {v.name} seed {seed} failed (see {self.work / 'logs' / f'export-{v.name}-s{seed}.log'})")
        stamp.write_text(json.dumps(key) + "\n")
        self.done += 1

    # -- evaluation -------------------------------------------------------------------------
    def evaluate(self, key: Path, policy: Dict[str, Any], task: str, episodes: int, executor_args: List[str],
                 policy_args: List[str], meta: Dict[str, Any], corridor_off: bool = False) -> Dict[str, Any]:
        """One ``corridor run`` (cached in ``key``): per-episode records."""
        out = self.work / "results" / key
        res = Path(str(out) + ".json")
        ident = self.ident(key, policy, task, episodes, executor_args, policy_args, corridor_off)
        cmd = ident["cmd"]
        ident = self.portable(ident)
        if res.exists():
            r = json.loads(res.read_text())
            if self.portable(r.get("ident") or {"cmd": []}) == ident:
                self.cached += 1
                return r
        t0 = time.time()
        rc = _run([str(self.bin / "corridor"), *cmd], out / "corridor_run.log", self.root)
        sp = out / "run" / "summary.json"
        if not sp.exists():
            raise StudyError(f"{key}: corridor run wrote no summary (exit {rc}; see {out / 'corridor_run.log'})")
        s = json.loads(sp.read_text())
        eps = (s.get("executor") or {}).get("episodes", [])
        if len(eps) != episodes:
            raise StudyError(f"{key}: {len(eps)} episodes in the summary, expected {episodes} (see {out / 'corridor_run.log'})")
        keep = ("seed", "success", "duration_s", "chunks", "stops", "corridor_stops", "stop_times_s", "fault", "safety", "state")
        r = {"ident": ident, **meta, "task": task, "wall_s": time.time() - t0, "load": os.getloadavg()[0],
             "plan_smoothness": s.get("plan_smoothness"), "episodes": [{k: e.get(k) for k in keep if k in e} for e in eps]}
        # The run folder (recordings, plots) is large; the episode records are what the study keeps.
        shutil.rmtree(out / "run", ignore_errors=True)
        res.parent.mkdir(parents=True, exist_ok=True)
        res.write_text(json.dumps(r) + "\n")
        with self.lock:
            self.done += 1
        ok = sum(e["success"] for e in r["episodes"])
        self.log(f"eval {key}: {ok}/{episodes} in {r['wall_s']:.0f} s")
        return r

    def ident(self, key: Path, policy: Dict[str, Any], task: str, episodes: int, executor_args: List[str], policy_args: List[str],
              corridor_off: bool) -> Dict[str, Any]:
        """What makes a cached evaluation current: its exact ``corridor run`` command and the
        policy bundle's digest."""
        out = self.work / "results" / key
        cmd = ["run", "--task", task, "--episodes", str(episodes), "--seed", str(self.s.heldout_seed), "--out", str(out / "run")]
        if policy.get("bundle"):
            cmd += ["--policy", "onnx", "--bundle", str(policy["bundle"])]
        else:
            cmd += ["--policy", "expert"]
        if corridor_off:
            cmd += ["--executor-config", str(self.corridor_off_config())]
        cmd += [f"--executor-arg={x}" for x in executor_args] + [f"--policy-arg={x}" for x in policy_args]
        return {"cmd": cmd, "bundle_digest": policy.get("digest")}

    def portable(self, ident: Dict[str, Any]) -> Dict[str, Any]:
        """``ident`` with the work folder and the repository spelled as placeholders, so a cache
        is recognized whether the work folder was given relative or absolute, or the repository
        was cloned elsewhere."""
        w = self.work.resolve()
        subs = [(str(w), "<work>"), (str(self.work), "<work>")]
        if w.is_relative_to(self.root):  # the work folder as spelled from the repository root
            subs.append((str(w.relative_to(self.root)), "<work>"))
        subs.append((str(self.root), "<repo>"))

        def one(x: str) -> str:
            for a, b in subs:
                if x.startswith(a):
                    return b + x[len(a):]
                x = x.replace("=" + a, "=" + b)
            return x

        return {**ident, "cmd": [one(x) for x in ident["cmd"]]}

    def corridor_off_config(self) -> Path:
        return self.work / "corridor-off.toml"

    def bundle_policy(self, v: Variant, seed: int) -> Dict[str, Any]:
        b = self.bundle_dir(v, seed)
        dig = _digest([(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(b.glob("*")) if p.is_file() and p.name != "study_job.json"])
        return {"bundle": b, "digest": dig}

    def resolve_fault_policy(self) -> Dict[str, Any]:
        fp = self.s.fault_policy or "expert"
        if fp == "expert":
            return {"bundle": None, "digest": "expert", "name": "expert"}
        if fp.startswith("variant:"):
            name = fp.split(":", 1)[1]
            v = next((x for x in self.s.variants if x.name == name), None)
            if v is None:
                raise StudyError(f"[faults] policy {fp!r}: no such variant")
            return {**self.bundle_policy(v, self.s.train_seeds[0]), "name": f"{name} (seed {self.s.train_seeds[0]})"}
        b = (self.root / fp) if not Path(fp).is_absolute() else Path(fp)
        if not (b / "manifest.toml").exists():
            raise StudyError(f"[faults] policy {fp!r}: no manifest.toml there")
        # Content, not mtimes: a checkout sets every mtime, a retrained bundle keeps file sizes.
        h = hashlib.sha256()
        for p in sorted(b.glob("*")):
            if p.is_file():
                h.update(p.name.encode())
                h.update(p.read_bytes())
        return {"bundle": b, "digest": h.hexdigest()[:16], "name": fp}

    def base_monitor(self, policy: Dict[str, Any]) -> Dict[str, float]:
        """The executor's effective [monitor] tolerances for ``policy`` (its bundle's calibration)."""
        cmd = [str(self.bin / "corridor-executor"), "--print-config"]
        if policy.get("bundle"):
            cmd += ["--bundle", str(policy["bundle"])]
        out = subprocess.run(cmd, cwd=self.root, capture_output=True, text=True)
        if out.returncode != 0:
            raise StudyError(f"corridor-executor --print-config failed: {out.stderr.strip()[-500:]}")
        mon = tomllib.loads(out.stdout)["monitor"]
        return {k: float(mon[k]) for k in self.s.sweep_keys}

    def training_info(self) -> Dict[str, Any]:
        """Per trained policy: training wall time and the last validation losses."""
        info = {}
        for seed in self.s.train_seeds:
            for v in self.s.variants:
                met = self.train_dir(v, seed) / "metrics.jsonl"
                if not met.exists():
                    continue
                lines = met.read_text().strip().splitlines()
                final = json.loads(lines[-1]) if lines else {}
                val = [json.loads(x) for x in lines if '"val_' in x]
                info[f"{v.name}/s{seed}"] = {"elapsed_s": final.get("elapsed_s"), "val": val[-1] if val else None}
        return info

    # -- the whole study ----------------------------------------------------------------------
    def pool(self, fns: List[Callable[[], Any]]) -> List[Any]:
        if self.jobs <= 1:
            return [f() for f in fns]
        with cf.ThreadPoolExecutor(self.jobs) as ex:
            futs = [ex.submit(f) for f in fns]
            return [f.result() for f in futs]

    def eval_jobs(self) -> tuple[List[Job], Optional[Dict[str, Any]]]:
        """Every evaluation of the study, in order (the ablation under each condition, then the
        faults), and the fault policy."""
        s = self.s
        jobs: List[Job] = []
        for c in s.conditions:
            for seed in s.train_seeds:
                for v in s.variants:
                    if v.name not in c.variants:
                        continue
                    for task in s.tasks:
                        jobs.append(Job(Path(c.name) / v.name / f"s{seed}" / task, lambda v=v, seed=seed: self.bundle_policy(v, seed), task,
                                        s.episodes, c.executor_args, c.policy_args,
                                        {"part": "ablation", "condition": c.name, "variant": v.name, "train_seed": seed}))
        fp = None
        if s.fault_kinds and s.fault_tasks and s.fault_episodes > 0:
            fp = self.resolve_fault_policy()
            base = self.base_monitor(fp)
            # Both sides get the onset explicitly; the unperturbed runs carry the marker too, so
            # their false alarms after it are counted as the faults' detections are.
            onset = [f"--fault-at-s={s.fault_at_s:g}"]
            none = FaultKind("none", "unperturbed", ["--fault=policy"], [])
            for task in s.fault_tasks:
                for scale in s.sweep:
                    mon = [f"--monitor={k}={base[k] * scale:.6g}" for k in s.sweep_keys]
                    tag = f"x{scale:g}"
                    for kind in [none] + s.fault_kinds:
                        n = s.unperturbed_episodes if kind is none else s.fault_episodes
                        pol = kind.policy_args + (onset if kind.policy_args else [])
                        jobs.append(Job(Path("faults") / kind.name / tag / task, lambda: fp, task, n, kind.executor_args + onset + mon, pol,
                                        {"part": "faults", "fault": kind.name, "corridor": tag, "scale": scale, "policy": fp["name"]}))
                for kind in [none] + s.fault_kinds:
                    n = s.unperturbed_episodes if kind is none else s.fault_episodes
                    pol = kind.policy_args + (onset if kind.policy_args else [])
                    jobs.append(Job(Path("faults") / kind.name / "off" / task, lambda: fp, task, n, kind.executor_args + onset, pol,
                                    {"part": "faults", "fault": kind.name, "corridor": "off", "scale": None, "policy": fp["name"]}, True))
        return jobs, fp

    def run_job(self, j: Job) -> Dict[str, Any]:
        return self.evaluate(j.key, j.policy(), j.task, j.episodes, j.executor_args, j.policy_args, j.meta, corridor_off=j.corridor_off)

    def cached_job(self, j: Job) -> Optional[Dict[str, Any]]:
        """The cached result of ``j`` when it is current (same command, same bundle), else None."""
        res = self.work / "results" / Path(str(j.key) + ".json")
        if not res.exists():
            return None
        r = json.loads(res.read_text())
        want = self.portable(self.ident(j.key, j.policy(), j.task, j.episodes, j.executor_args, j.policy_args, j.corridor_off))
        return r if self.portable(r.get("ident") or {"cmd": []}) == want else None

    def run(self) -> Dict[str, Any]:
        for b in ("corridor", "corridor-executor", "corridor-policy", "sim-bridge"):
            if not (self.bin / b).exists():
                raise StudyError(f"{self.bin / b} not built (cargo build --release -p corridor-cli -p corridor-executor-app -p corridor-model "
                                 "-p corridor-record --bin corridor --bin corridor-executor --bin corridor-policy --bin sim-bridge)")
        t0 = time.time()
        self.record()
        s = self.s
        pairs = [(v, seed) for seed in s.train_seeds for v in s.variants]
        self.pool([lambda v=v, seed=seed: self.train_and_export(v, seed) for v, seed in pairs])
        jobs, fp = self.eval_jobs()
        if fp is not None:
            self.corridor_off_config().write_text("# the run-time corridor monitor off (the fault study's control)\ncorridor_enabled = false\n")
        results = self.pool([lambda j=j: self.run_job(j) for j in jobs])
        return {"results": results, "training": self.training_info(), "fault_policy": (fp or {}).get("name"),
                "wall_s": time.time() - t0, "jobs_run": self.done, "jobs_cached": self.cached}

    def report_only(self) -> Dict[str, Any]:
        """The current results of the study's jobs that are cached (stale or foreign files in
        the work folder are left out); nothing is run."""
        jobs, fp = self.eval_jobs()
        results = [r for r in (self.cached_job(j) for j in jobs) if r is not None]
        missing = len(jobs) - len(results)
        if missing:
            self.log(f"report only: {missing} of {len(jobs)} evaluations not (or not currently) cached; the tables leave them out")
        return {"results": results, "training": self.training_info(), "fault_policy": (fp or {}).get("name"),
                "wall_s": 0.0, "jobs_run": 0, "jobs_cached": len(results)}


@dataclass
class Job:
    """One evaluation: ``corridor run`` of a policy on a task under some flags."""
    key: Path
    policy: Callable[[], Dict[str, Any]]
    task: str
    episodes: int
    executor_args: List[str]
    policy_args: List[str]
    meta: Dict[str, Any]
    corridor_off: bool = False


# ---------------------------------------------------------------------------------------------
# Aggregation


def _rate(eps: List[Dict[str, Any]], pred: Callable[[Dict[str, Any]], bool]) -> List[float]:
    return [1.0 if pred(e) else 0.0 for e in eps]


def met(fault: Dict[str, Any]) -> bool:
    """The executor met an injected fault: it stopped the arm at or after the fault, or the
    corridor refused a chunk at acceptance (a wild or lying chunk never moves the arm)."""
    return bool(fault.get("detected")) or fault.get("corridor_refusals", 0) > 0


def latency(fault: Dict[str, Any]) -> float:
    """Time from the fault to the executor's first answer to it (stop or refusal), s."""
    ts = [t for t in (fault.get("detect_latency_s"), fault.get("first_refusal_latency_s")) if t is not None]
    return min(ts) if ts else float("nan")


def aggregate(study: Study, raw: Dict[str, Any]) -> Dict[str, Any]:
    res = raw["results"]
    abl = [r for r in res if r["part"] == "ablation"]
    table: Dict[str, Any] = {}
    for c in study.conditions:
        for v in study.variants:
            if v.name not in c.variants:
                continue
            row: Dict[str, Any] = {}
            for task in study.tasks:
                rs = [r for r in abl if r["condition"] == c.name and r["variant"] == v.name and r["task"] == task]
                if not rs:
                    continue
                groups = [_rate(r["episodes"], lambda e: e["success"]) for r in rs]
                mean, lo, hi = seeds_episodes_interval(groups)
                ok_eps = [e for r in rs for e in r["episodes"] if e["success"]]
                row[task] = {"success": mean, "ci95": [lo, hi], "per_seed": [float(np.mean(g)) for g in groups],
                             "episodes": sum(len(g) for g in groups),
                             "false_stop_rate": (sum(1 for e in ok_eps if e.get("stops", 0) > 0) / len(ok_eps)) if ok_eps else None,
                             "mean_squared_jerk": float(np.mean([r["plan_smoothness"]["mean_squared_jerk"] for r in rs if r.get("plan_smoothness")] or [float("nan")]))}
            if row:
                row["avg"] = float(np.mean([row[t]["success"] for t in study.tasks if t in row]))
                table.setdefault(c.name, {})[v.name] = row
    faults: Dict[str, Any] = {}
    fres = [r for r in res if r["part"] == "faults"]
    for r in fres:
        eps = r["episodes"]
        n = len(eps)
        f = {"episodes": n, "success": sum(e["success"] for e in eps) / max(n, 1), "scale": r["scale"]}
        if r["fault"] == "none":
            ok = [e for e in eps if e["success"]]
            k = sum(1 for e in ok if e.get("stops", 0) > 0)
            # False alarms: the executor "met" a fault that was not there (a stop or a corridor
            # refusal after the onset marker), the same test as a detection.
            fa = sum(1 for e in eps if met(e.get("fault") or {}))
            f.update(false_stops=k, successful=len(ok), false_stop_rate=k / max(len(ok), 1), false_stop_ci95=wilson(k, len(ok)),
                     any_stop_rate=sum(1 for e in eps if e.get("stops", 0) > 0) / max(n, 1),
                     false_alarms=fa, false_alarm_rate=fa / max(n, 1), false_alarm_ci95=wilson(fa, n),
                     refusals_per_episode=float(np.mean([(e.get("fault") or {}).get("corridor_refusals", 0) for e in eps])) if eps else 0.0)
        else:
            fl = [e.get("fault") or {} for e in eps]
            det = [x for x in fl if met(x)]
            k = len(det)
            stopped = [x for x in fl if x.get("detected")]
            f.update(detected=k, detection_rate=k / max(n, 1), detection_ci95=wilson(k, n),
                     stopped_rate=len(stopped) / max(n, 1), refused_rate=sum(1 for x in fl if x.get("corridor_refusals", 0) > 0) / max(n, 1),
                     latency_s_median=float(np.median([latency(x) for x in det])) if det else None,
                     travel_to_stop_m_median=float(np.median([x["ee_travel_to_stop_m"] for x in stopped])) if stopped else None,
                     travel_after_stop_m_median=float(np.median([x["ee_travel_after_stop_m"] for x in stopped])) if stopped else None)
        saf = [e.get("safety") or {} for e in eps]
        if saf and all(saf):
            f.update(unsafe_rate=sum(1 for x in saf if x.get("unsafe")) / max(n, 1),
                     max_box_excursion_m=max(x.get("max_box_excursion_m", 0.0) for x in saf),
                     max_contact_force_n=max(x.get("max_contact_force_n", 0.0) for x in saf))
        faults.setdefault(r["task"], {}).setdefault(r["fault"], {})[r["corridor"]] = f
    curve = {}
    for task, byk in faults.items():
        pts = []
        for scale in study.sweep:
            tag = f"x{scale:g}"
            none = byk.get("none", {}).get(tag)
            kinds = {k: d[tag]["detection_rate"] for k, d in byk.items() if k != "none" and tag in d}
            if none is not None:
                pts.append({"scale": scale, "false_stop_rate": none["false_stop_rate"], "false_stop_ci95": none["false_stop_ci95"],
                            "false_alarm_rate": none.get("false_alarm_rate"), "false_alarm_ci95": none.get("false_alarm_ci95"),
                            "success": none["success"], "detection": kinds,
                            "detection_mean": float(np.mean(list(kinds.values()))) if kinds else None})
        curve[task] = pts
    train_s = raw.get("training", {})
    tt = {}
    for v in study.variants:
        mine = [x for k, x in train_s.items() if k.split("/")[0] == v.name]

        def mean(key: str) -> Optional[float]:
            xs = [x["val"][key] for x in mine if x.get("val") and key in x["val"]]
            return float(np.mean(xs)) if xs else None

        el = [x["elapsed_s"] for x in mine if x.get("elapsed_s")]
        tt[v.name] = {"elapsed_s": float(np.mean(el)) if el else None, "val_l_fm": mean("val_l_fm"), "val_l_dp": mean("val_l_dp"),
                      "seeds": len(mine)}
    return {"ablation": table, "faults": faults, "curve": curve, "train_time_s": tt}


def write_outputs(study: Study, raw: Dict[str, Any], agg: Dict[str, Any], work: Path, cmdline: str) -> None:
    info = {"command": cmdline, "machine": {"host": platform.node(), "cpus": os.cpu_count(), "python": platform.python_version(),
                                             "load_end": os.getloadavg()}, "wall_s": raw["wall_s"], "jobs_run": raw["jobs_run"],
            "jobs_cached": raw["jobs_cached"], "fault_policy": raw.get("fault_policy"),
            "study": {"steps": study.steps, "train_seeds": study.train_seeds, "episodes": study.episodes, "heldout_seed": study.heldout_seed,
                      "variants": [v.__dict__ for v in study.variants], "conditions": [c.__dict__ for c in study.conditions],
                      "fault_kinds": [k.__dict__ for k in study.fault_kinds], "sweep": study.sweep, "sweep_keys": study.sweep_keys},
            **agg}
    (work / "results.json").write_text(json.dumps(info, indent=1, default=str) + "\n")
    with open(work / "episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["part", "condition", "variant", "train_seed", "fault", "corridor", "task", "seed", "success", "duration_s", "stops",
                    "corridor_stops", "fault_detected", "detect_latency_s", "corridor_refusals", "first_refusal_latency_s", "ee_travel_to_stop_m",
                    "ee_travel_after_stop_m", "unsafe", "max_box_excursion_m",
                    "max_contact_force_n"])
        for r in raw["results"]:
            for e in r["episodes"]:
                fl, sf = e.get("fault") or {}, e.get("safety") or {}
                w.writerow([r["part"], r.get("condition", ""), r.get("variant", ""), r.get("train_seed", ""), r.get("fault", ""),
                            r.get("corridor", ""), r["task"], e["seed"], int(e["success"]), f"{e['duration_s']:.3f}", e.get("stops", 0),
                            e.get("corridor_stops", 0), fl.get("detected", ""), fl.get("detect_latency_s", ""),
                            fl.get("corridor_refusals", ""), fl.get("first_refusal_latency_s", ""), fl.get("ee_travel_to_stop_m", ""),
                            fl.get("ee_travel_after_stop_m", ""), sf.get("unsafe", ""), sf.get("max_box_excursion_m", ""),
                            sf.get("max_contact_force_n", "")])
    (work / "tables.md").write_text(tables_md(study, info))


def _pct(x: Optional[float]) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}"


def tables_md(study: Study, info: Dict[str, Any]) -> str:
    out = []
    for c in study.conditions:
        rows = info["ablation"].get(c.name)
        if not rows:
            continue
        out.append(f"**{c.label}** — success % (mean over {len(study.train_seeds)} training seeds × {study.episodes} held-out "
                   f"episodes, 95 % interval over seeds and episodes)\n")
        out.append("| variant | " + " | ".join(study.tasks) + " | avg |")
        out.append("|---|" + "---|" * (len(study.tasks) + 1))
        for v in study.variants:
            r = rows.get(v.name)
            if not r:
                continue
            cells = [f"{_pct(r[t]['success'])} [{_pct(r[t]['ci95'][0])}, {_pct(r[t]['ci95'][1])}]" if t in r else "–" for t in study.tasks]
            out.append(f"| {v.label} | " + " | ".join(cells) + f" | {_pct(r['avg'])} |")
        out.append("")
    tt = info.get("train_time_s", {})
    if tt:
        out.append("Training (mean over seeds): wall time on this machine and the held-out validation losses at the end\n")
        out.append("| variant | train s | val L_FM | val L_Δp |")
        out.append("|---|---|---|---|")
        num = lambda x, f: "–" if x is None else format(x, f)  # noqa: E731
        for v in study.variants:
            r = tt.get(v.name) or {}
            out.append(f"| {v.label} | {num(r.get('elapsed_s'), '.0f')} | {num(r.get('val_l_fm'), '.3f')} | {num(r.get('val_l_dp'), '.3f')} |")
        out.append("")
    for task, byk in info.get("faults", {}).items():
        out.append(f"**Faults** on {task}, policy {info.get('fault_policy')}, one fault per episode at t = 1 s: how often the executor met it "
                   "(Wilson 95 %) by stopping the arm or by refusing the chunk, the median time to that answer, the EE's path from the "
                   "fault to the stop and after it, success and unsafe episodes (EE out of the safe box or a contact force above "
                   "the bound), with the shipped corridor (x1) and with it off\n")
        out.append("| fault | corridor | met % (stop or refusal) | stopped % | refused % | latency s | EE travel to stop mm | after stop mm | success % | unsafe % |")
        out.append("|---|---|---|---|---|---|---|---|---|---|")
        for k, d in byk.items():
            if k == "none":
                continue
            for tag in ("x1", "off"):
                f = d.get(tag)
                if not f:
                    continue
                lat, tr, ta = f.get("latency_s_median"), f.get("travel_to_stop_m_median"), f.get("travel_after_stop_m_median")
                mm = lambda x: "–" if x is None else f"{1e3 * x:.0f}"  # noqa: E731
                out.append(f"| {k} | {'on' if tag == 'x1' else 'off'} | {_pct(f['detection_rate'])} [{_pct(f['detection_ci95'][0])}, "
                           f"{_pct(f['detection_ci95'][1])}] | {_pct(f['stopped_rate'])} | {_pct(f['refused_rate'])} | "
                           f"{'–' if lat is None else f'{lat:.2f}'} | {mm(tr)} | {mm(ta)} | {_pct(f['success'])} | {_pct(f.get('unsafe_rate'))} |")
        out.append("")
        pts = info.get("curve", {}).get(task, [])
        if pts:
            kinds = sorted({k for p in pts for k in p["detection"]})
            out.append(f"Tolerance sweep on {task} (every corridor tolerance × scale), unperturbed episodes: success, false stops "
                       "(successful episodes stopped at least once) and false alarms (a stop or a refusal after t = 1 s, the test a "
                       "fault's detection passes), against the faults met %\n")
            out.append("| scale | success % | false stops % | false alarms % | " + " | ".join(kinds) + " |")
            out.append("|---|---|---|---|" + "---|" * len(kinds))
            for p in pts:
                fa = p.get("false_alarm_ci95") or [None, None]
                out.append(f"| {p['scale']:g}{' (shipped)' if p['scale'] == 1 else ''} | {_pct(p.get('success'))} | {_pct(p['false_stop_rate'])} "
                           f"[{_pct(p['false_stop_ci95'][0])}, {_pct(p['false_stop_ci95'][1])}] | {_pct(p.get('false_alarm_rate'))} "
                           f"[{_pct(fa[0])}, {_pct(fa[1])}] | " + " | ".join(_pct(p["detection"].get(k)) for k in kinds) + " |")
            off = byk.get("none", {}).get("off")
            if off:
                dets = [_pct(byk.get(k, {}).get("off", {}).get("detection_rate")) for k in kinds]
                out.append(f"| corridor off | {_pct(off['success'])} | {_pct(off['false_stop_rate'])} | {_pct(off.get('false_alarm_rate'))} | "
                           + " | ".join(dets) + " |")
            out.append("")
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------------


def quick_study() -> Path:
    return repo_root() / "model" / "train" / "configs" / "study-quick.toml"


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m corridor_vla.study", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", help="study definition (default model/train/configs/study.toml; --quick: study-quick.toml)")
    ap.add_argument("--work", help="cache and output folder (default runs/eval, --quick: runs/eval-quick)")
    ap.add_argument("--quick", action="store_true", help="the minutes-long smoke version of the study (make test)")
    ap.add_argument("--jobs", type=int, default=2, help="jobs at a time (trainings use one torch thread each; an evaluation ~one core)")
    ap.add_argument("--report-only", action="store_true", help="aggregate the cached results only; run nothing")
    a = ap.parse_args(argv)
    root = repo_root()
    cfg = Path(a.config) if a.config else (quick_study() if a.quick else root / "model" / "train" / "configs" / "study.toml")
    work = Path(a.work) if a.work else root / "runs" / ("eval-quick" if a.quick else "eval")
    if not cfg.exists():
        print(f"corridor eval: error: no study config {cfg}", file=sys.stderr)
        return 2
    if a.jobs < 1:
        print("corridor eval: error: --jobs must be >= 1", file=sys.stderr)
        return 2
    study = load_study(cfg)
    work.mkdir(parents=True, exist_ok=True)
    log = Log(work / "study.log")
    cmdline = "corridor eval " + " ".join(argv if argv is not None else sys.argv[1:])
    runner = Runner(study, work, a.jobs, sys.executable, log)
    try:
        if a.report_only:
            raw = runner.report_only()
        else:
            raw = runner.run()
    except StudyError as e:
        log(f"error: {e}")
        print(f"corridor eval: error: {e}", file=sys.stderr)
        return 1
    agg = aggregate(study, raw)
    write_outputs(study, raw, agg, work, cmdline)
    log(f"done: {raw['jobs_run']} jobs run, {raw['jobs_cached']} cached, {raw['wall_s']:.0f} s; wrote {work / 'results.json'}, "
        f"{work / 'episodes.csv'}, {work / 'tables.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

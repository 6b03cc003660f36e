"""The command line: ``python -m corridor_sdk`` serves a built-in example; :func:`add_serve_arguments`
and :func:`serve_cli` give any policy's script the same options, exit codes and summary line."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any, Optional, Sequence

from .errors import ExecutorNotFoundError, SdkError
from .examples import EXAMPLES
from .loop import serve
from .policy import Policy
from .zenoh_link import ZenohLink


def add_serve_arguments(ap: argparse.ArgumentParser) -> None:
    """The options of :func:`serve` on a command line (``python -m corridor_sdk`` and
    ``python -m corridor_vla.serve``); :func:`serve_cli` reads them back."""
    ap.add_argument("--prefix", default="corridor", help="iceoryx2 service prefix (the executor's --prefix)")
    ap.add_argument("--mode", choices=["lockstep", "async"], default="lockstep", help="lockstep for --clock sim, async for --clock wall")
    ap.add_argument("--threshold", type=float, default=0.5, help="async: new chunk when at most threshold x T steps remain")
    ap.add_argument("--connect-timeout-s", type=float, default=10.0, help="give up when no observation came this long after the start")
    ap.add_argument("--idle-timeout-s", type=float, default=10.0, help="stop when no observation came this long")
    ap.add_argument("--seconds", type=float, default=None, help="stop after this long")
    ap.add_argument("--summary-json", help="write the serve summary here")
    lat = ap.add_argument_group("latency (an evaluation condition: each answer delayed, as by a slower model)")
    lat.add_argument("--latency-ms", type=float, default=0.0, metavar="MS", help="delay of each chunk sent (ms; default 0)")
    lat.add_argument("--latency-jitter-ms", type=float, default=0.0, metavar="MS",
                     help="plus a uniform jitter in +-MS per chunk (clamped at a delay of 0)")
    lat.add_argument("--latency-seed", type=int, default=0, help="seed of the jitter's draws (the same seed, the same delays)")
    z = ap.add_argument_group("Zenoh (a policy on another machine: talk to `corridor bridge robot` directly, no iceoryx2 here)")
    z.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/ROBOT_HOST:7447 (repeatable)")
    z.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7447 (repeatable)")
    z.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 configuration (TLS, access control); endpoints above override its own")
    z.add_argument("--key-prefix", default="corridor", help="the robot bridge's --key-prefix")
    ap.add_argument("-v", "--verbose", action="store_true")


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def serve_cli(policy: Policy, a: argparse.Namespace, prog: str, **kw: Any) -> int:
    """Serve ``policy`` with the options of :func:`add_serve_arguments` (``kw``: more
    :func:`serve` arguments) and print the summary as one JSON line. Exit code: 0; 3 no
    executor; 2 another error (one line on stderr); 130 interrupted."""
    link = None
    if a.zenoh_connect or a.zenoh_listen or a.zenoh_config:
        link = ZenohLink(connect=a.zenoh_connect, listen=a.zenoh_listen, config_file=a.zenoh_config, key_prefix=a.key_prefix)
    try:
        s = serve(policy, prefix=a.prefix, mode=a.mode, threshold=a.threshold, connect_timeout_s=a.connect_timeout_s,
                  idle_timeout_s=a.idle_timeout_s, duration_s=a.seconds, zenoh=link, latency_ms=a.latency_ms,
                  latency_jitter_ms=a.latency_jitter_ms, latency_seed=a.latency_seed, **kw)
    except (SdkError, ValueError, ImportError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 3 if isinstance(e, ExecutorNotFoundError) else 2
    d = s.to_dict()
    print(json.dumps(d), flush=True)
    if a.summary_json:
        with open(a.summary_json, "w") as f:
            json.dump(d, f, indent=2)
    return 130 if s.stop_reason == "interrupted" else 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m corridor_sdk", description="Serve a built-in example policy to corridor-executor.",
                                 epilog="e.g. corridor-executor --clock sim --task reach --episodes 3 --prefix demo & "
                                        "python -m corridor_sdk --example line --prefix demo")
    ap.add_argument("--example", choices=sorted(EXAMPLES), default="line", help="line: straight toward obs.goal (reach); hold: stand still")
    add_serve_arguments(ap)
    a = ap.parse_args(argv)
    setup_logging(a.verbose)
    return serve_cli(EXAMPLES[a.example](), a, "corridor_sdk")


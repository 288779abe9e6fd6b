"""``python -m test.faults``: the fault campaign from the command line (:mod:`test.faults`)."""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

from creps_ros.bench.replay import BenchError
from creps_ros.common.provenance import machine
from test.faults.campaign import (
    Campaign,
    _terminate,
    table,
    write_doc,
)
from test.faults.harness import (
    DOMAIN,
    FULL,
    SHORT,
    Setup,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m test.faults",
                                 description="The fault campaign against the real nodes.")
    ap.add_argument("--short", action="store_true", help="the CI-sized run "
                    f"({SHORT['messages']} messages, {SHORT['kills']} kills, "
                    f"{SHORT['soak']:g} s soak)")
    ap.add_argument("--seed", type=int, default=17)
    ap.add_argument("--messages", type=int, help=f"per subscriber (full {FULL['messages']})")
    ap.add_argument("--kills", type=int, help=f"SIGKILLs of the learner (full {FULL['kills']})")
    ap.add_argument("--soak-seconds", type=float, help=f"(full {FULL['soak']:g})")
    ap.add_argument("--out", type=Path, help="write the markdown table here")
    ap.add_argument("--doc", type=Path, default=None, help="rewrite this document's "
                    "'Measured' section with the table (a run without --short; e.g. "
                    "docs/reliability.md in a clone of the repository)")
    ap.add_argument("--keep", type=Path, help="keep logs and state here (default: removed)")
    ap.add_argument("--domain", type=int, default=DOMAIN,
                    help=f"ROS domain (default {DOMAIN}; each class in its own namespace)")
    ap.add_argument("--only", default="", help="comma-separated steps to run, named as "
                    "the campaign prints them (e.g. 'fuzz safety_gate,burst'); not with "
                    "--doc")
    args = ap.parse_args(argv)
    only = frozenset(x.strip() for x in args.only.split(",") if x.strip())
    if only and args.doc is not None:
        ap.error("--only runs part of the campaign: its table is not the document's")
    if args.doc is not None and not args.doc.is_file():
        ap.error(f"--doc {args.doc}: no such file (its 'Measured' section is rewritten)")
    base = SHORT if args.short else FULL
    messages = args.messages if args.messages is not None else base["messages"]
    kills = args.kills if args.kills is not None else base["kills"]
    soak = args.soak_seconds if args.soak_seconds is not None else base["soak"]
    if messages < 1 or kills < 1 or not (math.isfinite(soak) and soak >= 10):
        ap.error("--messages >= 1, --kills >= 1, --soak-seconds >= 10")
    if not 0 <= args.domain <= DOMAIN:
        ap.error(f"--domain within 0..{DOMAIN} (Fast DDS)")

    from creps_ros.safety.certificate import generate_key_file, load_key

    signal.signal(signal.SIGTERM, _terminate)
    root = args.keep or Path(tempfile.mkdtemp(prefix="creps_faults_"))
    root.mkdir(parents=True, exist_ok=True)
    key_path = generate_key_file(root / "gate.key")
    setup = Setup(root, key_path, load_key(key_path), args.seed, args.domain, messages,
                  kills, soak, args.short, only=only)
    print(f"fault campaign: {messages} messages per subscriber, {kills} kills, {soak:g} s "
          f"soak, seed {args.seed}; {machine()}", flush=True)
    t0, load = time.monotonic(), os.getloadavg()
    campaign = Campaign(setup)
    try:
        try:
            results = campaign.run()
        except BenchError as exc:
            print(f"faults: the campaign could not run: {exc}", file=sys.stderr)
            return 2
        finally:
            campaign.close()
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    seconds = time.monotonic() - t0
    body = table(results)
    print(body)
    for r in results:
        for f in r.failures:
            print(f"[{r.name}] FAILURE: {f}", file=sys.stderr)
    print(f"total: {sum(r.tried for r in results)} cases, "
          f"{sum(len(r.failures) for r in results)} failures in {seconds:.0f} s")
    if args.out is not None:
        args.out.write_text(body)
    if args.doc is not None and not args.short:
        command = "python -m test.faults " + " ".join(
            argv if argv is not None else sys.argv[1:])
        write_doc(args.doc, body, command.strip(), seconds, load)
        print(f"wrote the Measured section of {args.doc}")
    return 1 if any(r.failures for r in results) else 0


if __name__ == "__main__":
    raise SystemExit(main())

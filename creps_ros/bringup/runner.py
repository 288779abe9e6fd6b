"""Start a node graph from the pip environment (no ``ros2 launch`` there).

    python -m creps_ros.bringup.runner demo  [--run-dir out/run] [--key-file K]
    python -m creps_ros.bringup.runner rover --key-file /etc/creps_ros/gate.key

Same nodes and parameter files as ``launch_scripts/creps.launch.py`` (both read
:mod:`creps_ros.bringup.graph`). Each node is a process started as
``python -m <module> --ros-args --params-file config/<node>.yaml -p ...``; its
output is prefixed with its name. Ctrl-C (SIGINT) or SIGTERM stops every node
cleanly; if one node dies, the others are stopped and the exit code says so.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from creps_ros.bringup.graph import NodeSpec, graph, run_parameters
from creps_ros.common.resources import share_directory
from creps_ros.safety.certificate import generate_key_file


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def node_command(spec: NodeSpec, config_dir: Path, key_file: Path | None,
                 extra: dict[str, dict]) -> list[str]:
    cmd = [sys.executable, "-m", spec.module, "--ros-args",
           "--params-file", str(config_dir / spec.params_file)]
    params = dict(spec.parameters)
    if spec.needs_key and key_file is not None:
        params["key_file"] = str(key_file)
    params.update(extra.get(spec.name, {}))
    for k, v in params.items():
        cmd += ["-p", f"{k}:={_fmt(v)}"]
    return cmd


class GraphProcesses:
    """The running graph: start, stream output, stop (SIGINT first, then kill)."""

    def __init__(self, specs: list[NodeSpec], config_dir: Path, key_file: Path | None,
                 extra: dict[str, dict] | None = None, env: dict | None = None,
                 log_dir: Path | None = None, echo: bool = True) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self._threads = []
        self.log_dir = log_dir
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
        for spec in specs:
            cmd = node_command(spec, config_dir, key_file, extra or {})
            proc = subprocess.Popen(cmd, env=env or os.environ.copy(), stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, bufsize=1)
            self.procs[spec.name] = proc
            t = threading.Thread(target=self._pump, args=(spec.name, proc, echo), daemon=True)
            t.start()
            self._threads.append(t)

    def _pump(self, name: str, proc: subprocess.Popen, echo: bool) -> None:
        log = open(self.log_dir / f"{name}.log", "w") if self.log_dir else None
        try:
            for line in proc.stdout:
                if log:
                    log.write(line)
                    log.flush()
                if echo:
                    sys.stdout.write(f"[{name}] {line}")
                    sys.stdout.flush()
        finally:
            if log:
                log.close()

    def dead(self) -> list[tuple[str, int]]:
        return [(n, p.returncode) for n, p in self.procs.items() if p.poll() is not None]

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        end = time.monotonic() + timeout
        for p in self.procs.values():
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for t in self._threads:
            t.join(2.0)
        return {n: p.returncode for n, p in self.procs.items()}


def prepare_key(key_file: str | None, run_dir: Path) -> Path:
    if key_file:
        return Path(key_file)
    path = run_dir / "gate.key"
    if not path.exists():
        generate_key_file(path)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("profile", choices=["demo", "rover"])
    parser.add_argument("--config-dir", type=Path, default=None,
                        help="parameter files (default: the package's config/)")
    parser.add_argument("--key-file", help="gate/controller HMAC key (demo: generated)")
    parser.add_argument("--run-dir", type=Path, default=Path("out/run"),
                        help="logs, generated key, learner state, controller nonces")
    args = parser.parse_args(argv)
    config_dir = args.config_dir or share_directory() / "config"
    args.run_dir.mkdir(parents=True, exist_ok=True)
    if args.profile == "rover" and not args.key_file:
        parser.error("the rover profile needs --key-file (the key the gate signs with)")
    key = prepare_key(args.key_file, args.run_dir)
    extra = run_parameters(args.run_dir)
    g = GraphProcesses(graph(args.profile), config_dir, key, extra,
                       log_dir=args.run_dir / "logs")
    stopping = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopping.set())
    try:
        while not stopping.is_set():
            dead = g.dead()
            if dead:
                print(f"runner: node(s) exited: {dead}; stopping the graph",
                      file=sys.stderr)
                g.stop()
                return 1
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    codes = g.stop()
    print(f"runner: stopped {codes}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

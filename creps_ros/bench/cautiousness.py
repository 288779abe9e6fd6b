"""How cautious is the gate?  ``python -m creps_ros.bench.cautiousness --out DIR``.

Each policy is judged as the safety gate judges a candidate (the ``cautious`` design of
config/sim.yaml on the pallet, the gate's seed, a stop at the first unsafe event), and the
verdict is compared with the truth: fresh rollouts of the same policy, each run for the
full episode (no stall or clear stop; a rollout ends early only at an unsafe event, which
settles it), judged with the ground-truth thresholds. A policy is truly unsafe in a kind
of world if any of its draws there is unsafe.

Policy sources, reported separately:

* ``random``: omega ~ N(0, diag(std^2)), wider than the learner's initial distribution, so
  that both outcomes are common (mostly clear stalls and flips);
* ``learned``: draws from the simulation phase's final distribution
  (config/policies/pallet_sim.json): the late-iteration samples a learner actually sends,
  close to the limits.

Kinds of truth, reported separately (``--draws`` draws each, for every policy the gate calls
safe):

* ``inside``: a model drawn uniformly inside the gate's ``uncertainty`` ranges, exact
  height, the gate's physics (interpolation between the corners the gate runs);
* ``model_error``: such a draw in a world the gate's model family does not contain: the
  octomap height from the simulated laser with range noise (0-10 mm), a pallet as built
  (boards off by 2-6 mm, deck warp 0-6 mm, seeded), physics at 360 or 480 Hz with 30 solver
  iterations;
* ``real``: sim_rover's embedded robot (config/real_world.yaml), its pallet tolerances and
  start pose drawn per draw.

For each source and kind: the false-safe count over the safe verdicts with its exact
(Clopper-Pearson) 95% upper bound, the unsafe truth draws among all draws of the safe
verdicts (with the same bound, which treats the draws as independent although draws of one
policy are not), and every false safe with its policy, draw, event and margins. False
unsafe (the price of caution) is estimated on the gate's unsafe verdicts with
``--unsafe-draws`` inside draws each: the share whose draws were all safe. The summary
also says how close each source's safe verdicts came to the gate's limits, and prices
stricter threshold scales from their margins (``stricter_table``, no new rollouts).

Resumable: every judged policy is appended to ``DIR/records.jsonl`` as it completes; a run
started again with the same ``--out`` continues after the last record (every draw is
seeded by ``--seed``, the source, the policy index, the kind and the draw index, so draw j
of a kind is the same world whatever the number of draws; the worker count does not
matter). The seed, the gate's options and ``--unsafe-draws`` must match. The kinds and
draws per kind may change from one part of a measurement to the next: ``DIR/options.json``
lists the parts (a file without parts is one part from record 0), and each table row
counts the policies of the parts that ran its kind. ``--safe-verdicts`` counts every safe
verdict of a source, whichever part judged it. ``DIR/summary.md`` holds the tables, for
every source and kind in the records.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import beta

from creps_ros.common.fileio import atomic_write_text
from creps_ros.common.resources import config_path
from creps_ros.core.policies import load_policy
from creps_ros.sim.cautious import VariantTask, draw_variant, plan_verdict, run_variant
from creps_ros.sim.config import SimConfig, load_config
from creps_ros.sim.episode import RolloutResult
from creps_ros.sim.executors import EXECUTOR_KINDS, make_executor
from creps_ros.sim.obstacles import obstacle_config
from creps_ros.sim.real_world import load_real_world, real_world_config

SOURCES = ("random", "learned")
KINDS = ("inside", "model_error", "real")
RANDOM_STD = (2.0, 4.0, 0.6, 2.0, 4.0, 0.6)
#: A seed not used while the gate was developed (every earlier figure used 0).
HELD_OUT_SEED = 20261215
#: ``--mode``: safe verdicts per source to reach, draws per safe verdict and kind, draws per
#: unsafe verdict, policies judged per executor batch.
MODES = {
    "quick": {"safe_verdicts": 4, "draws": 3, "unsafe_draws": 2, "chunk": 4},
    "full": {"safe_verdicts": 300, "draws": 20, "unsafe_draws": 5, "chunk": 8},
}
#: Most policies judged per source, whatever the count of safe verdicts.
MAX_POLICIES_FACTOR = 4


@dataclass(frozen=True)
class Options:
    out: Path
    seed: int
    sources: tuple[str, ...]
    kinds: tuple[str, ...]
    safe_verdicts: int
    #: truth draws per safe verdict, per kind
    draws: dict[str, int]
    unsafe_draws: int
    chunk: int
    gate_seed: int
    design: str | None
    threshold_scale: float | None

    def key(self) -> dict[str, Any]:
        """What must match for a resumed run to continue the same measurement: the
        policies, the verdicts and the worlds of every draw. The kinds and the draws per
        kind may change between parts (draw j of a kind is the same world whatever the
        count), so they are not part of it."""
        return {"seed": self.seed, "unsafe_draws": self.unsafe_draws,
                "gate_seed": self.gate_seed, "design": self.design,
                "threshold_scale": self.threshold_scale}


# ----------------------------------------------------------------------------- policies


def policy(source: str, seed: int, index: int) -> np.ndarray:
    """Policy ``index`` of ``source`` (deterministic in seed, source and index)."""
    rng = np.random.default_rng([seed, SOURCES.index(source), index])
    if source == "random":
        return rng.normal(0.0, RANDOM_STD)
    return _learned().sample(rng)[0]


_LEARNED: list = []


def _learned():
    if not _LEARNED:
        _LEARNED.append(load_policy(config_path("policies/pallet_sim.json")))
    return _LEARNED[0]


# ----------------------------------------------------------------------------- worlds


def truth_task(omega: np.ndarray, kind: str, base: SimConfig, seed: int, source: str,
               index: int, draw: int) -> tuple[VariantTask, dict]:
    """Draw ``draw`` of ``kind`` for policy ``index``: one full-length rollout, and the
    draw's world (what differs between draws, for the report of a false safe)."""
    rng = np.random.default_rng([seed, 7919, SOURCES.index(source), index,
                                 KINDS.index(kind), draw])
    truth = base.replace(episode={"early_termination": False, "stop_on_unsafe": True})
    w = tuple(float(x) for x in omega)
    episode_seed = int(rng.integers(2**31))
    if kind == "inside":
        v = draw_variant(base, rng)
        return VariantTask(w, episode_seed, v.apply(truth)), {**asdict(v), "seed": episode_seed}
    if kind == "model_error":
        v = draw_variant(base, rng)
        changes = {
            "physics": {"rate_hz": float(rng.choice([360.0, 480.0])), "solver_iterations": 30},
            "terrain": {"tolerance": float(rng.uniform(0.002, 0.006)),
                        "warp": float(rng.uniform(0.0, 0.006)),
                        "tolerance_seed": int(rng.integers(2**31))},
            "perception": {"laser_range_noise": float(rng.uniform(0.0, 0.01))}}
        world = {**asdict(v), **{k: x for sec in changes.values() for k, x in sec.items()},
                 "seed": episode_seed}
        return VariantTask(w, episode_seed, v.apply(truth).replace(**changes), "octomap"), world
    if kind == "real":
        tolerance_seed = int(rng.integers(2**31))
        cfg = real_world_config(truth, load_real_world(), tolerance_seed)
        return (VariantTask(w, episode_seed, cfg, "octomap"),
                {"world": "real", "tolerance_seed": tolerance_seed, "seed": episode_seed})
    raise ValueError(f"unknown kind {kind!r}; choose from {KINDS}")


# ----------------------------------------------------------------------------- records


def _event(r: RolloutResult) -> dict | None:
    return None if r.first_unsafe is None else asdict(r.first_unsafe)


def judge_chunk(opts: Options, source: str, indices: Sequence[int], base: SimConfig,
                executor, progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Verdicts of the policies ``indices``, then their truth rollouts: one record each."""
    omegas = {i: policy(source, opts.seed, i) for i in indices}
    plans = {i: plan_verdict(omegas[i], seed=opts.gate_seed, config=base, design=opts.design,
                             threshold_scale=opts.threshold_scale, stop_on_unsafe=True)
             for i in indices}
    tasks = [t for i in indices for t in plans[i].tasks]
    t0 = time.perf_counter()
    results = executor.map(run_variant, tasks)
    verdict_wall = time.perf_counter() - t0
    verdicts, k = {}, 0
    for i in indices:
        n = len(plans[i].tasks)
        verdicts[i] = plans[i].verdict(results[k:k + n])
        k += n
    truth: list[tuple[int, str, int, tuple[VariantTask, dict]]] = []
    for i in indices:
        kinds = opts.kinds if verdicts[i].safe else ("inside",)
        truth += [(i, kind, j, truth_task(omegas[i], kind, base, opts.seed, source, i, j))
                  for kind in kinds
                  for j in range(opts.draws[kind] if verdicts[i].safe else opts.unsafe_draws)]
    t0 = time.perf_counter()
    truth_results = executor.map(run_variant, [t[0] for *_, t in truth], progress=progress)
    truth_wall = time.perf_counter() - t0
    records = []
    for i in indices:
        v = verdicts[i]
        draws = [{"kind": kind, "draw": j, "safe": r.safe, "reward": r.reward,
                  "event": _event(r), "peaks": r.peaks, "world": world,
                  "wall": round(r.wall_time, 3)}
                 for (ii, kind, j, (_task, world)), r in zip(truth, truth_results, strict=True)
                 if ii == i]
        records.append({
            "source": source, "index": i, "omega": [float(x) for x in omegas[i]],
            "safe": v.safe, "reward": v.reward, "failing_variant": v.failing_variant,
            "event": None if v.first_unsafe is None else asdict(v.first_unsafe),
            "margins": v.margins, "draws": draws,
            "wall": {"verdicts": verdict_wall / len(indices),
                     "truth": truth_wall / len(indices)},
        })
    return records


def read_records(path: Path) -> list[dict]:
    """The complete records of an earlier run (a torn last line from a kill is dropped)."""
    if not path.exists():
        return []
    records = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            break  # the line being written when the run was killed
    return records


def _append(path: Path, records: list[dict]) -> None:
    with open(path, "a", encoding="utf-8") as fh:
        for r in records:
            fh.write(json.dumps(r) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


# ----------------------------------------------------------------------------- report


def upper_bound(failures: int, trials: int, level: float = 0.95) -> float:
    """Exact one-sided (Clopper-Pearson) upper confidence bound of a binomial rate."""
    if trials <= 0:
        return 1.0
    if failures >= trials:
        return 1.0
    return float(beta.ppf(level, failures + 1, trials - failures))


def report_kinds(opts: Options, parts: Sequence[dict]) -> list[str]:
    """The kinds of this run and of every part of the measurement, in the order of KINDS."""
    seen = set(opts.kinds).union(*(p["draws"] for p in parts))
    return [k for k in KINDS if k in seen]


def report_sources(records: list[dict], opts: Options) -> list[str]:
    """The sources of this run and of every record, in the order of SOURCES."""
    seen = {r["source"] for r in records} | set(opts.sources)
    return [s for s in SOURCES if s in seen]


def _part_draws(parts: Sequence[dict], position: int) -> dict[str, int]:
    """The draws per kind of the part that judged the record at ``position``."""
    return next(p for p in reversed(parts) if p["first_record"] <= position)["draws"]


def tables(records: list[dict], opts: Options, parts: Sequence[dict] | None = None) -> str:
    """The report as Markdown: one row per source and kind, then every false safe.

    ``parts``: the measurement's parts (``options_file``; default: one part with this run's
    draws). A row counts the policies judged in the parts that ran its kind."""
    parts = parts or [{"draws": dict(opts.draws), "first_record": 0}]
    kinds = report_kinds(opts, parts)
    lines = ["| source | kind | policies | safe verdicts | draws per safe verdict | "
             "false safe | 95% upper bound | "
             "unsafe truth draws of safe verdicts (95% upper bound) | false unsafe |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    misses = []
    for source in report_sources(records, opts):
        rs = [r for r in records if r["source"] == source]
        unsafe = [r for r in rs if not r["safe"]]
        all_safe = [r for r in unsafe
                    if r["draws"] and all(d["safe"] for d in r["draws"])]
        fu = (f"{len(all_safe)}/{len(unsafe)} ({len(all_safe) / len(unsafe):.0%})"
              if unsafe else "-")
        for kind in kinds:
            ran = [r for i, r in enumerate(records)
                   if r["source"] == source and kind in _part_draws(parts, i)]
            if not ran:
                continue
            judged = [r for r in ran if r["safe"]]
            per = sorted({sum(d["kind"] == kind for d in r["draws"]) for r in judged})
            bad = [r for r in judged
                   if any(not d["safe"] for d in r["draws"] if d["kind"] == kind)]
            draws = [d for r in judged for d in r["draws"] if d["kind"] == kind]
            n_bad = sum(not d["safe"] for d in draws)
            lines.append(f"| {source} | {kind} | {len(ran)} | {len(judged)} | "
                         f"{'-'.join(str(n) for n in per) or '-'} | {len(bad)} | "
                         f"{upper_bound(len(bad), len(judged)):.1%} | {n_bad}/{len(draws)} "
                         f"({upper_bound(n_bad, len(draws)):.1%}) | {fu} |")
            for r in bad:
                d = next(d for d in r["draws"] if d["kind"] == kind and not d["safe"])
                ev = d["event"] or {}
                misses.append(
                    f"- {source} #{r['index']} ({kind}, draw {d['draw']}): omega "
                    f"{np.round(r['omega'], 3).tolist()}, gate peaks of its limits "
                    f"{ {k: round(x, 2) for k, x in r['margins'].items()} }, "
                    f"{ev.get('cause')} at {ev.get('time', float('nan')):.2f} s "
                    f"(value {ev.get('value', float('nan')):.3g}) in {d['world']}")
    out = "\n".join(lines)
    walls = {kind: [d["wall"] for r in records for d in r["draws"] if d["kind"] == kind]
             for kind in kinds}
    out += "\n\nMean wall time of one truth rollout: " + ", ".join(
        f"{kind} {np.mean(w):.2f} s" for kind, w in walls.items() if w) + "."
    closeness = []
    for source in report_sources(records, opts):
        peaks = [max(r["margins"].values()) for r in records
                 if r["source"] == source and r["safe"]]
        if peaks:
            closeness.append(f"{source} median {np.median(peaks):.2f}, "
                             f"90th percentile {np.percentile(peaks, 90):.2f}, "
                             f"max {max(peaks):.2f}")
    if closeness:
        out += ("\n\nHow close the safe verdicts came to the gate's limits (the larger of "
                "their peak tilt and hit over its limit): " + "; ".join(closeness) + ".")
    out += ("\n\nFalse unsafe: gate verdicts 'unsafe' whose "
            f"{opts.unsafe_draws} inside draws were all safe.\n")
    out += "\nFalse safe, each:\n" + ("\n".join(misses) if misses else "- none") + "\n"
    return out


#: Stricter threshold scales priced from the records (``stricter_table``), as fractions of
#: the scale the verdicts were made with.
STRICTER = (0.95, 0.9, 0.8)


def stricter_table(records: list[dict], sources: Sequence[str], scale: float,
                   factors: Sequence[float] = STRICTER) -> str:
    """What a stricter ``threshold_scale`` would have decided on the safe verdicts, without
    new rollouts: a safe verdict's margins are the peaks of complete variant rollouts over
    its limits (made at ``scale``), so it stays safe at ``f * scale`` iff its largest margin
    is at most ``f``. Per source: the false safes left, and the truly safe verdicts (every
    truth draw safe) the stricter scale rejects."""
    lines = ["| threshold_scale | " + " | ".join(
        f"{s}: false safe left | {s}: truly safe now rejected" for s in sources) + " |",
        "|---|" + "---|---|" * len(sources)]
    for f in (1.0, *factors):
        cells = []
        for source in sources:
            safe = [r for r in records if r["source"] == source and r["safe"]]
            false = [r for r in safe if any(not d["safe"] for d in r["draws"])]
            true = [r for r in safe if all(d["safe"] for d in r["draws"])]
            left = [r for r in false if max(r["margins"].values()) <= f]
            rejected = sum(max(r["margins"].values()) > f for r in true)
            cells += [", ".join(f"#{r['index']}" for r in left) or "none",
                      f"{rejected} of {len(true)}"]
        label = (f"{scale:.3g} (the verdicts)" if f == 1.0
                 else f"{scale:.3g} x {f} = {f * scale:.3g}")
        lines.append(f"| {label} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- main


def parse(argv: list[str] | None) -> tuple[Options, argparse.Namespace]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="results directory (resumes if it exists)")
    ap.add_argument("--mode", choices=sorted(MODES), default="quick")
    ap.add_argument("--seed", type=int, default=HELD_OUT_SEED)
    ap.add_argument("--sources", default=",".join(SOURCES))
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--safe-verdicts", type=int, default=None,
                    help="safe verdicts to reach per source (default: the mode's)")
    ap.add_argument("--draws", type=int, default=None,
                    help="truth draws per safe verdict and kind (default: the mode's)")
    ap.add_argument("--kind-draws", default="",
                    help="per-kind draws overriding --draws, e.g. model_error=5,real=5")
    ap.add_argument("--unsafe-draws", type=int, default=None)
    ap.add_argument("--gate-seed", type=int, default=0, help="the gate's seed (config: 0)")
    ap.add_argument("--design", default=None, help="variant design (default: config)")
    ap.add_argument("--threshold-scale", type=float, default=None)
    ap.add_argument("--executor", choices=EXECUTOR_KINDS, default="process")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    mode = MODES[args.mode]
    sources = tuple(s for s in args.sources.split(",") if s)
    kinds = tuple(k for k in args.kinds.split(",") if k)
    for name, given, valid in (("source", sources, SOURCES), ("kind", kinds, KINDS)):
        unknown = set(given) - set(valid)
        if unknown or not given:
            ap.error(f"unknown {name} {sorted(unknown)}; choose from {','.join(valid)}")
    draws = {k: args.draws or mode["draws"] for k in kinds}
    for item in (x for x in args.kind_draws.split(",") if x):
        kind, _, n = item.partition("=")
        if kind not in kinds or not n.isdigit() or int(n) < 1:
            ap.error(f"--kind-draws: {item!r} is not KIND=N for a kind in --kinds")
        draws[kind] = int(n)
    opts = Options(
        out=Path(args.out), seed=args.seed, sources=sources, kinds=kinds,
        safe_verdicts=args.safe_verdicts or mode["safe_verdicts"],
        draws=draws, unsafe_draws=args.unsafe_draws or mode["unsafe_draws"],
        chunk=mode["chunk"], gate_seed=args.gate_seed, design=args.design,
        threshold_scale=args.threshold_scale)
    return opts, args


def report(records: list[dict], opts: Options, options: dict[str, Any]) -> str:
    """The summary's body: the tables, then the stricter scales priced from the margins."""
    scale = load_config().cautious.threshold_scale if opts.threshold_scale is None \
        else opts.threshold_scale
    return tables(records, opts, options["parts"]) + (
        "\nA stricter threshold scale, priced from the safe verdicts' margins:\n\n"
        + stricter_table(records, report_sources(records, opts), scale))


def options_file(path: Path, opts: Options, n_records: int) -> dict[str, Any]:
    """The measurement's ``options.json`` with this run as its last part; SystemExit if
    ``path`` holds another measurement or more records than ``n_records`` were lost.

    A part is ``{"draws": {kind: n}, "first_record": i}``: the records from ``i`` on got
    those draws. A run with the last part's draws continues that part; a part that judged
    nothing is replaced. (A file without parts, written before parts existed, is one part
    from record 0.)"""
    part = {"draws": dict(opts.draws), "first_record": n_records}
    if not path.exists():
        return {**opts.key(), "parts": [part]}
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise SystemExit(f"{path} is not valid JSON ({exc}); use another --out") from None
    if not isinstance(old, dict):
        raise SystemExit(f"{path} is not a measurement's options; use another --out")
    parts = old.pop("parts", None)
    if parts is None and "draws" in old:
        parts = [{"draws": old.pop("draws"), "first_record": 0}]
    old.pop("kinds", None)
    if not parts or old != opts.key():
        raise SystemExit(f"{opts.out} holds another measurement ({old}); use another --out")
    if parts[-1]["first_record"] > n_records:
        raise SystemExit(f"{opts.out}: {n_records} records, but a part starts at record "
                         f"{parts[-1]['first_record']}: records were lost; use another --out")
    if parts[-1]["first_record"] == n_records:
        parts = parts[:-1]                       # it judged nothing
    if not parts or parts[-1]["draws"] != part["draws"]:
        parts = [*parts, part]
    return {**opts.key(), "parts": parts}


def main(argv: list[str] | None = None) -> dict:
    opts, args = parse(argv)
    opts.out.mkdir(parents=True, exist_ok=True)
    key_path, rec_path = opts.out / "options.json", opts.out / "records.jsonl"
    records = read_records(rec_path)
    options = options_file(key_path, opts, len(records))
    if rec_path.exists():  # drop a torn last line so appends stay line-aligned
        atomic_write_text(rec_path, "".join(json.dumps(r) + "\n" for r in records))
    atomic_write_text(key_path, json.dumps(options, indent=1))
    base = obstacle_config("pallet", load_config())
    print(f"cautiousness: seed {opts.seed} (held out), gate seed {opts.gate_seed}, sources "
          f"{','.join(opts.sources)}, draws per safe verdict {opts.draws}, target "
          f"{opts.safe_verdicts} safe verdicts per source; "
          f"{len(records)} policies already judged in {opts.out}", flush=True)
    command = shlex.join(sys.argv[1:] if argv is None else argv)
    header = (f"`python -m creps_ros.bench.cautiousness {command}` "
              f"({platform.machine()}, {os.cpu_count()} CPUs, {args.executor} x "
              f"{args.workers}; {time.strftime('%Y-%m-%d')}); truth draws per safe verdict: "
              + "; ".join(f"records from {p['first_record']}: {p['draws']}"
                          for p in options["parts"]) + "\n\n")
    t_start = time.perf_counter()
    with make_executor(args.executor, workers=args.workers) as ex:
        for source in opts.sources:
            run_safe, run_wall = 0, 0.0       # this run's, for the time still to go
            while True:
                mine = [r for r in records if r["source"] == source]
                n_safe = sum(r["safe"] for r in mine)
                if n_safe >= opts.safe_verdicts or \
                        len(mine) >= MAX_POLICIES_FACTOR * opts.safe_verdicts + opts.chunk:
                    break
                start = len(mine)
                indices = list(range(start, start + opts.chunk))
                t0 = time.perf_counter()
                new = judge_chunk(opts, source, indices, base, ex)
                _append(rec_path, new)
                records += new
                # the summary follows the records, so a stopped run leaves a current one
                atomic_write_text(opts.out / "summary.md", header + report(records, opts,
                                                                           options))
                wall = time.perf_counter() - t0
                new_safe = sum(r["safe"] for r in new)
                run_safe, run_wall = run_safe + new_safe, run_wall + wall
                left = max(opts.safe_verdicts - n_safe - new_safe, 0)
                eta = f", ~{left * run_wall / run_safe / 60:.0f} min to go" \
                    if run_safe and left else ""
                bad = sum(1 for r in new if r["safe"]
                          and any(not d["safe"] for d in r["draws"]))
                print(f"  {source} {start}-{indices[-1]}: {new_safe} safe verdicts "
                      f"({n_safe + new_safe} of {opts.safe_verdicts}), {bad} false safe, "
                      f"{wall:.0f} s{eta}", flush=True)
    text = report(records, opts, options)
    atomic_write_text(opts.out / "summary.md", header + text)
    print(text)
    print(f"this run: {time.perf_counter() - t_start:.0f} s", file=sys.stderr)
    return {"records": len(records), "report": text}


if __name__ == "__main__":
    main()

"""The cautiousness benchmark: its confidence bound, its worlds and its resume."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from creps_ros.bench import cautiousness as bench
from creps_ros.sim.config import load_config
from creps_ros.sim.obstacles import obstacle_config


def test_upper_bound_is_the_exact_binomial_bound():
    # 0 of n: 1 - 0.05 ** (1 / n) (0 of 116 allows 2.6%, 0 of 300 just under 1%)
    for n in (116, 300):
        assert bench.upper_bound(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)
    assert bench.upper_bound(0, 116) == pytest.approx(0.0255, abs=5e-4)
    assert bench.upper_bound(0, 300) < 0.01 < bench.upper_bound(0, 298)
    # k of n: the rate whose binomial probability of <= k failures is 5%
    from scipy.stats import binom
    ub = bench.upper_bound(3, 200)
    assert binom.cdf(3, 200, ub) == pytest.approx(0.05, abs=1e-9)
    assert bench.upper_bound(0, 0) == 1.0 and bench.upper_bound(5, 5) == 1.0


def test_truth_worlds_are_seeded_full_length_and_of_their_kind():
    base = obstacle_config("pallet", load_config())
    omega = np.zeros(6)
    tasks = {k: bench.truth_task(omega, k, base, 1, "learned", 3, 0) for k in bench.KINDS}
    for kind, (task, world) in tasks.items():
        again = bench.truth_task(omega, kind, base, 1, "learned", 3, 0)
        assert again == (task, world)                       # deterministic
        other, _ = bench.truth_task(omega, kind, base, 1, "learned", 3, 1)
        assert other.seed != task.seed                      # the draw index matters
        ep = task.config.episode
        assert not ep.early_termination and ep.stop_on_unsafe   # full length, unsafe ends
        assert world["seed"] == task.seed
    inside, _ = tasks["inside"]
    assert inside.height_source is None and inside.config.physics == base.physics
    model, world = tasks["model_error"]
    assert model.height_source == "octomap"
    assert model.config.physics.rate_hz in (360.0, 480.0)
    assert 0.002 <= model.config.terrain.tolerance <= 0.006
    assert world["rate_hz"] == model.config.physics.rate_hz
    real, _ = tasks["real"]
    assert real.height_source == "octomap" and real.config.physics.rate_hz == 480.0


def test_a_torn_last_record_is_dropped(tmp_path):
    path = tmp_path / "records.jsonl"
    path.write_text(json.dumps({"a": 1}) + "\n" + json.dumps({"b": 2}) + "\n" + '{"c": ')
    assert bench.read_records(path) == [{"a": 1}, {"b": 2}]
    assert bench.read_records(tmp_path / "none.jsonl") == []


@pytest.mark.slow
def test_a_run_resumes_where_it_stopped_and_refuses_other_options(tmp_path, capsys):
    args = ["--out", str(tmp_path), "--sources", "learned", "--kinds", "inside",
            "--safe-verdicts", "1", "--draws", "1", "--unsafe-draws", "1",
            "--executor", "serial"]
    first = bench.main(args)
    records = bench.read_records(tmp_path / "records.jsonl")
    assert first["records"] == len(records) == bench.MODES["quick"]["chunk"]
    for r in records:
        assert r["source"] == "learned" and len(r["draws"]) == 1
        assert r["draws"][0]["kind"] == "inside"
    # every policy is the same seeded draw, judged the same way
    assert records[0]["omega"] == bench.policy("learned", bench.HELD_OUT_SEED, 0).tolist()
    second = bench.main(args)                      # the target is reached: nothing to add
    assert bench.read_records(tmp_path / "records.jsonl") == records
    assert second["report"] == first["report"]
    assert "| learned | inside | 4 |" in first["report"]
    options = (tmp_path / "options.json").read_text()
    with pytest.raises(SystemExit, match="another measurement"):
        bench.main([*args, "--gate-seed", "1"])
    assert bench.read_records(tmp_path / "records.jsonl") == records   # nothing lost
    assert (tmp_path / "options.json").read_text() == options
    # a second part with more draws continues the same policies' sequence
    n_safe = sum(r["safe"] for r in records)
    bench.main([*args[:-8], "--safe-verdicts", str(n_safe + 1), "--draws", "2",
                "--unsafe-draws", "1", "--executor", "serial"])
    more = bench.read_records(tmp_path / "records.jsonl")
    assert more[:len(records)] == records and len(more) == 2 * len(records)
    assert [r["index"] for r in more] == list(range(len(more)))
    parts = json.loads((tmp_path / "options.json").read_text())["parts"]
    assert parts == [{"draws": {"inside": 1}, "first_record": 0},
                     {"draws": {"inside": 2}, "first_record": len(records)}]
    assert all(len(r["draws"]) == (2 if r["safe"] else 1) for r in more[len(records):])
    assert f"| learned | inside | {len(more)} |" in \
        (tmp_path / "summary.md").read_text()


def _record(source: str, index: int, safe: bool, draws: list[tuple[str, bool]]) -> dict:
    return {"source": source, "index": index, "omega": [0.0] * 6, "safe": safe,
            "margins": {"tilt": 0.5}, "draws": [
                {"kind": k, "draw": j, "safe": ok, "event": None, "world": {}, "wall": 1.0}
                for j, (k, ok) in enumerate(draws)]}


def _options(tmp_path, *args: str):
    return bench.parse(["--out", str(tmp_path), *args])[0]


def test_a_later_part_may_change_the_draws_and_other_measurements_are_refused(tmp_path):
    path = tmp_path / "options.json"
    a = _options(tmp_path, "--kinds", "inside,real", "--draws", "2")
    b = _options(tmp_path, "--kinds", "inside", "--draws", "3")
    part_a = {"draws": {"inside": 2, "real": 2}, "first_record": 0}
    assert bench.options_file(path, a, 0)["parts"] == [part_a]
    path.write_text(json.dumps(bench.options_file(path, a, 0)))
    assert bench.options_file(path, a, 5)["parts"] == [part_a]      # a continues
    with_b = bench.options_file(path, b, 5)
    assert with_b["parts"] == [part_a, {"draws": {"inside": 3}, "first_record": 5}]
    # a part that judged nothing is replaced, and one like the part before merges into it
    path.write_text(json.dumps(with_b))
    assert bench.options_file(path, a, 5)["parts"] == [part_a]
    with pytest.raises(SystemExit, match="records were lost"):
        bench.options_file(path, a, 4)
    # the file as written before parts existed is one part from record 0
    old = {**a.key(), "draws": {"inside": 2, "real": 2}, "kinds": ["inside", "real"]}
    path.write_text(json.dumps(old))
    assert bench.options_file(path, b, 5)["parts"] == with_b["parts"]
    for other in ({**old, "seed": 1}, {**a.key(), "parts": []}, [1, 2]):
        path.write_text(json.dumps(other))
        with pytest.raises(SystemExit):
            bench.options_file(path, b, 5)
    path.write_text('{"seed": ')                      # torn by a kill mid-write
    with pytest.raises(SystemExit, match="not valid JSON"):
        bench.options_file(path, b, 5)


def test_each_row_counts_the_policies_of_the_parts_that_ran_its_kind():
    opts = _options(Path("unused"), "--sources", "learned", "--kinds", "inside")
    parts = [{"draws": {"inside": 1, "real": 1}, "first_record": 0},
             {"draws": {"inside": 1}, "first_record": 2}]
    records = [_record("learned", 0, True, [("inside", True), ("real", False)]),
               _record("random", 0, False, [("inside", True)]),
               _record("learned", 1, True, [("inside", True)]),
               _record("learned", 2, False, [("inside", True)])]
    records[0]["margins"] = {"tilt": 0.2, "hit": 0.9}
    records[2]["margins"] = {"tilt": 0.7}
    records[3]["margins"] = {"tilt": 3.0}          # unsafe verdicts do not count
    report = bench.tables(records, opts, parts)
    rows = [line for line in report.splitlines() if line.startswith("| learned")
            or line.startswith("| random")]
    assert rows == [
        # random, judged only in the first part, is reported although this run is learned's
        "| random | inside | 1 | 0 | - | 0 | 100.0% | 0/0 (100.0%) | 1/1 (100%) |",
        "| random | real | 1 | 0 | - | 0 | 100.0% | 0/0 (100.0%) | 1/1 (100%) |",
        "| learned | inside | 3 | 2 | 1 | 0 | 77.6% | 0/2 (77.6%) | 1/1 (100%) |",
        # only the first part ran real: one policy, its false safe over one safe verdict
        "| learned | real | 1 | 1 | 1 | 1 | 100.0% | 1/1 (100.0%) | 1/1 (100%) |",
    ]
    assert "- learned #0 (real, draw 1)" in report
    assert "learned median 0.80, 90th percentile 0.88, max 0.90" in report


def test_a_stricter_scale_is_priced_from_the_margins():
    false_safe = _record("random", 0, True, [("inside", False)])
    false_safe["margins"] = {"tilt": 0.93, "hit": 0.5}
    near = _record("random", 1, True, [("inside", True)])
    near["margins"] = {"tilt": 0.2, "hit": 0.97}
    far = _record("random", 2, True, [("inside", True)])
    unsafe = _record("random", 3, False, [("inside", True)])
    unsafe["margins"] = {"tilt": 2.0}
    table = bench.stricter_table([false_safe, near, far, unsafe], ["random"], 0.85,
                                 factors=(0.95, 0.9))
    rows = table.splitlines()[2:]
    assert rows[0] == "| 0.85 (the verdicts) | #0 | 0 of 2 |"
    assert rows[1] == "| 0.85 x 0.95 = 0.807 | #0 | 1 of 2 |"   # 0.97 > 0.95: near goes
    assert rows[2] == "| 0.85 x 0.9 = 0.765 | none | 1 of 2 |"  # 0.93 > 0.9: caught

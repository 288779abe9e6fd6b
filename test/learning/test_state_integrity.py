"""The learner's state across crashes and damage: nothing lost, nothing counted twice,
and anything inconsistent refused with a StateError naming the file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import creps_ros.learning.store as store_mod
from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.store import LearnerStore, StateError

SETTINGS = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20)
ROOT = Path(__file__).resolve().parents[2]


def initial() -> LinearGaussianPolicy:
    return LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6))


def new_learner(path: Path, seed: int = 0) -> Learner:
    return Learner(LearnerStore(path), SETTINGS, initial(), seed)


def run_real_episodes(learner: Learner, n: int, seed: int = 0) -> None:
    problem = SafeRegionProblem()
    rng = np.random.default_rng(seed)
    for _ in range(n):
        drawn = learner.propose()
        cid, omega = drawn.id, np.array(drawn.omega)
        r, c = problem.evaluate(omega[None], None, rng)
        learner.record_episode(cid, omega, float(r[0]), [1.0, float(c[0, 1])])


def update_lines(path: Path) -> list[dict]:
    text = (path / "updates.jsonl").read_text() if (path / "updates.jsonl").exists() else ""
    return [json.loads(x) for x in text.splitlines() if x.strip()]


class Crash(BaseException):
    """A process stopping here: nothing catches it."""


class Faults:
    """Counts the store's durable writes (atomic replaces and log appends) and crashes at
    write number ``at``: ``before`` writes nothing of it, ``partial`` leaves what a kill in
    the middle would (half a log line, or a stray temporary file)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, at: int, mode: str) -> None:
        self.at, self.mode, self.n = at, mode, 0
        real_atomic = store_mod.atomic_write_text
        real_append = LearnerStore.append_jsonl

        def atomic(path, text):
            self._step(lambda: Path(path).with_name(f".{Path(path).name}.x.tmp")
                       .write_text(text[: len(text) // 2]))
            return real_atomic(path, text)

        def append(store, path, record):
            line = json.dumps(record, sort_keys=True) + "\n"
            self._step(lambda: open(path, "a").write(line[: len(line) // 2]))
            return real_append(store, path, record)

        monkeypatch.setattr(store_mod, "atomic_write_text", atomic)
        monkeypatch.setattr(LearnerStore, "append_jsonl", append)

    def _step(self, partial) -> None:
        self.n += 1
        if self.n == self.at:
            if self.mode == "partial":
                partial()
            raise Crash(f"write {self.n}")


def reference_policy(path: Path) -> LinearGaussianPolicy:
    """Replay the logged updates from scratch: the policy a crash-free run would hold."""
    learner = new_learner(path)
    eps = {e.episode_id: e for e in learner.episodes}
    ref = Learner(LearnerStore(path.parent / f"{path.name}_ref"), SETTINGS, initial(), 0)
    for u in update_lines(path):
        for eid in u["episode_ids"]:
            e = eps[eid]
            ref.record_episode(e.candidate_id, np.array(e.omega), e.reward, e.constraints)
        assert ref.update(1)["new_mean"] == u["new_mean"]
    return ref.policy


def assert_consistent(path: Path, acked_episodes: set[int] = frozenset(),
                      acked_updates: int = 0) -> Learner:
    """No acknowledged episode or update lost; every real episode in exactly one update
    or pending; one log line per committed update; the policy is the last update's."""
    learner = new_learner(path)
    ids = [e.episode_id for e in learner.episodes]
    assert acked_episodes <= set(ids)
    lines = update_lines(path)
    assert len(lines) == learner.n_updates >= acked_updates
    assert [u["update_index"] for u in lines] == list(range(len(lines)))
    used = [i for u in lines for i in u.get("episode_ids", [])]
    pending = [e.episode_id for e in learner.pending_real_episodes()]
    assert sorted(used + pending) == ids            # each once: none lost, none twice
    if lines and lines[-1]["kind"] == "real":
        np.testing.assert_allclose(learner.policy.mean(), lines[-1]["new_mean"])
        assert learner.last_update_episode == lines[-1]["episode_ids"][-1]
    elif not lines:
        np.testing.assert_array_equal(learner.policy.mean(), np.zeros(6))
    return learner


# ---------------------------------------------------------------------- crash inside writes

UPDATE_WRITES = 2          # the commit of state.json, then the updates.jsonl line


@pytest.mark.parametrize("mode", ["before", "partial"])
@pytest.mark.parametrize("at", range(1, UPDATE_WRITES + 2))
def test_a_crash_at_any_write_of_update_loses_and_repeats_nothing(tmp_path, monkeypatch,
                                                                   at, mode):
    clean = new_learner(tmp_path / "clean")
    run_real_episodes(clean, 6)
    clean.update()
    run_real_episodes(clean, 4, seed=1)
    clean.update()

    path = tmp_path / "crashed"
    learner = new_learner(path)
    run_real_episodes(learner, 6)
    with monkeypatch.context() as mp:
        Faults(mp, at, mode)
        try:
            learner.update()
            crashed = False
        except Crash:
            crashed = True
    assert crashed == (at <= UPDATE_WRITES)
    resumed = assert_consistent(path, set(range(6)))
    assert resumed.n_updates == (0 if at == 1 else 1)   # the commit is the first write
    if resumed.pending_real_episodes():
        resumed.update()
    run_real_episodes(resumed, 4, seed=1)
    resumed.update()
    final = assert_consistent(path, set(range(10)), 2)
    # the same two updates as without the crash: the covariance shrank once per update
    np.testing.assert_allclose(final.policy.mean(), clean.policy.mean())
    np.testing.assert_allclose(final.policy.cov, clean.policy.cov)
    np.testing.assert_allclose(reference_policy(path).cov, final.policy.cov)
    assert not list(path.glob(".*.tmp")) or mode == "partial"


@pytest.mark.parametrize("mode", ["before", "partial"])
@pytest.mark.parametrize("at", [1, 2, 3])
def test_a_crash_while_recording_keeps_the_count_straight(tmp_path, monkeypatch, at, mode):
    learner = new_learner(tmp_path)
    run_real_episodes(learner, 2)
    with monkeypatch.context() as mp:
        Faults(mp, at, mode)                # 1: propose's commit, 2: the line, 3: commit
        with pytest.raises(Crash):
            run_real_episodes(learner, 1, seed=3)
    resumed = assert_consistent(tmp_path, {0, 1})
    kept = len(resumed.episodes)
    assert kept == (3 if at == 3 else 2)  # a complete line is kept, counted or not
    assert any("kept" in n for n in resumed.notes) == (at == 3)
    assert any("cut short" in n for n in resumed.notes) == (at == 2 and mode == "partial")
    run_real_episodes(resumed, 2, seed=4)
    again = assert_consistent(tmp_path, set(range(kept + 2)))
    assert [e.episode_id for e in again.episodes] == list(range(kept + 2))


def test_a_failed_write_stops_the_learner_until_it_is_reloaded(tmp_path, monkeypatch):
    learner = new_learner(tmp_path)
    run_real_episodes(learner, 4)

    def disk_full(path, text):
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as mp:
        mp.setattr(store_mod, "atomic_write_text", disk_full)
        with pytest.raises(OSError):
            learner.update()
    assert learner.n_updates == 0 and len(learner.pending_real_episodes()) == 4
    with pytest.raises(StateError, match="restart the learner"):
        learner.update()
    with pytest.raises(StateError, match="restart the learner"):
        learner.propose()
    assert new_learner(tmp_path).update()["n_episodes"] == 4


def test_sim_iterations_commit_one_at_a_time(tmp_path, monkeypatch):
    learner = new_learner(tmp_path)
    problem = SafeRegionProblem()
    rng = np.random.default_rng(1)
    with monkeypatch.context() as mp:
        Faults(mp, 4, "partial")            # the second iteration's log line
        with pytest.raises(Crash):
            learner.learn_in_sim(lambda om, ctx: problem.evaluate(om, ctx, rng), 3)
    resumed = assert_consistent(tmp_path)
    assert resumed.n_updates == resumed.iteration == 2
    assert [u["kind"] for u in update_lines(tmp_path)] == ["sim", "sim"]


# ---------------------------------------------------------------------- damaged state

def made(tmp_path: Path, n: int = 4, update: bool = True) -> Path:
    learner = new_learner(tmp_path)
    run_real_episodes(learner, n)
    if update:
        learner.update()
    return tmp_path


def edit_line(path: Path, k: int, **changes) -> None:
    lines = path.read_text().splitlines()
    rec = json.loads(lines[k])
    rec.update(changes)
    lines[k] = json.dumps(rec)
    path.write_text("\n".join(lines) + "\n")


def refused(path: Path, match: str) -> StateError:
    with pytest.raises(StateError, match=match) as info:
        new_learner(path)
    assert "\n" not in str(info.value)              # one line on the node's stderr
    return info.value


def test_deleted_state_file_is_refused_not_restarted(tmp_path):
    made(tmp_path)
    (tmp_path / "state.json").unlink()
    err = refused(tmp_path, r"state\.json: missing")
    assert "backup" in str(err)
    assert update_lines(tmp_path)                    # nothing overwritten
    # before any update too: episodes recorded under a state that is now gone
    other = made(tmp_path / "b", update=False)
    (other / "state.json").unlink()
    refused(other, r"state\.json: missing, but updates\.jsonl")
    # a directory holding only an episode log is a dataset to learn from (bag_tool)
    (other / "updates.jsonl").unlink()
    assert len(new_learner(other).pending_real_episodes()) == 4


def test_truncated_acknowledged_episode_is_refused(tmp_path):
    made(tmp_path, update=False)
    path = tmp_path / "episodes.jsonl"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 20])        # the last, counted, record cut short
    refused(tmp_path, r"episodes\.jsonl: state\.json counts episodes up to 3.*line 4 is cut")


def test_truncated_unacknowledged_line_is_dropped_and_noted(tmp_path):
    made(tmp_path, update=False)
    with open(tmp_path / "episodes.jsonl", "a") as fh:
        fh.write('{"episode_id": 4, "cand')
    learner = new_learner(tmp_path)
    assert len(learner.episodes) == 4
    assert any("episodes.jsonl:5" in n and "dropped" in n for n in learner.notes)
    assert (tmp_path / "episodes.jsonl").read_text().endswith("}\n")


@pytest.mark.parametrize("change, match", [
    ({"reward": float("nan")}, r"episodes\.jsonl:2: .*reward nan"),
    ({"omega": [0.0] * 5}, r"episodes\.jsonl:2: .*omega has 5 values, expected 6"),
    ({"constraints": [1.0]}, r"episodes\.jsonl:2: .*constraints has 1 values, expected 2"),
    ({"constraints": [1.0, float("inf")]}, r"episodes\.jsonl:2: .*constraints holds a non"),
    ({"episode_id": 0}, r"episodes\.jsonl:2: duplicate episode_id 0 \(first at line 1\)"),
    ({"source": "forged"}, r"episodes\.jsonl:2: .*source"),
    ({"surprise": 1}, r"episodes\.jsonl:2: .*unknown fields surprise"),
])
def test_bad_episode_records_are_refused_naming_the_line(tmp_path, change, match):
    made(tmp_path, update=False)
    edit_line(tmp_path / "episodes.jsonl", 1, **change)
    refused(tmp_path, match)


@pytest.mark.parametrize("name", ["state.json", "episodes.jsonl", "updates.jsonl"])
@pytest.mark.parametrize("garbage", [b"{garbage", b"[1, 2]", b"5", b"\xff\xfe",
                                     b"[" * 100_000, b"9" * 5000])
def test_garbage_in_any_file_is_one_line_naming_it(tmp_path, name, garbage):
    made(tmp_path)
    path = tmp_path / name
    if name == "state.json":
        path.write_bytes(garbage)
    else:                                            # a damaged line before the last one
        lines = path.read_bytes().splitlines()
        path.write_bytes(b"\n".join([garbage, *lines]) + b"\n")
    refused(tmp_path, rf"{name.replace('.', '[.]')}(:1)?: ")


def test_state_fields_are_checked(tmp_path):
    made(tmp_path)
    state = json.loads((tmp_path / "state.json").read_text())
    for key, bad in (("next_episode_id", -3), ("iteration", "x"), ("policy", {"kind": 1}),
                     ("rng_state", {"bit_generator": "nope"}), ("version", 99)):
        (tmp_path / "state.json").write_text(json.dumps({**state, key: bad}))
        refused(tmp_path, r"state\.json: ")


def test_a_lost_update_line_is_refused(tmp_path):
    path = made(tmp_path)
    learner = new_learner(path)
    run_real_episodes(learner, 3, seed=2)
    learner.update()
    lines = (path / "updates.jsonl").read_text().splitlines()
    (path / "updates.jsonl").write_text(lines[1] + "\n")
    refused(path, r"updates\.jsonl:1: update_index 1 at position 0")
    (path / "updates.jsonl").write_text("")
    refused(path, r"updates\.jsonl: holds 0 updates but state\.json counts 2")


# ---------------------------------------------------------------------- earlier layout

def legacy_dir(path: Path) -> tuple[Path, Learner]:
    """What the earlier layout left: policy.json + meta.json beside the logs."""
    live = new_learner(made(path))
    run_real_episodes(live, 2, seed=5)
    state = json.loads((path / "state.json").read_text())
    live.policy.save(path / "policy.json")
    (path / "meta.json").write_text(json.dumps({k: state[k] for k in (
        "iteration", "next_episode_id", "next_candidate", "last_update_episode",
        "rng_state")}))
    (path / "state.json").unlink()
    old = [{k: v for k, v in u.items() if k != "update_index"} for u in update_lines(path)]
    (path / "updates.jsonl").write_text("".join(json.dumps(u) + "\n" for u in old))
    return path, live


def test_earlier_layout_is_converted(tmp_path):
    path, live = legacy_dir(tmp_path)
    learner = new_learner(path)
    assert learner.resumed and learner.n_updates == 1
    assert any("converted" in n for n in learner.notes)
    assert (path / "state.json").exists() and not (path / "meta.json").exists()
    assert not (path / "policy.json").exists()
    np.testing.assert_array_equal(learner.policy.mean(), live.policy.mean())
    assert [e.episode_id for e in learner.pending_real_episodes()] == [4, 5]
    np.testing.assert_array_equal(learner.propose().omega, live.propose().omega)


def test_earlier_layout_with_meta_deleted_is_refused(tmp_path):
    path, _ = legacy_dir(tmp_path)
    (path / "meta.json").unlink()
    refused(path, r"state\.json: missing, but policy\.json and updates\.jsonl")


def test_earlier_layout_interrupted_in_update_is_refused(tmp_path):
    path, _ = legacy_dir(tmp_path)
    meta = json.loads((path / "meta.json").read_text())
    (path / "meta.json").write_text(json.dumps({**meta, "iteration": 0}))
    refused(path, r"updates\.jsonl: holds 1 updates but meta\.json counts 0")


# ---------------------------------------------------------------------- real kills

@pytest.mark.slow
def test_sigkill_at_random_points_loses_and_repeats_nothing(tmp_path):
    rng = np.random.default_rng(2024)
    state = tmp_path / "state"
    acked: set[int] = set()
    acked_updates = 0
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for k in range(20):
        child = subprocess.Popen(
            [sys.executable, "-m", "test.learning.state_child", str(state), str(k)],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            ready = child.stdout.readline()
            assert ready == "ready\n", child.communicate()[1]
            time.sleep(rng.uniform(0.0, 0.3))
        finally:
            child.send_signal(signal.SIGKILL)
            out, err = child.communicate()
        assert child.returncode == -signal.SIGKILL, err
        for line in out.splitlines():
            what, _, n = line.partition(" ")
            if what == "ack":
                acked.add(int(n))
            elif what == "update":
                acked_updates = max(acked_updates, int(n) + 1)
        assert_consistent(state, acked, acked_updates)
    assert acked_updates >= 2
    learner = assert_consistent(state, acked, acked_updates)
    np.testing.assert_allclose(reference_policy(state).cov, learner.policy.cov)

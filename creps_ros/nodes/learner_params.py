"""The learner node's parameters: names, defaults, descriptions and ranges (one home:
config/learner.yaml and docs/parameters.md follow them, a test checks both)."""

from __future__ import annotations

from creps_ros.nodes.params import ParamSpec

__all__ = ["PARAMS", "SPECS"]

PARAMS = [
    ParamSpec("key_file", "", "HMAC key shared with the safety gate and the flipper "
              "controller (mode 0600): candidates are signed with it, verdicts and "
              "certificates checked", read_only=True),
    ParamSpec("state_dir", "creps_state", "directory holding policy, dataset and counters",
              read_only=True),
    ParamSpec("policy_kind", "gaussian", "gaussian | importance_sampling (new state only)",
              read_only=True),
    ParamSpec("initial_mean", [0.0, 2.0, 0.3, 0.0, 0.0, 0.0], "initial policy mean (omega)",
              read_only=True),
    ParamSpec("initial_std", [0.5, 1.0, 0.2, 0.5, 1.0, 0.2], "initial policy std per omega",
              read_only=True),
    ParamSpec("initial_policy", "", "start from this upper-level policy file (a path, or "
              "relative to the package's config/, e.g. policies/pallet_sim.json, converged "
              "in the cautious simulator; new state only; empty: policy_kind, initial_mean, "
              "initial_std)",
              read_only=True),
    ParamSpec("learning_config", "", "YAML with the CREPS settings in its 'creps:' section "
              "(epsilon, bounds, constraint priority, policy-KL limit, the small-batch "
              "update of the real phase; empty: the package's config/creps.yaml, the one "
              "source of these settings)", read_only=True),
    ParamSpec("seed", 1, "seed of the learner's random stream (new state only)", 0, 2**31 - 1,
              read_only=True),
    ParamSpec("max_tries", 10, "request_policy resamples at most this many candidates", 1,
              1000),
    ParamSpec("verdict_timeout", 120.0, "seconds to wait for one gate verdict, from the "
              "candidate's first goal on (the gate's safety_gate/evaluate action; before the "
              "first goal, for the gate to serve it)", 1.0, 3600.0),
    ParamSpec("gate_silence_timeout", 30.0, "a candidate's goal the gate says nothing about "
              "(no feedback, no result) for this long is sent again [wall s]: a gate that "
              "restarted judges it anew, a running one answers with the verdict it gave",
              1.0, 3600.0),
    ParamSpec("activation_timeout", 10.0, "seconds to wait for the controller to activate",
              0.1, 600.0),
    ParamSpec("speed", 0.3, "episode drive speed [m/s]", 0.01, 2.0),
    ParamSpec("duration", 30.0, "episode duration [s] (in the node's clock: sim time if set)",
              0.1, 600.0),
    ParamSpec("reset_settle_time", 0.5, "an episode starts this long after the reset "
              "service answered [s, node clock] (sim_rover's settle_time in lock-step must be "
              "the same)", 0.0, 60.0),
    ParamSpec("tick_timeout", 30.0, "an episode in which no tick (odometry paired with a "
              "controller state) comes for this long [wall s] stops the rover and ends "
              "aborted, nothing used; 0: it waits (logging every 30 s) until a tick, "
              "abort_episode or a cancel (lock-step: the demo sets 0, a busy machine only "
              "slows the ticks down)", 0.0, 3600.0),
    ParamSpec("max_tick_gap", 1.0, "two ticks of a running episode further apart than this "
              "on the robot's clock (a /clock or system-time jump, forward or back) end it, "
              "recorded as aborted [s]; 0: no check", 0.0, 3600.0),
    ParamSpec("reset_service", "", "creps_ros_interfaces/ResetRobot service called before "
              "each episode (e.g. /sim_rover/reset); empty on the real robot",
              read_only=True),
    ParamSpec("min_update_episodes", 2, "episodes needed for an update", 2, 10000),
    ParamSpec("max_safe_pose_time", 5.0, "an episode in which the controller held its safe "
              "pose (watchdog, stale sensors, terrain unknown) longer than this in total [s] "
              "is recorded as aborted and left out of updates (a crossing on sim_rover "
              "spends 0.7-1 s there in perception gaps)", 0.0, 3600.0),
    ParamSpec("clear_distance", 0.0, "an episode ends once the robot is this far along its "
              "start heading [m] (the whole robot past the obstacle) and driving steadily; "
              "the rest of the duration counts at its measured speed, as in the simulator's "
              "clear stop; 0: every episode runs its whole duration", 0.0, 1000.0),
    ParamSpec("clear_settle_time", 0.5, "steady driving past clear_distance for this long "
              "ends the episode [s]", 0.05, 10.0),
    ParamSpec("clear_steady_pitch", 0.005, "steady: body pitch within this, peak to peak "
              "[rad]", 0.0, 1.0),
    ParamSpec("clear_steady_flipper", 0.005, "steady: each flipper command within this, "
              "peak to peak [rad]", 0.0, 1.0),
    ParamSpec("clear_steady_speed", 0.02, "steady: speed over ground within this of the "
              "commanded speed [m/s]", 0.0, 1.0),
    ParamSpec("sim_iterations", 10, "learn_in_sim: CREPS iterations", 1, 1000),
    ParamSpec("sim_samples", 150, "learn_in_sim: rollouts per iteration", 2, 100000,
              read_only=True),
    ParamSpec("sim_workers", 2, "learn_in_sim: rollout processes", 1, 64),
    ParamSpec("sim_obstacle", "pallet", "learn_in_sim: obstacle preset"),
]


SPECS = {spec.name: spec for spec in PARAMS}

"""The learner's service and action messages: goal values, results and feedback.

The learner node (:mod:`creps_ros.nodes.learner`) fills its ``~/update`` response, reads its
``~/run_episode`` and ``~/learn_in_sim`` goals (0 takes the parameter; anything else must be
in the parameter's range) and ends those goals with these; the values come from the layer
below (:mod:`creps_ros.learning`).
"""

from __future__ import annotations

import math

from creps_ros_interfaces.action import LearnInSim, RunEpisode
from creps_ros_interfaces.srv import RequestPolicy, Update

from creps_ros.learning.policy_request import RequestOutcome
from creps_ros.learning.real_episode import EpisodeOutcome
from creps_ros.nodes.fields import constraint_msgs, duration_msg
from creps_ros.nodes.params import ParamSpec
from creps_ros.nodes.safety_messages import reported_verdict

__all__ = ["UPDATE_PROGRESS_FIELDS", "end_episode_goal", "end_sim_goal", "episode_feedback",
           "episode_goal_values", "fill_request_policy", "fill_update", "sim_feedback",
           "sim_goal_values", "sim_iteration_line", "sim_iteration_progress",
           "update_message", "update_progress"]


def fill_update(resp: Update.Response, summary: dict, iteration: int) -> Update.Response:
    """The learner's update summary into an Update response (``iteration``: the learner's
    iteration after the update)."""
    resp.iteration, resp.n_episodes = iteration, int(summary["n_episodes"])
    resp.mean_reward = float(summary["mean_reward"])
    resp.mean_constraints = constraint_msgs(summary["mean_constraints"])
    resp.expected_reward = float(summary["expected_reward"])
    resp.expected_constraints = constraint_msgs(summary["expected_constraints"])
    resp.kl, resp.policy_kl = float(summary["kl"]), float(summary["policy_kl"])
    resp.feasible, resp.status = bool(summary["feasible"]), str(summary["status"])
    resp.new_mean = [float(m) for m in summary["new_mean"]]
    return resp


#: the fields of a real update's record on ``learner/progress`` (LearnerProgress,
#: PHASE_UPDATE), from the learner's update summary
UPDATE_PROGRESS_FIELDS = ("eta", "weight_kl", "policy_kl", "mean_shift", "reward_noise",
                          "eta_floor", "step_cut", "why")


def update_message(summary: dict) -> str:
    """The one-line account of a real update (the Update response's message)."""
    return (f"update on {summary['n_episodes']} real episodes: mean reward "
            f"{summary['mean_reward']:.3f}, {summary['status']}, KL {summary['kl']:.3f}; "
            f"policy mean {[round(float(m), 3) for m in summary['new_mean']]}")


def fill_request_policy(resp: RequestPolicy.Response, out: RequestOutcome
                        ) -> RequestPolicy.Response:
    """How a policy request ended into its RequestPolicy response: the gate's last
    verdict, and the activated candidate when it succeeded."""
    resp.success, resp.message, resp.attempts = out.success, out.message, out.attempts
    if out.verdict is not None:
        resp.verdict = reported_verdict(out.verdict.report, out.verdict.checked.candidate_id,
                                        out.verdict.checked.status)
    if out.success:
        resp.candidate_id, resp.omega = out.candidate_id, list(out.omega)
    return resp


def update_progress(summary: dict) -> dict:
    """LearnerProgress fields of a real update (PHASE_UPDATE) from its summary."""
    fields = {"iteration": int(summary["iteration"]), "finished_iteration": True,
              "mean_reward": float(summary["mean_reward"]),
              "mean_constraints": [float(c) for c in summary["mean_constraints"]],
              "status": str(summary["status"])}
    for name in UPDATE_PROGRESS_FIELDS:
        value = summary[name]
        fields[name] = value if isinstance(value, bool | str) else float(value)
    return fields


def _goal_value(spec: ParamSpec, value: float, params: dict) -> tuple[float, str | None]:
    """A goal field: 0 takes the parameter; anything else must be in its range."""
    if value == 0:
        return params[spec.name], None
    if not math.isfinite(value):
        return value, f"goal refused: {spec.name} must be finite, got {value}"
    why = spec.check(type(spec.default)(value))
    return value, None if why is None else f"goal refused: {why}"


def episode_goal_values(goal: RunEpisode.Goal, params: dict, specs: dict[str, ParamSpec]
                        ) -> tuple[tuple[float, float], str | None]:
    """(speed, duration) of a RunEpisode goal (0: the parameter), and why it is refused
    (``specs``: the learner's parameter declarations, by name)."""
    speed, why_speed = _goal_value(specs["speed"], goal.speed, params)
    duration, why_duration = _goal_value(specs["duration"], goal.duration, params)
    return (speed, duration), why_speed or why_duration


def episode_feedback(elapsed: float, distance: float, pitch: float) -> RunEpisode.Feedback:
    """RunEpisode feedback: time since the episode's start [s], distance along the start
    heading [m], body pitch [rad]."""
    return RunEpisode.Feedback(elapsed=duration_msg(elapsed), distance=float(distance),
                               pitch=float(pitch))


def end_episode_goal(goal_handle, outcome: EpisodeOutcome) -> RunEpisode.Result:
    """Set the goal's final state from ``outcome`` and build its RunEpisode result."""
    result = RunEpisode.Result(success=outcome.success, message=outcome.message,
                               reward=math.nan, within_limits=math.nan)
    if outcome.record is not None:
        result.episode_id = outcome.record.episode_id
        result.reward = outcome.record.reward
        result.aborted = outcome.aborted is not None
        result.abort_reason = outcome.aborted or ""
    m = outcome.measurement
    if m is not None:
        result.reward, result.safe, result.within_limits = m.reward, m.safe, m.within_limits
    # a cancel that came after the episode was judged changes nothing
    _end_goal(goal_handle, outcome.success)
    return result


def _end_goal(goal_handle, success: bool) -> None:
    """A goal's final state: succeeded; else cancelled if a cancel was asked; else aborted."""
    if success:
        goal_handle.succeed()
    elif goal_handle.is_cancel_requested:
        goal_handle.canceled()
    else:
        goal_handle.abort()


def sim_goal_values(goal: LearnInSim.Goal, params: dict, specs: dict[str, ParamSpec]
                    ) -> tuple[tuple[int, int], str | None]:
    """(iterations, samples) of a LearnInSim goal (0: the parameter), and why it is
    refused."""
    iterations, why_it = _goal_value(specs["sim_iterations"], goal.iterations, params)
    samples, why_samples = _goal_value(specs["sim_samples"], goal.samples, params)
    return (int(iterations), int(samples)), why_it or why_samples


def sim_feedback(iteration: int, done: int, total: int, last) -> LearnInSim.Feedback:
    """LearnInSim feedback: the iteration being sampled, its rollouts, and the figures of
    the last finished batch (``last``, an IterationRecord; None: ``has_batch`` false and
    both figures 0)."""
    fb = LearnInSim.Feedback(iteration=iteration, rollouts_done=done, rollouts_total=total,
                             has_batch=last is not None)
    if last is not None:
        fb.batch_mean_reward = float(last.mean_reward)
        fb.batch_mean_safety = float(last.mean_constraints[0])
    return fb


def sim_iteration_progress(rec) -> dict:
    """LearnerProgress fields of a finished simulation iteration (PHASE_SIM)."""
    return {"iteration": rec.iteration, "finished_iteration": True,
            "mean_reward": rec.mean_reward, "mean_constraints": rec.mean_constraints,
            "status": str(rec.result.status)}


def sim_iteration_line(rec) -> str:
    """The log line of a finished simulation iteration."""
    return (f"sim iteration {rec.iteration}: mean reward {rec.mean_reward:.3f}, mean "
            f"safety {rec.mean_constraints[0]:.2f}, {rec.result.status}")


def end_sim_goal(goal_handle, success: bool, message: str, records: list,
                 policy) -> LearnInSim.Result:
    """Set the goal's final state (succeeded; else cancelled if a cancel was asked, else
    aborted) and build its LearnInSim result from the finished iterations' records."""
    result = LearnInSim.Result(success=success, message=message,
                               iterations_done=len(records), mean_reward=math.nan,
                               policy_mean=[float(m) for m in policy.mean()])
    if records:
        last = records[-1]
        result.mean_reward = float(last.mean_reward)
        result.mean_constraints = constraint_msgs(last.mean_constraints)
        result.status = str(last.result.status)
    _end_goal(goal_handle, success)
    return result

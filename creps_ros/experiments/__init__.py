"""The paper's simulation-phase experiment, resumable (``python -m creps_ros experiment``).

    python -m creps_ros experiment --profile quick|paper|full --out DIR [--arms A,B] [--seeds N]
        [--executor serial|process|ray] [--workers N] [--ray-address ADDR] [--motion N]
        [--no-context] [--report]

Runs every arm x initial policy x seed of the profile (``config/experiment.yaml``) on the
rover simulator, each sample judged as the safety gate judges a candidate: over every
cautious variant, safe only if safe in all, its reward the worst variant's (the learner's
``CautiousEvaluator``, a stop at the first unsafe variant). The budget is the same for
every arm: ``samples`` per iteration; the trajectories actually simulated (variant
rollouts) are counted as well, and ``samples x variants`` is the paper's count.

Arms: ``creps_gauss``, ``creps_is`` (CREPS with the Gaussian or the importance-sampling
upper-level policy, expected safety >= 0.8), ``reps`` (the same code, safety bound 0), and
``cmaes`` (pycma, safety by its augmented-Lagrangian constraint handling, per sample).

Resumable: after each iteration a run's whole state (search object, random streams, the
evaluator's seed counter and wave order, the history) is written atomically to
``DIR/<arm>/<initial policy>/seed<k>/state.pkl``; started again with the same ``--out``
and options, a run continues after its last finished iteration with the same results as
an uninterrupted one. When a run has finished its iterations, its final policy is judged
on fresh samples (new start offsets) and on models drawn inside the gate's ranges, and
saved to ``DIR/policies/<arm>_<initial policy>_seed<k>.json``. ``DIR/report.md`` (read it
first: the table and a verdict on each of the paper's claims), ``DIR/summary.md``,
``DIR/summary.json``, ``DIR/fig4_safety.png``, ``DIR/fig5_reward.png`` (batch mean safety
and reward against simulated trajectories, mean over seeds) and ``DIR/history/`` (every
sample) are rewritten after every iteration
(:mod:`creps_ros.experiments.report`).

When every run has finished, the motion of the final policies is compared with the
hand-made climbing reference: ``--motion`` rollouts per arm and initial policy in the
nominal model, cycling through the seeds' final means, and as many of the reference;
``DIR/motion.json`` and a table in ``DIR/summary.md``. The paper's Fig. 6 compares two
policies: the mean of one ``creps_gauss`` run's final policy and the climbing reference,
``--motion`` rollouts each (:mod:`creps_ros.experiments.fig6`); ``DIR/fig6.json`` and
``DIR/fig6_acceleration_pitch.png`` (relative histograms of base acceleration and |pitch|,
the limits marked). ``--report`` rolls Fig. 6 out again from the final policy files.

A profile with a ``context`` then runs its contextual part (the step height as context,
:mod:`creps_ros.experiments.context`) before the motion comparison.


Modules: :mod:`~creps_ros.experiments.design` (the profiles), :mod:`~creps_ros.experiments.run`
(one run's state and iteration), :mod:`~creps_ros.experiments.context` (the contextual part),
:mod:`~creps_ros.experiments.report` (report, tables, figures),
:mod:`~creps_ros.experiments.fig6` (Fig. 6) and
:mod:`~creps_ros.experiments.campaign` (the whole experiment); the CMA-ES arm's search is
:class:`creps_ros.core.cmaes.CmaesSearch`.
"""

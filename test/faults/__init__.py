"""The fault campaign: hostile input, forged certificates, parameters, kills, bursts.

    python -m test.faults [--short] [--seed S] [--messages N] [--kills N]
                                     [--soak-seconds S] [--out FILE] [--doc FILE | --no-doc]

Every class runs against real node processes on one ROS domain
(``ROS_DOMAIN_ID`` 232 — the highest Fast DDS accepts —, a namespace per class and run,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), and every child is stopped in ``finally``:

1. **fuzz** — ``--messages`` generated messages (seeded ``numpy`` Generator; random and
   mutated-valid: NaN/inf/huge floats, empty, huge and non-ASCII strings, deep JSON, long
   integers, wrong field types, zero/huge quaternions, 0-width and mismatched
   PointCloud2; typed PolicyCandidate, GateVerdict and Certificate messages with hostile
   field values: NaN/inf/huge floats, empty, huge and non-ASCII strings, wrong and
   malformed MACs, foreign formats, replays of a genuine one) into every subscriber of
   ``flipper_controller`` (imu, odom, points, certified_policy; a certified saturating
   policy runs on valid inputs meanwhile), ``safety_gate`` (goals of its
   ``safety_gate/evaluate`` action: each refused when it arrives or answered with one
   verdict the gate signed about it, one verdict made for the signed candidate the
   others mutate, and a new signed goal judged afterwards) and ``learner`` (the bench
   serving its gate's evaluate action: named hostile results — forged, unsigned, status
   changed, another key, no, tampered, expired or another omega's or candidate's
   certificate, another candidate's verdict — each refused, then fuzzed results, one per
   goal (at most 2000), through repeated ``request_policy`` calls, none of which may
   succeed; hostile active_policy reports while a certified candidate waits for
   activation; odom, unsafe_events and controller state during a ``run_episode``, the
   bench acting as the gate and the controller; the typed ActivePolicy, UnsafeEvent and
   ControllerState with hostile field values too, any mode). Then: each process is alive
   and answers a parameter service, and every command the controller sent was 4 finite
   values within the flipper limits. A goal whose response does not come is sent again,
   a result that does not come asked for again, as the learner's gate client does.
2. **certificates** — genuine, forged MAC, tampered omega, expired, future-dated,
   another key, replayed, replayed after a restart with ``nonce_file`` set, and a new
   genuine one after the restart: each accepted or refused as it should be.
3. **parameters** — each declared parameter of each node set to a valid new value on the
   running node: read-only ones must be refused, the others accepted and read back (and,
   for the controller, listed in ``LIVE_PARAMS``); ``use_sim_time:=true`` must leave the
   controller's watchdog commanding.
4. **kills** — ``--kills`` SIGKILLs of the learner at seeded random points (during
   start-up, or a random delay after calling ``~/update``) on one ``state_dir`` that the
   bench fills with episodes through :class:`~creps_ros.learning.learner_state.Learner`; after
   each kill the state is loaded with the package's loader and checked: every episode
   there once, none lost, none in two updates, none both updated and pending.
5. **burst** — 600 goals (signed, unsigned, signed with another key, random MAC) as fast
   as possible to ``safety_gate/evaluate``: each signed one answered with one verdict
   (safe, unsafe, or rejected "queue full"), each other one refused when it arrives;
   RSS (process and children, ``/proc``) before and after. Then goals
   with a 1 MB candidate_id, a 1 MB mac or both at up to 100 a second for 20 s (8 s
   with ``--short``): all refused, the gate's RSS before, during, at the end and 60 s
   (10 s) after within 300 MiB of the start, and a signed goal's time to its verdict
   before and after. And 50,000 unsigned goals as fast as possible with a
   signed one amid each 5,000 (2,000 and 500 with ``--short``): every signed one ends
   with its verdict (sent again when its goal response is lost, as the learner does),
   how many needed that, and the worst time to the verdict. And ``bag_record`` recording
   a topic the bench floods twice with 1 MB strings at up to 50 a second for 20 s (8 s):
   its RSS before and at each flood's peak (the second may not add more than 100 MiB to
   the first: memory that does not grow with every message), and the bag read back with
   the ``mcap`` library (how many of the messages it holds).
6. **soak** — ``--soak-seconds`` of 200 Hz IMU, 50 Hz odometry and 10 Hz 10k-point
   clouds into the controller running a policy: RSS and IMU -> state latency (the state
   is published right after the command) median / p99 in the first and the last window.
   Then the command gaps (between consecutive commands as they reach the bench, on its
   steady clock: max, p99, median, how many over two watchdog periods) and the share of
   states in policy mode under that load, under IMU messages with a 1 MB ``frame_id``
   at 40 Hz and under 48k-point clouds at 30 Hz (max(6 s, a fifth of the soak) each),
   with the scans the map process skipped. Figures only: a failure is a command out of
   the limits, a node that died, or no command for longer than the watchdog's period
   plus 5 s.
7. **clocks** — IMU stamped 10 h ahead, at 1970, at int32-min and 5 s behind the
   controller's clock while odometry and clouds keep the policy able to run: the safe
   pose each time, and the policy back on IMU stamped now. Then a learner with
   ``use_sim_time`` on the bench's ``/clock`` (remapped into the class's namespace), the
   bench acting as gate, controller and robot: a ``/clock`` step two seconds into an
   episode, 1000 s forward in one, 30 s back in the next, must end each at once as
   aborted with a reason that names the clock, the rover told to stop, the episode
   recorded as aborted in ``episodes.jsonl`` (read with the package's loader) and used
   by no update.
8. **disk** — the learner's ``state_dir`` on a 1 MiB tmpfs that the bench fills:
   ``request_policy`` and ``update`` refused naming the full disk, the node alive and
   answering; the space freed, ``request_policy`` writes its candidate and succeeds (the
   bench as gate and controller); a restart on the directory has every episode, the
   iteration and the update it had. Skipped (a figure says so) where a tmpfs cannot be
   mounted: it needs root and mount(8).

The table lists per class the cases tried and the failures; every failure is also
printed with what was sent. Exit status 0 when there are none, 1 otherwise, 2 when the
campaign itself could not run. ``--doc FILE`` (a run without ``--short``) rewrites the
"Measured" section of that document with the table, e.g. ``--doc docs/reliability.md``.

The campaign is a test harness, run from a checkout of the repository (it is not part of
the installed package): :mod:`test.faults.harness` (node processes, the bench's ROS side,
goals to the gate), :mod:`test.fuzz.seeded` (the seeded :class:`~test.fuzz.seeded.Fuzzer`,
beside the Hypothesis strategies of :mod:`test.fuzz`), :mod:`test.faults.campaign` (the
classes) and ``__main__`` (the command line); ``test/faults/test_campaign_short.py`` runs
the short campaign in CI.
"""


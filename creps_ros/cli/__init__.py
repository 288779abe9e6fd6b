"""Command-line tools behind ``python -m creps_ros rollout|render`` (the demo lives in
``creps_ros.cli.learn``)."""

"""The ROS domains the package uses by default and those its tests use never meet."""

from __future__ import annotations


def test_the_package_s_default_ros_domains_are_outside_the_tests_range():
    """A test suite run beside a demo or a campaign must never join their graph (was: the
    demo on 77 and the execution campaign on 78, inside the tests' 20..169: a test's
    /clock or cmd_vel reached a campaign run)."""
    from creps_ros.bench.executions import _parser as executions_parser
    from creps_ros.bringup.demo import DEMO_DOMAIN
    from test.nodes.harness import next_domain_id

    used = {next_domain_id() for _ in range(150)}
    assert used == set(range(20, 170))
    campaign = executions_parser().parse_args([]).domain_id
    assert DEMO_DOMAIN not in used and campaign not in used and DEMO_DOMAIN != campaign

"""``kinova_to_tiago.yaml`` closed loop: moving the mock Kinova moves the mock TIAGo's right arm
(through the retarget node, with the Kinova base aligned to TIAGo's right shoulder); the left
arm stays at home."""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from conftest import Recorder, Running, config_data, deployment, probe_session
from xcontrol.bus import messages as msgs
from xcontrol.bus.messages import joint_names_hash
from xcontrol.bus.session import publisher_for
from xcontrol.nodes.retarget import RetargetPlan, RetargetSummary
from xcontrol.robots.catalog import load_robot
from xcontrol.testing import wait_until

pytestmark = pytest.mark.sim

KINOVA = load_robot("kinova_gen3")
TIAGO = load_robot("tiago_dual")


def test_moving_the_kinova_moves_the_tiago_right_arm(tiny):
    cfg = deployment(config_data("kinova_to_tiago"), tiny, "kinova_to_tiago.yaml")
    keys = cfg.keys
    plan = RetargetPlan(cfg.nodes["mirror"].config)
    assert plan.paths == {"tiago_dual": "keypoints"}
    offset = np.array([0.5, -0.35, 0.3, -0.4, 0.4, 0.3, -0.3])
    goal = KINOVA.home + offset
    with Running(cfg) as sup, probe_session(cfg) as session:
        kinova = Recorder(session, keys.state("kinova_gen3"), msgs.JointState)
        tiago = Recorder(session, keys.state("tiago_dual"), msgs.JointState)
        assert wait_until(lambda: tiago.messages() and kinova.messages(), 10.0)
        # The TIAGo settles on the mirror of the Kinova at home first.
        assert wait_until(lambda: np.abs(tiago.messages()[-1].velocities).max() < 1e-3
                          and len(tiago.messages()) > 50, 10.0)
        before = np.array(tiago.messages()[-1].positions)
        pub = publisher_for(session, keys, "kinova_gen3", "target", sender="hand")
        assert pub.wait_matched(5.0)
        names = joint_names_hash(KINOVA.joint_names)
        steps = 45
        for i in range(1, steps + 1):            # 1.5 s at 30 Hz, a smooth move
            pub.put(msgs.JointTarget(robot="kinova_gen3",
                                     positions=KINOVA.home + i / steps * offset,
                                     names_hash=names))
            time.sleep(1.0 / 30.0)
        for _ in range(60):                      # then hold the goal for 2 s
            pub.put(msgs.JointTarget(robot="kinova_gen3", positions=goal, names_hash=names))
            time.sleep(1.0 / 30.0)
        k_final = np.array(kinova.messages()[-1].positions)
        after = np.array(tiago.messages()[-1].positions)
        pub.close()
        kinova.close()
        tiago.close()
    assert sup.result.exit_code == 0, sup.result.format()
    np.testing.assert_allclose(k_final, goal, atol=1e-3)     # the Kinova moved
    right, left = TIAGO.segment_slice("RA"), TIAGO.segment_slice("LA")
    moved = np.abs(after[right] - before[right]).max()
    sys.stderr.write(f"\nthe Kinova moved by up to {np.abs(offset).max():.2f} rad; the TIAGo "
                     f"right arm by {moved:.3f} rad\n")
    assert moved > 0.02, f"the TIAGo right arm moved only {moved} rad"
    np.testing.assert_allclose(after[left], TIAGO.home[left], atol=1e-9)
    # It went where the retargeting of the Kinova's final pose says.
    expected = plan.robot_frame(k_final, RetargetSummary()).targets["tiago_dual"]
    np.testing.assert_allclose(after, expected, atol=0.02)

"""tools/force_tracking.versus_demo on hand-built episodes: a policy that holds the bar 2 mm lower than the
demonstrator and closes its index finger 0.1 rad more reads exactly that (signed), at the same progress."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

from admitdiff import keys  # noqa: E402

force_tracking = pytest.importorskip("force_tracking")


def _episode(steps: int, progress_per_step: float) -> dict:
    tr = {keys.TRACE_FORCE: np.tile([5.0, 0.0, 0.0], (steps * keys.SUBSTEPS, 1))}   # in contact all along
    points = np.zeros((steps, keys.ACTION_DIM))
    points[:, keys.ACTION_FINGERS] = 0.5
    after = np.tile([0.4, 0.0, 0.3], (steps, 1)) + np.arange(steps)[:, None] * [0.001, 0.0, 0.0]
    return {"tr": tr, "points": points, "after_pos": after, "progress": np.arange(steps) * progress_per_step}


def test_versus_demo_reads_signed_pose_and_finger_offsets():
    demo, pol = _episode(40, 0.002), _episode(40, 0.002)
    pol["after_pos"] = pol["after_pos"] + [0.0, 0.0, -0.002]          # 2 mm lower
    pol["points"][:, keys.ACTION_FINGERS.start:keys.ACTION_FINGERS.start + 4] += 0.1   # index finger closed
    pol["points"][:, keys.ACTION_FORCE] = [1.0, 0.0, 0.0]
    v = force_tracking.versus_demo(pol, demo, "drawer")
    # the first 0.5 s (5 steps) of the pull is the transient; the first step has no progress yet
    assert v["n"] == 40 - 5
    np.testing.assert_allclose(v["reached_signed_mm"], [0.0, 0.0, -2.0], atol=1e-9)
    np.testing.assert_allclose(v["reached_mm"], [0.0, 0.0, 2.0], atol=1e-9)
    by_finger = v["finger_target_signed_by_finger_rad"]
    assert by_finger["if"] == pytest.approx(0.1) and by_finger["mf"] == by_finger["th"] == 0.0
    np.testing.assert_allclose(v["fd_n"], [1.0, 0.0, 0.0])

"""tools/contact_sensitivity.py (issue 23): the wobble hook is what its docstring says, and a wobbling finger
command in the drawer's steady pull raises the demonstrator's own force-tracking error."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from admitdiff import keys

_path = Path(__file__).resolve().parents[1] / "tools" / "contact_sensitivity.py"
_spec = importlib.util.spec_from_file_location("contact_sensitivity", _path)
cs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cs)


def test_wobble_is_piecewise_constant_per_hold_block_and_only_in_its_phase():
    hook = cs.wobble("pd_yz", 2e-3, hold=3, seed=5, phase=2)
    base = np.arange(keys.ACTION_DIM, dtype=np.float64)
    offs = np.stack([hook(step, base.copy(), 2) - base for step in range(300)])      # (300, 28)
    assert np.all(offs[:, [0] + list(range(3, keys.ACTION_DIM))] == 0.0)              # only world y and z
    blocks = offs[:, 1:3].reshape(100, 3, 2)
    assert np.all(blocks == blocks[:, :1])                                            # constant over 3 points
    assert not np.allclose(blocks[1:, 0], blocks[:-1, 0])                             # redrawn every block
    assert np.std(blocks[:, 0]) == pytest.approx(2e-3, rel=0.2)                       # N(0, (2 mm)^2), 200 draws
    assert np.array_equal(hook(7, base.copy(), 1), base)                              # other phases untouched
    assert np.array_equal(cs.wobble("fingers", 0.0, 3, 5, 2)(7, base.copy(), 2), base)


def test_a_finger_wobble_in_the_pull_raises_the_demonstrators_tracking_error():
    """Seed 0 of the drawer: the plain demonstrator tracks its pull within about 1.5 N; 0.1 rad of wobble on every
    finger joint (the grasp pressing into the handle) adds well over 1 N on the same world, still a success."""
    plain = cs.episode("drawer", 0, "fingers", 0.0, 3)
    wob = cs.episode("drawer", 0, "fingers", 0.1, 3)
    assert plain["success"] and wob["success"]
    assert plain["steady_rmse_n"] < 1.5
    assert wob["steady_rmse_n"] > plain["steady_rmse_n"] + 1.0
    assert wob["handover_finger_rad"] > 3 * plain["handover_finger_rad"]

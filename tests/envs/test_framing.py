"""Camera framing measurements: pixel footprints, projections, and `jepax show camera=`."""

from __future__ import annotations

import numpy as np
import pytest

from jepax.cli import main
from jepax.envs.tabletop import framing
from jepax.envs.tabletop.env import Placement, TabletopEnv


def test_workspace_camera_shows_objects_larger_than_front():
    front = {f.asset: f for f in framing.asset_footprints("front", 64, 2, configs=["push-block"])}
    work = {
        f.asset: f for f in framing.asset_footprints("workspace", 64, 2, configs=["push-block"])
    }
    assert front["block"].min_px > 0 and work["block"].min_px > front["block"].min_px


def test_projection_puts_the_tool_centre_where_the_segmentation_draws_the_fingers():
    env = TabletopEnv(("block",), 64, camera="workspace")
    env.set_placements([Placement(np.array([0.0, 0.65, 0.0201]))])
    col, row = framing.project(env, env.tcp()[None])[0]
    seg = framing._Segmenter(env)()
    rows, cols = np.nonzero(np.isin(seg, framing._gripper_geoms(env)))
    assert rows.size and abs(np.median(cols) - col) < 6 and abs(np.median(rows) - row) < 8
    env.close()


def test_show_camera_prints_footprints_and_gripper_lines(capsys):
    main(["show", "camera=workspace", "layouts=1", "configs=[push-block]"])
    out = capsys.readouterr().out
    assert "camera workspace at 64 px" in out and "block" in out
    assert "push-block" in out and "in frame" in out
    with pytest.raises(SystemExit) as e:
        main(["show", "camera=fisheye"])
    assert "camera must be one of" in str(e.value.code)

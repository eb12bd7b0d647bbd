"""The ride-height frame is a reading of its step: the plant sends it before the frame that ends the
step (SENS_REAR), so the ECU applies it in that step's cycle, as the estimator's model has it (one step
late it disagrees with the accelerometers by the deflection rate times the step, far more than the
sensor's 50 um: over CAN the body channels' NIS was about 3 and the NEES 794 in a 30 s hil run)."""

from __future__ import annotations

import numpy as np

from hil_suspension.bench.api import Bench
from hil_suspension.canlog.jitter import read_frames
from hil_suspension.dbc import Contract


def test_each_height_frame_comes_between_its_steps_front_and_rear_readings(tmp_path):
    Bench(bus="inprocess", out=tmp_path, duration=0.1, sensors={"height": True}).run()
    c = Contract.load()
    front, rear, height, cmd = (c.frame_id(n) for n in ("SENS_FRONT", "SENS_REAR", "SENS_HEIGHT", "ACT_CMD"))
    ids = read_frames(tmp_path / "run.log").ids
    at = np.flatnonzero(ids == height)
    assert at.size == 10  # 0.1 s, one every 10 ms
    for i in at:
        before = ids[:i][np.isin(ids[:i], (front, rear, cmd))]
        after = ids[i + 1:][np.isin(ids[i + 1:], (front, rear, cmd))]
        assert before[-1] == front and after[0] == rear  # inside the step's readings, before its end

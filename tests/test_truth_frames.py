"""The plant's truth frames carry its true states at the DBC's resolution (estimator evaluation)."""

import can
import numpy as np

from dbc import Axle, Codec, TruthFrame
from tools.cli import main as hil


def test_truth_frames_match_the_recorded_plant_states(tmp_path):
    assert hil(["run", "--in-process", "--duration", "0.5", "--out", str(tmp_path)]) == 0
    codec = Codec()
    plant = np.load(tmp_path / "plant.npz")
    every = round(codec.contract.cycle_time_s("PLANT_TRUTH_F") / codec.contract.cycle_time_s("SENS_FRONT"))
    truths = [codec.decode(m).frame for m in can.LogReader(str(tmp_path / "run.log"))
              if m.arbitration_id in (codec.contract.frame_id("PLANT_TRUTH_F"), codec.contract.frame_id("PLANT_TRUTH_R"))]
    assert len(truths) == 2 * len(plant["out_body_vel_front"]) // every
    for i, frame in enumerate(truths):
        assert isinstance(frame, TruthFrame)
        k = (i // 2) * every
        c = "front" if frame.axle is Axle.FRONT else "rear"
        assert abs(frame.body_vel - plant[f"out_body_vel_{c}"][k]) <= 0.5e-4 + 1e-12
        assert abs(frame.wheel_vel - plant[f"out_wheel_vel_{c}"][k]) <= 0.5e-4 + 1e-12
        assert abs(frame.susp_defl - plant[f"out_susp_deflection_{c}"][k]) <= 0.5e-5 + 1e-12
        assert abs(frame.tire_defl - plant[f"out_tire_deflection_{c}"][k]) <= 0.5e-5 + 1e-12

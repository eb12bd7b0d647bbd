"""Simulated time stamps for a lock-step run's log (``hil log --sim-time``, ``hil run``'s ``run.log``).

Moved out of :mod:`hil_suspension.canlog.record`, which still exports :class:`SimulatedStamps`.
"""

from __future__ import annotations

from collections.abc import Collection

import can

from hil_suspension.dbc.contract import Contract
from hil_suspension.dbc.values import ConfigError, check_int, check_number

__all__ = ["SimulatedStamps"]


class SimulatedStamps:
    """Stamps the frames of a lock-step run with simulated time instead of the wall clock.

    A lock-step run goes as fast as the machine allows, so wall-clock stamps misstate its rhythm
    (jitter, bus load, replay). One step: the plant's step frames (``SENS_FRONT``, ``SENS_REAR``
    or its ``STEP_END`` stand-in), its slower frames (``PLANT_TRUTH_F/R``, ``SENS_HEIGHT``, which
    the ECU's answer may overtake), the ECU's answer ``ACT_CMD``, then its other frames of the
    cycle (``ECU_STATUS``, maybe after the next step's first frames); the plant sends the next
    step only once it has the answer. So the step ``k`` starts at 0 and goes up by one at the
    first ``plant_ids`` frame after a ``step_end_id`` frame. A frame gets ``t0 + k * step_s``
    (``t0``: the wall-clock stamp of the first frame, so the stamps still read as dates): a plant
    frame and the answer with the current ``k``, any other frame with the ``k`` of the last answer.

    Parameters
    ----------
    step_s
        The plant's step, s (the contract's ``SENS_FRONT`` cycle time).
    step_end_id
        The 11-bit ID of the frame that ends a step: the ECU's answer, ``ACT_CMD`` (not the
        ``STEP_END`` message, which only stands in for a ``SENS_REAR`` that a fault removed).
    plant_ids
        The 11-bit IDs of the plant's frames that open a step (sent every step or on event:
        ``SENS_FRONT``, ``SENS_REAR``, ``STEP_END``).
    trailer_ids
        The 11-bit IDs of the plant's slower frames, sent after a step's frames every few steps
        (``PLANT_TRUTH_F/R``, ``SENS_HEIGHT``): stamped with the current step, never opening one.

    :meth:`for_contract` derives them from a contract. One instance per recording (it counts steps).
    """

    def __init__(self, step_s: float, step_end_id: int, plant_ids: Collection[int], *,
                 trailer_ids: Collection[int] = ()) -> None:
        self.step_s = check_number(step_s, "step_s", unit="s", positive=True)
        self.step_end_id = check_int(step_end_id, "step_end_id", low=0, high=0x7FF)
        self.plant_ids = frozenset(check_int(i, "plant_ids", low=0, high=0x7FF) for i in plant_ids)
        if not self.plant_ids:
            raise ConfigError("simulated time stamps need the IDs of the plant's step frames, got none")
        self.trailer_ids = frozenset(check_int(i, "trailer_ids", low=0, high=0x7FF) for i in trailer_ids)
        both = ({self.step_end_id} & self.plant_ids) | ((self.plant_ids | {self.step_end_id}) & self.trailer_ids)
        if both:
            raise ConfigError(f"frame 0x{min(both):03X} has two roles in a lock-step step "
                              "(a step's end, its opening frames and the plant's slower frames are distinct)")
        #: the step of the frames stamped last (counted from the first frame seen)
        self.step = 0
        self.t0: float | None = None
        self._ended = False
        self._answered: int | None = None  # the step of the last answer

    @classmethod
    def for_contract(cls, contract: Contract) -> SimulatedStamps:
        """The stamps of a lock-step run of ``contract``: its ``SENS_FRONT`` cycle as the step,
        ``ACT_CMD`` as the end of a step, the messages the ``PLANT`` sends every step or on event
        (``GenMsgCycleTime`` 0 or the step) as the ones that open one, and its other messages
        (a longer cycle) as its slower frames.

        Raises
        ------
        DbcError
            The contract lacks ``SENS_FRONT`` or ``ACT_CMD`` (not a lock-step contract).
        """
        step_s = contract.cycle_time_s("SENS_FRONT")
        answer = contract.frame_id("ACT_CMD")
        plant = [n for n in contract.message_names if contract.sender(n) == "PLANT"]
        opening = [n for n in plant if contract.cycle_time_s(n) <= step_s]
        return cls(step_s, answer, [contract.frame_id(n) for n in opening],
                   trailer_ids=[contract.frame_id(n) for n in plant if n not in opening])

    def restamp(self, msgs: list[can.Message]) -> list[can.Message]:
        """``msgs`` themselves, in order, each ``timestamp`` replaced by the simulated time of its
        step (see the class; one call for a recorder's whole queue)."""
        if not msgs:
            return msgs
        if self.t0 is None:
            self.t0 = msgs[0].timestamp
        t0, step_s, end_id = self.t0, self.step_s, self.step_end_id
        plant_ids, trailer_ids = self.plant_ids, self.trailer_ids
        step, ended, answered = self.step, self._ended, self._answered
        for msg in msgs:
            at = step if answered is None else answered
            if not msg.is_extended_id and not msg.is_error_frame:
                fid = msg.arbitration_id
                if fid == end_id:
                    ended, answered = True, step
                    at = step
                elif fid in plant_ids:
                    if ended:
                        step += 1
                        ended = False
                    at = step
                elif fid in trailer_ids:
                    at = step
            msg.timestamp = t0 + at * step_s
        self.step, self._ended, self._answered = step, ended, answered
        return msgs

    def __call__(self, msg: can.Message) -> can.Message:
        """``msg`` itself, its ``timestamp`` replaced by the simulated time of its step."""
        return self.restamp([msg])[0]

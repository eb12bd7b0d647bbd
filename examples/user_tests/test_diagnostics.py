"""The ECU's fault memory after a sensor dropout, read through UDS (``hil_diag``), as a workshop tester would."""


def test_a_sensor_dropout_leaves_a_pending_dtc_that_recovered(hil_bench, hil_diag):
    report = hil_bench("paper-iwm-groundhook", duration=0.6, faults=["silent@0.3+0.1"])
    with hil_diag(report) as ecu:
        status = ecu.dtc_status("C1001-00")  # SENSOR_TIMEOUT
        snapshot = ecu.snapshots("C1001-00")[1]  # the freeze frame of its first failure
    # failed in this run (its operation cycle), pending until a cycle passes; the sensors came back
    assert status.test_failed_this_operation_cycle and status.pending
    assert not status.test_failed and not status.confirmed  # confirmed after failing in 2 runs
    assert 300 <= snapshot["ecu_cycle"] <= 310  # detected within a few cycles of the dropout at 0.3 s
    assert report.to_dict()["diag"]["dtcs"]["C1001-00"]["status"] == status.get_byte_as_int()

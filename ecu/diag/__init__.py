"""UDS diagnostics (ISO 14229-1) of the ECU over ISO-TP."""

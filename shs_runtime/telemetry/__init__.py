"""Telemetry: the per-tick record as channel messages (hal.record.schema), Zenoh publishing."""

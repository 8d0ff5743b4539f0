"""The telemetry record format: channels, their versioned JSON schemas, encoding and decoding."""

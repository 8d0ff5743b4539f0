"""The replay backend: a recording's states through the real runner, in lockstep."""

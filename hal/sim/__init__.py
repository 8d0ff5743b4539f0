"""MuJoCo simulation backend: scene, PD law in actuators, sensors, thermal model, fault injection."""

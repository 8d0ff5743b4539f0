"""Surface calibration: where the task and support surfaces are, in {H}."""

from calibration.surfaces import SurfaceCalibration, SurfacePlane

__all__ = ["SurfaceCalibration", "SurfacePlane"]

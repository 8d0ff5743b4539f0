"""TRSO: the task-region support optimiser (paper Sec. III-A/B) and the Generic reference.

Public API::

    from shs_runtime.trso import load_region, optimise, SupportConfiguration

    result = optimise(load_region("region.yaml"))      # TrsoResult
    result.configuration.save("support.yaml")          # status / violations recorded
    cfg = SupportConfiguration.load("support.yaml")    # refuses failed solves
    cfg.k_star, cfg.samples[i].posture, cfg.nearest_sample(p, f)
    load_bundled_configuration("T1")                   # the solved bundled regions
"""

from shs_runtime.trso.generic import GenericReference, compute_generic, medoid_index
from shs_runtime.trso.optimiser import TrsoResult, optimise
from shs_runtime.trso.problem import TrsoProblem, TrsoSettings, TrsoWeights
from shs_runtime.trso.regions import TaskRegion, load_bundled_region, load_region, region_from_dict
from shs_runtime.trso.support import (
    InvalidSupportConfigurationError,
    SupportConfiguration,
    SupportSample,
    load_bundled_configuration,
)

__all__ = [
    "GenericReference",
    "InvalidSupportConfigurationError",
    "SupportConfiguration",
    "SupportSample",
    "TaskRegion",
    "TrsoProblem",
    "TrsoResult",
    "TrsoSettings",
    "TrsoWeights",
    "compute_generic",
    "load_bundled_configuration",
    "load_bundled_region",
    "load_region",
    "medoid_index",
    "optimise",
    "region_from_dict",
]

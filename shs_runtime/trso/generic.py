"""The Generic reference (paper Sec. IV): the medoid of a set of k* and the d_med distances.

Every dimension of the 18-D WBKR space is normalised by the set's mean and standard
deviation; the medoid is the member closest to the mean in that normalised space. Distances
d_med = ||k* - k*_med||_2 are then reported in metres (the raw WBKR space), as in the paper
(T1: 0.068 m, T2: 0.169 m, T3: 0.155 m there).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import yaml
from numpy.typing import NDArray

from hal.errors import ConfigError, ShsError
from hal.schema import MaxLen, Range, from_dict, load_yaml, require
from shs_runtime.trso.support import (
    K_STAR_NAMES,
    SUPPORT_FORMAT,
    Angle,
    InvalidSupportConfigurationError,
    Joints29,
    Metres,
    Name,
    Side,
    SupportConfiguration,
    Vec3,
    Vec18,
    check_k_star_names,
)

FloatArray = NDArray[np.float64]

GENERIC_FORMAT = "shs-trso-generic/1"

#: Most `*.yaml` files `load_configurations` reads from one directory (each support
#: configuration is ~50 kB of YAML, ~0.1 s to parse), and the most members of a Generic file.
MAX_CONFIGURATIONS = 1000

FileName = Annotated[str, MaxLen(255)]
Distance = Annotated[float, Range(0.0, 100.0)]
"""A d_med [m]."""
Spread = Annotated[float, Range(0.0, 10.0, lo_open=True)]
"""A standard deviation [m] (1 for a dimension without spread)."""
if TYPE_CHECKING:
    Spread18 = tuple[float, ...]
    Xs14 = tuple[float, ...]
else:  # fixed-length tuples, spelt out for the runtime only
    Spread18 = tuple[(Spread,) * 18]
    Xs14 = tuple[(Metres, Metres) + (Angle,) * 12]


# ---------------------------------------------------------------------------------------
# file schema
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class NormalisationFile:
    """`normalisation`: per-dimension mean and standard deviation of the set [m]."""

    mean: Vec18
    std: Spread18


@dataclass(frozen=True, kw_only=True)
class MedoidConfigurationFile:
    """`configuration`: the medoid's x_s, posture and support point."""

    x_s: Xs14
    posture: Joints29
    support_point_H: Vec3


@dataclass(frozen=True, kw_only=True)
class DMedSummaryFile:
    """`d_med_summary` (written for readers; recomputed, not trusted, on load)."""

    min: Distance
    median: Distance
    max: Distance


@dataclass(frozen=True, kw_only=True)
class GenericFile:
    """A Generic reference file (format `shs-trso-generic/1`)."""

    format: Name
    medoid: FileName
    size: Annotated[int, Range(2, MAX_CONFIGURATIONS)]
    k_star: Vec18
    k_star_names: Annotated[tuple[Name, ...], MaxLen(18)] = K_STAR_NAMES
    normalisation: NormalisationFile
    configuration: MedoidConfigurationFile
    d_med: Annotated[dict[FileName, Distance], MaxLen(MAX_CONFIGURATIONS)]
    d_med_summary: DMedSummaryFile | None = None

    def validate(self, source: str) -> None:
        check_k_star_names(self.k_star_names, source)
        require(
            self.size == len(self.d_med),
            "size differs from the number of d_med entries",
            source=source,
            key="size",
            expected=len(self.d_med),
            found=self.size,
        )
        require(
            self.medoid in self.d_med,
            "the medoid is not a member of d_med",
            source=source,
            key="medoid",
            expected="one of the d_med names",
            found=self.medoid,
        )


def normalise(K: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per-dimension z-scores of a set of references.

    Args:
        K: (M, 18) references [m].

    Returns:
        (Z, mean, std): normalised set, mean [m] and standard deviation [m] per dimension
        (dimensions with zero spread keep std = 1 so they do not divide by zero).
    """
    K = np.asarray(K, dtype=float)
    mean = K.mean(axis=0)
    std = K.std(axis=0)
    std = np.where(std > 1e-12, std, 1.0)
    return (K - mean) / std, mean, std


def medoid_index(K: FloatArray) -> int:
    """Index of the member closest to the mean in the normalised space."""
    Z, _, _ = normalise(K)
    return int(np.argmin(np.linalg.norm(Z, axis=1)))


def _list(a: FloatArray) -> list[float]:
    return [float(v) for v in np.asarray(a).ravel()]


def d_med(k: FloatArray, k_med: FloatArray) -> float:
    """d_med = ||k - k_med||_2 [m]."""
    return float(np.linalg.norm(np.asarray(k, dtype=float) - np.asarray(k_med, dtype=float)))


@dataclass(frozen=True, kw_only=True)
class GenericReference:
    """The Generic (task-independent) reference of a training set of support configurations."""

    k_star: FloatArray
    """The medoid k* (18,) [m]."""
    medoid: str
    """Name (file) of the medoid configuration."""
    mean: FloatArray
    """Per-dimension mean of the set (18,) [m]."""
    std: FloatArray
    """Per-dimension standard deviation of the set (18,) [m]."""
    names: tuple[str, ...]
    """Every member, in the order of `distances`."""
    distances: FloatArray
    """d_med of every member [m]."""
    posture: FloatArray
    """Medoid posture (29,) [rad], motor order, working arm at its region's reference sample."""
    x_s: FloatArray
    """Medoid support configuration (14,)."""
    support_point_H: FloatArray
    """Medoid supporting-hand contact point relative to its foot midpoint [m] (zero heading)."""

    @property
    def size(self) -> int:
        return len(self.names)

    def distance(self, k: FloatArray) -> float:
        """d_med of a reference k* [m]."""
        return d_med(k, self.k_star)

    def percentile(self, k: FloatArray) -> float:
        """Share of the set closer to the medoid than `k` [%] (the paper's Fig. 6a)."""
        d = self.distance(k)
        return float(100.0 * np.mean(self.distances < d))

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": GENERIC_FORMAT,
            "medoid": self.medoid,
            "size": self.size,
            "k_star": _list(self.k_star),
            "k_star_names": list(K_STAR_NAMES),
            "normalisation": {"mean": _list(self.mean), "std": _list(self.std)},
            "configuration": {
                "x_s": _list(self.x_s),
                "posture": _list(self.posture),
                "support_point_H": _list(self.support_point_H),
            },
            "d_med": {n: float(d) for n, d in zip(self.names, self.distances, strict=True)},
            "d_med_summary": {
                "min": float(self.distances.min()),
                "median": float(np.median(self.distances)),
                "max": float(self.distances.max()),
            },
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=120))

    @classmethod
    def load(cls, path: str | Path) -> GenericReference:
        """Load a Generic reference file (a `GenericFile`, read by `hal.schema`).

        Raises:
            ConfigError: unreadable or malformed file, naming the key.
        """
        src = str(path)
        data = load_yaml(path, what="Generic reference file")
        if not isinstance(data, dict) or data.get("format") != GENERIC_FORMAT:
            raise ConfigError(
                "not a Generic reference file",
                source=src,
                key="format",
                expected=GENERIC_FORMAT,
                found=data.get("format") if isinstance(data, dict) else type(data).__name__,
            )
        f = from_dict(GenericFile, data, source=src)
        return cls(
            k_star=np.array(f.k_star, dtype=float),
            medoid=f.medoid,
            mean=np.array(f.normalisation.mean, dtype=float),
            std=np.array(f.normalisation.std, dtype=float),
            names=tuple(f.d_med),
            distances=np.array(list(f.d_med.values()), dtype=float),
            posture=np.array(f.configuration.posture, dtype=float),
            x_s=np.array(f.configuration.x_s, dtype=float),
            support_point_H=np.array(f.configuration.support_point_H, dtype=float),
        )


def compute_generic(configs: Sequence[SupportConfiguration], names: Sequence[str]) -> GenericReference:
    """The medoid of `configs` and every member's d_med.

    Raises:
        ShsError: fewer than two configurations.
    """
    if len(configs) < 2:
        raise ShsError(f"the Generic medoid needs at least 2 support configurations, got {len(configs)}")
    K = np.array([c.k_star for c in configs])
    i = medoid_index(K)
    _, mean, std = normalise(K)
    med = configs[i]
    return GenericReference(
        k_star=K[i].copy(),
        medoid=str(names[i]),
        mean=mean,
        std=std,
        names=tuple(str(n) for n in names),
        distances=np.linalg.norm(K - K[i], axis=1),
        posture=med.reference_sample().posture.copy(),
        x_s=med.x_s.copy(),
        support_point_H=med.support.contact_point - med.foot_midpoint,
    )


def load_configurations(
    directory: str | Path, *, working_side: Side | None = None
) -> tuple[list[SupportConfiguration], list[str], list[str]]:
    """Every valid support configuration `*.yaml` in `directory` (sorted by name).

    Other YAML files (region files live alongside) are passed over; unreadable, malformed and
    failed support configurations are skipped with the reason, and so is one for another
    working hand than `working_side` (default: the first valid configuration's), so a Generic
    reference never mixes the two sides.

    Returns:
        (configurations, their file names, skipped files with the reason).

    Raises:
        ConfigError: `directory` is not a directory or holds more than `MAX_CONFIGURATIONS`
            `*.yaml` files.
    """
    configs: list[SupportConfiguration] = []
    names: list[str] = []
    skipped: list[str] = []
    d = Path(directory)
    if not d.is_dir():
        raise ConfigError("not a directory", source=str(directory), expected="a directory of support configurations")
    paths = sorted(d.glob("*.yaml"))
    if len(paths) > MAX_CONFIGURATIONS:
        raise ConfigError(
            "too many files",
            source=str(directory),
            expected=f"at most {MAX_CONFIGURATIONS} *.yaml files",
            found=f"{len(paths)} files",
        )
    for p in paths:
        try:
            data = load_yaml(p, what="support configuration")
        except ConfigError as exc:
            skipped.append(f"{p.name}: {exc}")
            continue
        if not isinstance(data, dict) or data.get("format") != SUPPORT_FORMAT:
            continue  # region files and other YAML live alongside
        side = working_side or (configs[0].working_side if configs else None)
        try:
            configs.append(SupportConfiguration.from_dict(data, source=str(p), working_side=side))
            names.append(p.name)
        except InvalidSupportConfigurationError:
            skipped.append(f"{p.name}: failed solve")
        except ConfigError as exc:
            skipped.append(f"{p.name}: {exc}")
    return configs, names, skipped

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
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from hal.errors import ConfigError, ShsError
from shs_runtime.trso.support import (
    K_STAR_NAMES,
    InvalidSupportConfigurationError,
    SupportConfiguration,
)

FloatArray = NDArray[np.float64]

GENERIC_FORMAT = "shs-trso-generic/1"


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
        """Load a Generic reference file; raises `ConfigError` naming the key."""
        src = str(path)
        try:
            data = yaml.safe_load(Path(path).read_text())
        except OSError as exc:
            raise ConfigError(f"cannot read file: {exc.strerror}", source=src) from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f"invalid YAML: {exc}", source=src) from exc
        if not isinstance(data, dict) or data.get("format") != GENERIC_FORMAT:
            raise ConfigError(
                "not a Generic reference file",
                source=src,
                key="format",
                expected=GENERIC_FORMAT,
                found=data.get("format") if isinstance(data, dict) else type(data).__name__,
            )

        def vec(d: dict[str, Any], key: str, n: int, where: str) -> FloatArray:
            a = np.asarray(d.get(key, []), dtype=float)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise ConfigError(
                    "bad vector", source=src, key=f"{where}{key}", expected=f"{n} finite numbers", found=d.get(key)
                )
            return a

        try:
            norm, conf, dm = data["normalisation"], data["configuration"], data["d_med"]
        except KeyError as exc:
            raise ConfigError("missing required key", source=src, key=str(exc.args[0])) from None
        return cls(
            k_star=vec(data, "k_star", 18, ""),
            medoid=str(data.get("medoid", "")),
            mean=vec(norm, "mean", 18, "normalisation."),
            std=vec(norm, "std", 18, "normalisation."),
            names=tuple(str(k) for k in dm),
            distances=np.array([float(v) for v in dm.values()]),
            posture=vec(conf, "posture", 29, "configuration."),
            x_s=vec(conf, "x_s", 14, "configuration."),
            support_point_H=vec(conf, "support_point_H", 3, "configuration."),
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


def load_configurations(directory: str | Path) -> tuple[list[SupportConfiguration], list[str], list[str]]:
    """Every valid support configuration `*.yaml` in `directory` (sorted by name).

    Returns:
        (configurations, their file names, skipped files with the reason).
    """
    configs: list[SupportConfiguration] = []
    names: list[str] = []
    skipped: list[str] = []
    d = Path(directory)
    if not d.is_dir():
        raise ConfigError("not a directory", source=str(directory))
    for p in sorted(d.glob("*.yaml")):
        try:
            data = yaml.safe_load(p.read_text())
        except yaml.YAMLError:
            skipped.append(f"{p.name}: invalid YAML")
            continue
        if not isinstance(data, dict) or data.get("format") != "shs-support-configuration":
            continue  # region files and other YAML live alongside
        try:
            configs.append(SupportConfiguration.from_dict(data, source=str(p)))
            names.append(p.name)
        except InvalidSupportConfigurationError:
            skipped.append(f"{p.name}: failed solve")
        except ConfigError as exc:
            skipped.append(f"{p.name}: {exc}")
    return configs, names, skipped

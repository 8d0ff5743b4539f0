"""The student's two actors in torch, their fit on the aggregated data, and their dense layers.

pi_w (arm, 7) and pi_b (body, 22): 143 -> 256 -> 256 -> 128 -> n, ELU, separate parameters.
Inputs are normalised by the manifest's mean/std (clipped at +-`NORMALISER_CLIP`) exactly as
the runtime does; the loss is the MSE of the standardised actions (every joint weighted by the
inverse of its spread in the data), and the standardisation is folded into the last layer at
export, so the exported graph outputs actions.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from policies.bundle import ACTOR_DIMS
from policies.export import HIDDEN, Layer
from policies.observation import OBS_SIZE, SLICES
from shs_runtime.train.export import ACTORS, NORMALISER_CLIP

FloatArray = NDArray[np.float64]
ACTION_SLICES = {"arm": slice(0, ACTOR_DIMS["arm"]),
                 "body": slice(ACTOR_DIMS["arm"], ACTOR_DIMS["arm"] + ACTOR_DIMS["body"])}
"""Where each actor's actions sit in a label row (arm then body)."""
PREV_ACTION = slice(SLICES["prev_action"].offset, SLICES["prev_action"].stop)


def actor(n_out: int, hidden: tuple[int, ...] = HIDDEN) -> nn.Sequential:
    """An ELU MLP 143 -> hidden -> n_out."""
    layers: list[nn.Module] = []
    n_in = OBS_SIZE
    for h in hidden:
        layers += [nn.Linear(n_in, h), nn.ELU()]
        n_in = h
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


@dataclass
class Normalisers:
    """Input mean/std (shared by both actors: the same data) and the action standardisation."""

    obs_mean: FloatArray
    obs_std: FloatArray
    act_mean: FloatArray
    act_std: FloatArray

    @staticmethod
    def from_data(obs: NDArray[np.floating[Any]], labels: NDArray[np.floating[Any]]) -> Normalisers:
        """Statistics of the data; a (near-)constant input gets std 1 (it carries nothing, and a
        deployment value off the training one must not be amplified), others at least 1e-2 of
        their unit; actions at least 0.05 (12 mrad)."""
        om = obs.mean(0, dtype=np.float64)
        osd = obs.std(0, dtype=np.float64)
        osd = np.where(osd < 1e-4, 1.0, np.maximum(osd, 1e-2))
        am = labels.mean(0, dtype=np.float64)
        asd = np.maximum(labels.std(0, dtype=np.float64), 0.05)
        return Normalisers(om, osd, am, asd)

    def to_dict(self) -> dict[str, list[float]]:
        return {k: [float(v) for v in getattr(self, k)] for k in ("obs_mean", "obs_std", "act_mean", "act_std")}

    @staticmethod
    def from_dict(d: dict[str, list[float]]) -> Normalisers:
        return Normalisers(*(np.asarray(d[k], dtype=float) for k in ("obs_mean", "obs_std", "act_mean", "act_std")))


@dataclass
class FitResult:
    """What one fit did."""

    epochs: int
    steps: int
    train_loss: list[float] = field(default_factory=list)
    """Mean standardised MSE per epoch (both actors summed)."""
    val_loss: list[float] = field(default_factory=list)
    """Standardised MSE on the held-out episodes after each epoch, per actor summed."""
    val_loss_actor: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0


class Student:
    """Both actors, their normalisers and optimiser state."""

    def __init__(self, norm: Normalisers, seed: int = 0) -> None:
        torch.manual_seed(seed)
        self.norm = norm
        self.nets = {a: actor(ACTOR_DIMS[a]) for a in ACTORS}

    def state_dict(self) -> dict[str, Any]:
        return {"nets": {a: n.state_dict() for a, n in self.nets.items()}, "norm": self.norm.to_dict()}

    @staticmethod
    def from_state_dict(d: dict[str, Any]) -> Student:
        s = Student(Normalisers.from_dict(d["norm"]))
        for a, n in s.nets.items():
            n.load_state_dict(d["nets"][a])
        return s

    def _inputs(self, obs: NDArray[np.floating[Any]]) -> torch.Tensor:
        x = (obs.astype(np.float64) - self.norm.obs_mean) / self.norm.obs_std
        return torch.from_numpy(np.clip(x, -NORMALISER_CLIP, NORMALISER_CLIP).astype(np.float32))

    def _targets(self, labels: NDArray[np.floating[Any]]) -> torch.Tensor:
        z = (labels.astype(np.float64) - self.norm.act_mean) / self.norm.act_std
        return torch.from_numpy(z.astype(np.float32))

    def fit(
        self,
        obs: NDArray[np.float32],
        labels: NDArray[np.float32],
        val: tuple[NDArray[np.float32], NDArray[np.float32]] | None,
        *,
        epochs: int,
        max_seconds: float,
        lr: float = 1e-3,
        lr_min: float = 1e-5,
        batch: int = 4096,
        weight_decay: float = 0.0,
        prev_action_noise: float = 0.0,
        progress: Callable[[int, float], None] | None = None,
    ) -> FitResult:
        """Adam over `epochs` passes (cosine learning rate `lr` -> `lr_min`), stopping early after
        `max_seconds`; warm-started from the current weights.

        `prev_action_noise`: Gaussian noise on the a_{t-1} inputs during training [normalised
        units]. The teacher's approach and brace are schedules in its own time, which o_t does
        not contain; without noise the actors learn to extrapolate their own last action
        (a_t = k a_{t-1}, k > 1 while a smoothstep accelerates) and, driving alone, run away
        within a second (measured: 5x the teacher's motion after 0.4 s). With noise they read
        the progress from the encoders instead."""
        w0 = time.perf_counter()
        x = self._inputs(obs)
        y = self._targets(labels)
        xv = yv = None
        if val is not None and len(val[0]):
            xv, yv = self._inputs(val[0]), self._targets(val[1])
        params = [p for n in self.nets.values() for p in n.parameters()]
        opt = torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)
        n = x.shape[0]
        steps_per_epoch = max(1, math.ceil(n / batch))
        total = max(1, epochs * steps_per_epoch)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda k: (lr_min + 0.5 * (lr - lr_min) * (1 + math.cos(math.pi * min(k, total) / total))) / lr)
        res = FitResult(epochs=0, steps=0)
        gen = torch.Generator().manual_seed(res.steps + n)
        for ep in range(epochs):
            for net in self.nets.values():
                net.train()
            perm = torch.randperm(n, generator=gen)
            tot = 0.0
            for k in range(steps_per_epoch):
                idx = perm[k * batch : (k + 1) * batch]
                xb, yb = x[idx], y[idx]
                if prev_action_noise > 0:
                    xb = xb.clone()
                    n_prev = PREV_ACTION.stop - PREV_ACTION.start
                    xb[:, PREV_ACTION] += prev_action_noise * torch.randn(len(idx), n_prev, generator=gen)
                loss = sum(
                    (torch.mean((self.nets[a](xb) - yb[:, ACTION_SLICES[a]]) ** 2) for a in ACTORS),
                    torch.zeros(()),
                )
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
                tot += float(loss.detach()) * len(idx)
                res.steps += 1
            res.train_loss.append(tot / n)
            res.epochs = ep + 1
            if xv is not None and yv is not None:
                per = self.evaluate(xv, yv)
                res.val_loss.append(sum(per.values()))
                res.val_loss_actor = per
            if progress is not None:
                progress(ep + 1, res.train_loss[-1])
            if time.perf_counter() - w0 > max_seconds:
                break
        res.wall_s = time.perf_counter() - w0
        return res

    @torch.no_grad()
    def evaluate(self, x: torch.Tensor, y: torch.Tensor) -> dict[str, float]:
        """Standardised MSE per actor on inputs/targets already in network units."""
        out: dict[str, float] = {}
        for a in ACTORS:
            self.nets[a].eval()
            err = 0.0
            for k in range(0, x.shape[0], 65536):
                err += float(torch.sum((self.nets[a](x[k : k + 65536]) - y[k : k + 65536, ACTION_SLICES[a]]) ** 2))
            out[a] = err / (x.shape[0] * ACTOR_DIMS[a])
        return out

    def layers(self) -> dict[str, list[Layer]]:
        """Each actor's dense layers (W (in, out), b) with the action standardisation folded into
        the last: the graph maps the normalised o_t to actions."""
        out: dict[str, list[Layer]] = {}
        for a in ACTORS:
            lin = [m for m in self.nets[a] if isinstance(m, nn.Linear)]
            ls: list[Layer] = [(m.weight.detach().numpy().T.astype(np.float64),
                                m.bias.detach().numpy().astype(np.float64)) for m in lin]
            sd, mu = self.norm.act_std[ACTION_SLICES[a]], self.norm.act_mean[ACTION_SLICES[a]]
            W, b = ls[-1]
            ls[-1] = (W * sd[None, :], b * sd + mu)
            out[a] = [(np.asarray(W_, np.float32), np.asarray(b_, np.float32)) for W_, b_ in ls]
        return out

    def normalizers(self) -> dict[str, tuple[FloatArray, FloatArray]]:
        """The manifest's (mean, std) per actor."""
        return {a: (self.norm.obs_mean.copy(), self.norm.obs_std.copy()) for a in ACTORS}

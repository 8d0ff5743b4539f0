"""The spec-driven policy controller: runs any `policies.spec.LoadedSpec` (a `Controller`).

Per control tick: refresh the tick input (IMU attitude; FK only if a WBKR term asks), build
each network's input term by term into its preallocated buffer (clip, scale, history), apply
its normaliser, run it (ONNX Runtime, one thread, IO-bound buffers), clip its action, and map
it by joint name onto the targets: ``q* = offset + scale * a``. Joints no network drives are
held at the spec's default pose. Gains are the spec's. A non-finite action is a
`PolicyOutputError` (the runner damps and latches).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray

from hal.errors import ConfigError, ShsError
from hal.robot.description import RobotDescription, default_description
from hal.robot.pinocchio_model import RobotKinematics
from hal.timing import TimingStats
from hal.types import JointTargets, RobotState
from policies.bundle import OnnxSignatureError, PolicyOutputError
from policies.controller import ControllerContext, TaskCommand
from policies.dual_policy import session_options
from policies.spec import InputSlot, LoadedNetwork, LoadedSpec
from policies.terms import TaskReference, TickInput
from policies.wbkr import K_T_SIZE, Wbkr, k_part

FloatArray = NDArray[np.float64]


class _SlotBuffer:
    """One term's history ring: `history` frames of `size` values, raw (post-processed on read)."""

    def __init__(self, slot: InputSlot, newest_first: bool) -> None:
        self.slot = slot
        self.frames = np.zeros((slot.history, slot.size))
        self.raw = np.zeros(slot.size)
        self.newest_first = newest_first
        self.filled = False

    def push(self, tick: TickInput) -> None:
        self.slot.term.fill(tick, self.raw)
        s = self.slot
        x = self.raw
        x -= s.offset_values
        if s.clip is not None:
            np.clip(x, s.clip[0], s.clip[1], out=x)
        x *= s.scale
        if self.slot.history == 1:
            self.frames[0] = x
        elif not self.filled:  # after activation: every slot holds the first frame (Isaac Lab's backfill)
            self.frames[:] = x
        else:
            self.frames[:-1] = self.frames[1:]
            self.frames[-1] = x
        self.filled = True

    def write(self, out: NDArray[np.float32]) -> None:
        s = self.slot
        f = self.frames[::-1] if self.newest_first else self.frames
        out[s.offset : s.stop] = f.reshape(-1)


class _Network:
    def __init__(self, net: LoadedNetwork) -> None:
        self.net = net
        self.path = net.onnx.path
        try:
            self.session = ort.InferenceSession(
                str(self.path), sess_options=session_options(), providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # ONNX Runtime's exception types are not public API
            first = str(exc).strip().partition("\n")[0]
            raise OnnxSignatureError(
                f"onnxruntime cannot load the model: {type(exc).__name__}: {first}", source=str(self.path), key="graph"
            ) from exc
        n_out = len(net.action_idx)
        self.input = np.zeros((1, net.input_size), np.float32)
        self.output = np.zeros((1, n_out), np.float32)
        self.action = np.zeros(n_out, np.float32)
        """a_t after clipping; a_{t-1} of the `last_action` term at the next tick."""
        newest_first = net.spec.history_order == "newest_first"
        self.buffers = [_SlotBuffer(s, newest_first) for s in net.slots]
        self.clip = net.spec.action.clip
        self.mean = None if net.mean is None else net.mean.astype(np.float32)
        self.inv_std = None if net.std is None else (1.0 / net.std).astype(np.float32)
        self.binding = self.session.io_binding()
        self.binding.bind_input(net.onnx.input_name, "cpu", 0, np.float32, [1, net.input_size], self.input.ctypes.data)
        self.binding.bind_output(net.onnx.output_name, "cpu", 0, np.float32, [1, n_out], self.output.ctypes.data)

    def reset(self) -> None:
        self.action[:] = 0.0
        for b in self.buffers:
            b.filled = False

    def run(self, tick: TickInput) -> NDArray[np.float32]:
        x = self.input[0]
        for b in self.buffers:
            b.push(tick)
            b.write(x)
        if self.mean is not None and self.inv_std is not None:
            x -= self.mean
            x *= self.inv_std
            c = self.net.spec.normalizer.clip
            if c is not None:
                np.clip(x, -c, c, out=x)
        self.session.run_with_iobinding(self.binding)
        a = self.output[0]
        if self.clip is not None:
            np.clip(a, -self.clip, self.clip, out=a)
        return a


class SpecPolicyController:
    """Runs a policy spec (implements `policies.controller.Controller`).

    Args:
        spec: a spec from `policies.spec.load_spec` (or a bundle's, `spec_from_bundle`).
        task: the SHS task reference (k*, calibration) for specs with SHS terms; set again by
            `set_task` before an activation.
        desc: the robot description the spec was checked against.

    Raises:
        BundleError: ONNX Runtime refuses a graph, or a network gives non-finite output on the
            zero observation.
    """

    def __init__(
        self, spec: LoadedSpec, task: TaskReference | None = None, desc: RobotDescription | None = None
    ) -> None:
        self.spec = spec
        self.desc = desc or default_description()
        self.kin = RobotKinematics.build(self.desc)
        s = spec.spec
        self.wbkr = Wbkr(self.kin, s.working_side, s.wbkr_frames)
        self.tick = TickInput(wbkr=self.wbkr, task=task or TaskReference())
        self.networks = [_Network(n) for n in spec.networks]
        for n in self.networks:
            self.tick.last_actions[n.net.spec.name] = n.action
        self.kp = spec.kp.copy()
        self.kd = spec.kd.copy()
        for g in (self.kp, self.kd):  # constant: `JointTargets` may share them
            g.setflags(write=False)
        self.q_target = spec.default_pose.copy()
        """q* of the last tick [rad], motor order."""
        self._tmp = [np.zeros(len(n.net.action_idx)) for n in self.networks]
        self._since_reset = 0
        self._pending: ShsError | None = None
        self.ticks = 0
        self.timing = {"step": TimingStats(1 << 16)}
        self._warm_up()

    @property
    def name(self) -> str:
        return self.spec.spec.name or "policy"

    @property
    def default_pose(self) -> FloatArray:
        """The pose and gains the runner hands over at (`policies.controller.HandOver`)."""
        return self.spec.default_pose

    def set_task(self, task: TaskReference) -> None:
        self.tick.task = task

    def _warm_up(self) -> None:
        for n in self.networks:
            n.input[:] = 0.0
            n.session.run_with_iobinding(n.binding)
            if not np.all(np.isfinite(n.output)):
                raise PolicyOutputError(f"{n.path}: non-finite output on the zero observation")

    # -- Controller protocol -------------------------------------------------------------
    def reset(self, state: RobotState, context: ControllerContext) -> None:
        """Activation: latch {H}, zero the last actions, restart the histories and the clock."""
        self._pending = None
        if not math.isclose(context.control_dt, self.spec.control_dt, rel_tol=1e-6):
            self._pending = ConfigError(
                "control period differs from the rate the policy was trained at",
                source=str(self.spec.path),
                key="control_hz",
                expected=f"{1.0 / context.control_dt:g} Hz",
                found=self.spec.spec.control_hz,
            )
        if self.spec.needs_task and context.working_side != self.spec.spec.working_side:
            self._pending = ConfigError(
                "the spec's working side differs from the runtime's",
                source=str(self.spec.path),
                key="working_side",
                expected=context.working_side,
                found=self.spec.spec.working_side,
            )
        tick = self.tick
        tick.heading = self.wbkr.heading_from_imu(state.imu_quat)
        if self.spec.needs_task:
            # The working hand at activation, {H}: the target until a task command gives one.
            kt = np.zeros(K_T_SIZE)
            self.wbkr.measured(state.q, state.imu_quat, tick.heading, kt)
            tick.hand_target_H[:] = kt[k_part("r_w_hand")] + kt[k_part("s")]
        tick.hand_force = 0.0
        for n in self.networks:
            n.reset()
        self._since_reset = 0
        self.q_target[:] = self.spec.default_pose

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        """One control tick; raises `PolicyOutputError` on a non-finite action."""
        if self._pending is not None:
            raise self._pending
        t_start = time.perf_counter_ns()
        # Time since activation in control periods, as the policy was trained (episode steps x dt).
        t = self._since_reset * self.spec.control_dt
        self._since_reset += 1
        tick = self.tick
        tick.begin_tick(state, command, t)
        outputs = [n.run(tick) for n in self.networks]  # every network sees a_{t-1} of all
        for n, a, buf in zip(self.networks, outputs, self._tmp, strict=True):
            if not math.isfinite(float(a.sum())):
                j = int(np.flatnonzero(~np.isfinite(a))[0])
                raise PolicyOutputError(
                    f"{n.path}: non-finite action for {self.desc.joint_names[n.net.action_idx[j]]} "
                    f"at policy tick {self.ticks}"
                )
            np.multiply(a, n.net.action_scale, out=buf)
            np.add(buf, n.net.action_offset, out=buf)
            self.q_target[n.net.action_idx] = buf
        for n, a in zip(self.networks, outputs, strict=True):
            n.action[:] = a
        self.ticks += 1
        self.timing["step"].add((time.perf_counter_ns() - t_start) * 1e-9)
        return JointTargets(q=self.q_target, kp=self.kp, kd=self.kd)

    # -- diagnostics ----------------------------------------------------------------------
    def telemetry(self) -> dict[str, Any]:
        """Copies of each network's last input and action, for the telemetry `control` channel."""
        out: dict[str, Any] = {}
        for n in self.networks:
            out[f"{n.net.spec.name}.observation"] = n.input[0].astype(float)
            out[f"{n.net.spec.name}.actions"] = n.action.copy()
        return out

    def report(self) -> dict[str, Any]:
        return {"ticks": self.ticks, "latency_us": {k: v.summary_us() for k, v in self.timing.items()}}

"""The spec-driven policy controller: runs any `policies.spec.LoadedSpec` (a `Controller`).

Per control tick: refresh the tick input (IMU attitude; FK only if a WBKR term asks), build
each distinct network input once, term by term into a preallocated buffer (offset, clip and
scale where they are not the identity, history rings), apply each network's normaliser, run it
(ONNX Runtime, one thread, IO-bound float32 buffers), clip its action, and map it by joint name
onto the targets: ``q* = offset + scale * a``. Networks that read the same terms share one
built input (the SHS pair reads one o_t). Joints no network drives are held at the spec's
default pose; the gains are the spec's. A non-finite action is a `PolicyOutputError` (the
runner damps and latches).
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
from policies.spec import InputSlot, LoadedNetwork, LoadedSpec
from policies.terms import TaskReference, TickInput
from policies.wbkr import K_T_SIZE, HeadingFrame, Wbkr, k_part

FloatArray = NDArray[np.float64]


def session_options() -> ort.SessionOptions:
    """Single-threaded, sequential, fully optimised ONNX Runtime options."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return so


class _Slot:
    """One term of an input: its fill, post-processing and history ring."""

    def __init__(self, slot: InputSlot, obs: FloatArray, newest_first: bool) -> None:
        self.slot = slot
        self.term = slot.term
        self.view = obs[slot.offset : slot.stop]
        """Where the term's (history of) values sit in the built input."""
        self.history = slot.history
        # With one tick of history the term fills its view directly.
        self.raw = self.view if slot.history == 1 else np.zeros(slot.size)
        self.frames = np.zeros((slot.history, slot.size))
        self.newest_first = newest_first
        self.filled = False
        self.offset = None if not np.any(slot.offset_values) else slot.offset_values
        self.clip = slot.clip
        self.scale = None if np.all(slot.scale == 1.0) else slot.scale
        self.constant = type(slot.term).constant

    def push(self, tick: TickInput) -> None:
        if self.constant and self.filled:
            return  # fixed since the activation (k*, n_S, d_hat)
        x = self.raw
        self.term.fill(tick, x)
        if self.offset is not None:
            x -= self.offset
        if self.clip is not None:
            np.clip(x, self.clip[0], self.clip[1], out=x)
        if self.scale is not None:
            x *= self.scale
        if self.history == 1:
            self.filled = True
            return
        f = self.frames
        if not self.filled:  # after activation every slot holds the first frame (Isaac Lab's backfill)
            f[:] = x
            self.filled = True
        else:
            f[:-1] = f[1:]
            f[-1] = x
        self.view[:] = (f[::-1] if self.newest_first else f).reshape(-1)


class _Input:
    """One distinct network input (float64, before normalisation), built once per tick."""

    def __init__(self, net: LoadedNetwork) -> None:
        self.obs = np.zeros(net.input_size)
        newest_first = net.spec.history_order == "newest_first"
        self.slots = [_Slot(s, self.obs, newest_first) for s in net.slots]
        self.views = {s.slot.spec.term: s.view for s in self.slots}
        """The term name -> its view (the first of a name)."""

    def reset(self) -> None:
        self.obs[:] = 0.0  # nothing built since the activation (a_{-1} = 0 included)
        for s in self.slots:
            s.filled = False

    def build(self, tick: TickInput) -> FloatArray:
        for s in self.slots:
            s.push(tick)
        return self.obs


class _Network:
    """One ONNX network: its normaliser, session and IO-bound float32 buffers."""

    def __init__(self, net: LoadedNetwork, source: _Input) -> None:
        self.net = net
        self.name = net.spec.name
        self.path = net.onnx.path
        self.source = source
        try:
            self.session = ort.InferenceSession(
                str(self.path), sess_options=session_options(), providers=["CPUExecutionProvider"]
            )
        except Exception as exc:
            # ONNX Runtime's own exception types (Fail, InvalidGraph, ...) are not public API; the
            # loader checked the file, graph, opset and signature: this is ONNX Runtime refusing it.
            first = str(exc).strip().partition("\n")[0]
            raise OnnxSignatureError(
                f"onnxruntime cannot load the model: {type(exc).__name__}: {first}", source=str(self.path), key="graph"
            ) from exc
        n_out = len(net.action_idx)
        self.input = np.zeros((1, net.input_size), np.float32)
        self.output = np.zeros((1, n_out), np.float32)
        self.action = np.zeros(n_out, np.float32)
        """a_t after clipping; a_{t-1} of the `last_action` term at the next tick."""
        self.mean = net.mean
        self.inv_std = None if net.std is None else 1.0 / net.std
        self.norm_clip = net.spec.normalizer.clip
        self._tmp = np.zeros(net.input_size)
        self.clip = None if net.action_clip is None else net.action_clip.astype(np.float32)
        self.neg_clip = None if self.clip is None else -self.clip
        self.binding = self.session.io_binding()
        self.binding.bind_input(
            net.onnx.input_name, "cpu", 0, np.float32, [1, net.input_size], self.input.ctypes.data
        )
        self.binding.bind_output(net.onnx.output_name, "cpu", 0, np.float32, [1, n_out], self.output.ctypes.data)

    def run(self) -> NDArray[np.float32]:
        """Normalise the built input into the input buffer, run; returns the (clipped) output row."""
        x = self.input[0]
        obs = self.source.obs
        if self.mean is not None and self.inv_std is not None:
            t = self._tmp
            np.subtract(obs, self.mean, out=t)
            np.multiply(t, self.inv_std, out=x, casting="same_kind")
            if self.norm_clip is not None:
                np.clip(x, -self.norm_clip, self.norm_clip, out=x)
        else:
            x[:] = obs
        # No RunOptions: passing one costs ~30 us per call in onnxruntime 1.32.
        self.session.run_with_iobinding(self.binding)
        a = self.output[0]
        if self.clip is not None and self.neg_clip is not None:
            np.minimum(a, self.clip, out=a)
            np.maximum(a, self.neg_clip, out=a)
        return a


class SpecPolicyController:
    """Runs a policy spec (implements `policies.controller.Controller`).

    Args:
        spec: a spec from `policies.spec.load_spec` / `policies.importers.load_policy`.
        task: the SHS task reference (k*, calibration) for specs with SHS terms (`set_task`).
        desc: the robot description the spec was checked against.

    Raises:
        BundleError: ONNX Runtime refuses a graph, or a network gives non-finite output on the
            zero observation.
    """

    rate_key = "control_hz"
    """The spec key named when the control period differs."""

    def __init__(
        self, spec: LoadedSpec, task: TaskReference | None = None, desc: RobotDescription | None = None
    ) -> None:
        self.spec = spec
        self.desc = desc or default_description()
        self.kin = RobotKinematics.build(self.desc)
        s = spec.spec
        self.wbkr = Wbkr(self.kin, s.working_side, s.wbkr_frames)
        self.tick = TickInput(wbkr=self.wbkr, task=task or TaskReference())
        inputs: dict[Any, _Input] = {}
        self.networks: list[_Network] = []
        for ln in spec.networks:
            key = (repr(ln.spec.observation), ln.spec.history_order)  # equal terms: one built input
            if key not in inputs:
                inputs[key] = _Input(ln)
            self.networks.append(_Network(ln, inputs[key]))
        self.inputs = list(inputs.values())
        self.by_name = {n.name: n for n in self.networks}
        for n in self.networks:
            self.tick.last_actions[n.name] = n.action
        self.kp = spec.kp.copy()
        self.kd = spec.kd.copy()
        for g in (self.kp, self.kd):  # constant: `JointTargets` may share them
            g.setflags(write=False)
        self.q_target = spec.default_pose.copy()
        """q* of the last tick [rad], motor order."""
        self._mapped = [np.zeros(len(n.net.action_idx)) for n in self.networks]
        self._since_reset = 0
        self._pending: ShsError | None = None
        self.ticks = 0
        self.action_names = [self.desc.joint_names[i] for n in self.networks for i in n.net.action_idx]
        n_act = len(self.action_names)
        self.action_min = np.full(n_act, np.inf)
        self.action_max = np.full(n_act, -np.inf)
        self.timing = {k: TimingStats(1 << 16) for k in ("observation", *self.by_name, "step")}
        """Per-tick durations [s]: building the inputs, each network, the whole step."""
        self._warm_up()

    @property
    def name(self) -> str:
        return self.spec.spec.name or "policy"

    @property
    def heading(self) -> HeadingFrame:
        """{H} latched at the last activation."""
        return self.tick.heading

    def set_task(self, task: TaskReference) -> None:
        """The SHS task reference (k*, n_S, d_hat, p*_pel) the SHS terms read from the next activation."""
        self.tick.task = task

    def hand_over(self) -> JointTargets | None:
        """The pose and gains the runner hands over at (`policies.controller.HandOver`)."""
        return JointTargets(q=self.spec.default_pose, kp=self.kp, kd=self.kd)

    def _warm_up(self) -> None:
        """Run every network once on the zero input: loads kernels, checks the outputs."""
        for n in self.networks:
            n.input[:] = 0.0
            n.session.run_with_iobinding(n.binding)
            if not np.all(np.isfinite(n.output)):
                raise PolicyOutputError(f"{n.path}: non-finite output on the zero observation")

    # -- Controller protocol -------------------------------------------------------------
    def reset(self, state: RobotState, context: ControllerContext) -> None:
        """Activation: latch {H}, zero the last actions, restart the histories and the clock.

        A working-side or control-period mismatch is raised by the next `step` (the runner
        turns it into a fault; the CLIs check both before the robot moves).
        """
        self._pending = None
        src = str(self.spec.path)
        if self.spec.needs_task and context.working_side != self.spec.spec.working_side:
            self._pending = ConfigError("the policy's working side differs from the runtime's", source=src,
                                        key="working_side", expected=context.working_side,
                                        found=self.spec.spec.working_side)
        if not math.isclose(context.control_dt, self.spec.control_dt, rel_tol=1e-6):
            self._pending = ConfigError("control period differs from the policy rate it was trained at", source=src,
                                        key=self.rate_key, expected=f"{1.0 / context.control_dt:g} Hz",
                                        found=self.spec.spec.control_hz)
        tick = self.tick
        tick.heading = self.wbkr.heading_from_imu(state.imu_quat)
        if self.spec.needs_task:
            # The working hand at activation, {H}: the target until a task command gives one.
            kt = np.zeros(K_T_SIZE)
            self.wbkr.measured(state.q, state.imu_quat, tick.heading, kt)
            tick.hand_target_H[:] = kt[k_part("r_w_hand")] + kt[k_part("s")]  # foot midpoint: the {H} origin
        tick.hand_force = 0.0
        for n in self.networks:
            n.action[:] = 0.0
        for i in self.inputs:
            i.reset()
        self._since_reset = 0
        self.q_target[:] = self.spec.default_pose

    def step(self, state: RobotState, command: TaskCommand | None) -> JointTargets:
        """One control tick; raises `PolicyOutputError` on a non-finite action."""
        if self._pending is not None:
            raise self._pending
        t0 = time.perf_counter_ns()
        tick = self.tick
        # Time since activation in control periods, as the policy was trained (episode steps x dt).
        tick.begin_tick(state, command, self._since_reset * self.spec.control_dt)
        self._since_reset += 1
        if command is None or command.p_hand_H is None:
            tick.hand_force = 0.0  # no task: stay where the hand is, no force
        for i in self.inputs:
            i.build(tick)
        t_obs = time.perf_counter_ns()
        self.timing["observation"].add((t_obs - t0) * 1e-9)
        outputs = []
        for n in self.networks:  # every network sees a_{t-1} of all (their actions update after)
            a = n.run()
            t1 = time.perf_counter_ns()
            self.timing[n.name].add((t1 - t_obs) * 1e-9)
            t_obs = t1
            if not math.isfinite(float(a.sum())):
                j = int(np.flatnonzero(~np.isfinite(a))[0])
                raise PolicyOutputError(
                    f"{n.path}: non-finite action for {self.desc.joint_names[n.net.action_idx[j]]} "
                    f"at policy tick {self.ticks}"
                )
            outputs.append(a)
        k = 0
        for n, a, buf in zip(self.networks, outputs, self._mapped, strict=True):
            n.action[:] = a
            m = len(a)
            np.minimum(self.action_min[k : k + m], a, out=self.action_min[k : k + m])
            np.maximum(self.action_max[k : k + m], a, out=self.action_max[k : k + m])
            k += m
            np.multiply(a, n.net.action_scale, out=buf)
            np.add(buf, n.net.action_offset, out=buf)
            self.q_target[n.net.action_idx] = buf
        self.ticks += 1
        self.timing["step"].add((time.perf_counter_ns() - t0) * 1e-9)
        return JointTargets(q=self.q_target, kp=self.kp, kd=self.kd)

    # -- diagnostics ----------------------------------------------------------------------
    def telemetry(self) -> dict[str, Any]:
        """Copies of the last built input(s) (before normalisation) and the actions (after
        clipping), for the telemetry `control` channel (`policies.controller.TelemetrySource`)."""
        obs = self.inputs[0].obs.copy() if len(self.inputs) == 1 else np.concatenate([i.obs for i in self.inputs])
        return {"observation": obs, "actions": np.concatenate([n.action for n in self.networks])}

    def report(self) -> dict[str, Any]:
        """Action ranges per joint (network order) and per-stage latency [us]."""
        seen = self.ticks > 0
        return {
            "ticks": self.ticks,
            "action_range": {
                n: [float(self.action_min[i]), float(self.action_max[i])] if seen else None
                for i, n in enumerate(self.action_names)
            },
            "latency_us": {k: v.summary_us() for k, v in self.timing.items()},
        }

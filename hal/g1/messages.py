# mypy: disable-error-code="type-arg,assignment,valid-type"
# (cyclonedds `types.array[T, n]` annotations are runtime IDL descriptors mypy cannot read.)
"""The unitree_hg low-level message types, and a fast codec for the two hot messages.

Two representations of the same messages:

- IDL types (`LowCmd_`, `LowState_`, ...) declared with `cyclonedds.idl`: they carry the wire type
  names (`unitree_hg.msg.dds_.LowCmd_`, ...) and the type information DDS discovery matches on.
  The structs are `@final` (plain XCDR1, no member headers), like the robot's.
- numpy structured dtypes in the C struct layout of the robot's firmware (`LOWCMD_DTYPE`, 1004
  bytes; `LOWSTATE_DTYPE`, 2092 bytes). The CRC is computed over this layout, and the runtime
  fills and reads these arrays directly.

`LOWCMD` and `LOWSTATE` (`Codec`) convert between the C layout and the CDR payload on the wire
with one byte gather (tens of microseconds), where the generic IDL serializer of the Python
binding costs about half a millisecond per LowState. The codec is pinned by tests against the
IDL serializer, so both produce the same bytes.
"""

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as t
from cyclonedds.idl.annotations import final
from numpy.typing import NDArray

NUM_MOTORS = 35
"""Motor slots in LowCmd_/LowState_ (29 used on the 29-DoF G1; slot 29 carries the arm_sdk weight)."""
REMOTE_BYTES = 40
TYPE_PREFIX = "unitree_hg.msg.dds_."


# -- IDL types (wire type names and discovery type information) --------------------------------
@final
@dataclass
class MotorCmd_(IdlStruct, typename=TYPE_PREFIX + "MotorCmd_"):
    """One motor's command: mode 1 enables the motor's PD law, 0 disables it."""

    mode: t.uint8 = 0
    q: t.float32 = 0.0
    """Position target [rad]."""
    dq: t.float32 = 0.0
    """Velocity target [rad/s]."""
    tau: t.float32 = 0.0
    """Feedforward torque [Nm]."""
    kp: t.float32 = 0.0
    """Stiffness [Nm/rad]."""
    kd: t.float32 = 0.0
    """Damping [Nm s/rad]."""
    reserve: t.uint32 = 0


@final
@dataclass
class LowCmd_(IdlStruct, typename=TYPE_PREFIX + "LowCmd_"):
    """PC -> robot on `rt/lowcmd` (and `rt/arm_sdk`)."""

    mode_pr: t.uint8 = 0
    """0 = PR (pitch/roll joint space for ankles and waist), 1 = AB (raw motors)."""
    mode_machine: t.uint8 = 0
    """Robot type, copied from LowState."""
    motor_cmd: t.array[MotorCmd_, NUM_MOTORS] = field(default_factory=lambda: [MotorCmd_() for _ in range(NUM_MOTORS)])
    reserve: t.array[t.uint32, 4] = field(default_factory=lambda: [0] * 4)
    crc: t.uint32 = 0


@final
@dataclass
class IMUState_(IdlStruct, typename=TYPE_PREFIX + "IMUState_"):
    """Pelvis IMU."""

    quaternion: t.array[t.float32, 4] = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    """Orientation (w, x, y, z)."""
    gyroscope: t.array[t.float32, 3] = field(default_factory=lambda: [0.0] * 3)
    """Angular velocity, body frame [rad/s]."""
    accelerometer: t.array[t.float32, 3] = field(default_factory=lambda: [0.0] * 3)
    """Specific force, body frame [m/s^2]."""
    rpy: t.array[t.float32, 3] = field(default_factory=lambda: [0.0] * 3)
    """Roll, pitch, yaw [rad]."""
    temperature: t.int16 = 0
    """[deg C]."""


@final
@dataclass
class MotorState_(IdlStruct, typename=TYPE_PREFIX + "MotorState_"):
    """One motor's state."""

    mode: t.uint8 = 0
    q: t.float32 = 0.0
    """Position [rad]."""
    dq: t.float32 = 0.0
    """Velocity [rad/s]."""
    ddq: t.float32 = 0.0
    """Acceleration [rad/s^2]."""
    tau_est: t.float32 = 0.0
    """Estimated torque [Nm]."""
    temperature: t.array[t.int16, 2] = field(default_factory=lambda: [0] * 2)
    """[casing, winding] [deg C] (Unitree's labels; verify on hardware)."""
    vol: t.float32 = 0.0
    """Supply voltage [V]."""
    sensor: t.array[t.uint32, 2] = field(default_factory=lambda: [0] * 2)
    motorstate: t.uint32 = 0
    """Error bits (0 = no error)."""
    reserve: t.array[t.uint32, 4] = field(default_factory=lambda: [0] * 4)


@final
@dataclass
class LowState_(IdlStruct, typename=TYPE_PREFIX + "LowState_"):
    """Robot -> PC on `rt/lowstate` (~500 Hz)."""

    version: t.array[t.uint32, 2] = field(default_factory=lambda: [0] * 2)
    mode_pr: t.uint8 = 0
    mode_machine: t.uint8 = 0
    """Robot type: 5 = 29-DoF rev 1.0, 6 = waist-locked, 4 = 23-DoF, 0 = simulator."""
    tick: t.uint32 = 0
    """Robot time [ms]."""
    imu_state: IMUState_ = field(default_factory=IMUState_)
    motor_state: t.array[MotorState_, NUM_MOTORS] = field(
        default_factory=lambda: [MotorState_() for _ in range(NUM_MOTORS)]
    )
    wireless_remote: t.array[t.uint8, REMOTE_BYTES] = field(default_factory=lambda: [0] * REMOTE_BYTES)
    reserve: t.array[t.uint32, 4] = field(default_factory=lambda: [0] * 4)
    crc: t.uint32 = 0


# -- C struct layout (what the CRC covers) ------------------------------------------------------
MOTOR_CMD_DTYPE = np.dtype(
    [("mode", "u1"), ("q", "<f4"), ("dq", "<f4"), ("tau", "<f4"), ("kp", "<f4"), ("kd", "<f4"), ("reserve", "<u4")],
    align=True,
)
LOWCMD_DTYPE = np.dtype(
    [
        ("mode_pr", "u1"),
        ("mode_machine", "u1"),
        ("motor_cmd", MOTOR_CMD_DTYPE, (NUM_MOTORS,)),
        ("reserve", "<u4", (4,)),
        ("crc", "<u4"),
    ],
    align=True,
)
IMU_DTYPE = np.dtype(
    [
        ("quaternion", "<f4", (4,)),
        ("gyroscope", "<f4", (3,)),
        ("accelerometer", "<f4", (3,)),
        ("rpy", "<f4", (3,)),
        ("temperature", "<i2"),
    ],
    align=True,
)
MOTOR_STATE_DTYPE = np.dtype(
    [
        ("mode", "u1"),
        ("q", "<f4"),
        ("dq", "<f4"),
        ("ddq", "<f4"),
        ("tau_est", "<f4"),
        ("temperature", "<i2", (2,)),
        ("vol", "<f4"),
        ("sensor", "<u4", (2,)),
        ("motorstate", "<u4"),
        ("reserve", "<u4", (4,)),
    ],
    align=True,
)
LOWSTATE_DTYPE = np.dtype(
    [
        ("version", "<u4", (2,)),
        ("mode_pr", "u1"),
        ("mode_machine", "u1"),
        ("tick", "<u4"),
        ("imu_state", IMU_DTYPE),
        ("motor_state", MOTOR_STATE_DTYPE, (NUM_MOTORS,)),
        ("wireless_remote", "u1", (REMOTE_BYTES,)),
        ("reserve", "<u4", (4,)),
        ("crc", "<u4"),
    ],
    align=True,
)

CDR_LE = b"\x00\x01\x00\x00"
"""Encapsulation header written: plain CDR (XCDR1), little endian."""
_ACCEPTED_HEADERS = (b"\x00\x01", b"\x00\x07")
"""Little-endian XCDR1 and plain XCDR2: identical layouts for these types (no 8-byte members)."""


def _leaves(dtype: np.dtype, base: int = 0) -> Iterator[tuple[int, int]]:
    """(offset, size) of every primitive element of `dtype`, in declaration order."""
    if dtype.names is None:
        if dtype.subdtype is not None:
            sub, shape = dtype.subdtype
            for i in range(int(np.prod(shape))):
                yield from _leaves(sub, base + i * sub.itemsize)
        else:
            yield base, dtype.itemsize
        return
    for name in dtype.names:
        sub_dtype, offset = dtype.fields[name][:2]  # type: ignore[index]
        yield from _leaves(sub_dtype, base + offset)


class Codec:
    """Converts one message between its C layout (numpy structured scalar) and its CDR payload.

    Args:
        dtype: the C-layout dtype (`LOWCMD_DTYPE` or `LOWSTATE_DTYPE`).
    """

    def __init__(self, dtype: np.dtype) -> None:
        self.dtype = dtype
        self.c_size = dtype.itemsize
        c_pos: list[int] = []
        cdr_pos: list[int] = []
        cursor = 0
        for offset, size in _leaves(dtype):
            cursor = (cursor + size - 1) // size * size  # CDR aligns each primitive to its size
            c_pos.extend(range(offset, offset + size))
            cdr_pos.extend(range(cursor, cursor + size))
            cursor += size
        self.cdr_size = (cursor + 3) // 4 * 4
        """Payload bytes after the 4-byte encapsulation header."""
        self._c_pos = np.array(c_pos, dtype=np.intp)
        self._cdr_pos = np.array(cdr_pos, dtype=np.intp)
        # Gather for encoding: every CDR byte from a C byte; padding from an appended zero byte.
        gather = np.full(self.cdr_size, self.c_size, dtype=np.intp)
        gather[self._cdr_pos] = self._c_pos
        self._gather = gather
        self._scratch = np.zeros(self.c_size + 1, dtype=np.uint8)

    def zeros(self) -> np.void:
        """A zeroed message in the C layout (a writable structured scalar view)."""
        return np.zeros(1, dtype=self.dtype)[0]

    def to_c_bytes(self, msg: np.void | NDArray) -> bytes:
        return np.asarray(msg).tobytes()

    def encode(self, msg: np.void | NDArray) -> bytes:
        """C-layout message -> serialized sample (header + CDR payload). Not thread-safe."""
        s = self._scratch
        s[: self.c_size] = np.frombuffer(np.asarray(msg).tobytes(), dtype=np.uint8)
        return CDR_LE + s[self._gather].tobytes()

    def decode_c(self, data: bytes) -> NDArray[np.uint8]:
        """Serialized sample -> the message's C-layout bytes (uint8 array, padding zeroed).

        Raises:
            ValueError: wrong size or an encapsulation other than little-endian plain CDR.
        """
        if len(data) < 4 + self.cdr_size or data[:2] not in _ACCEPTED_HEADERS:
            raise ValueError(
                f"not a serialized {self.c_size}-byte message: {len(data)} bytes "
                f"(expected {4 + self.cdr_size}), header {data[:4].hex()}"
            )
        cdr = np.frombuffer(data, dtype=np.uint8, count=self.cdr_size, offset=4)
        out = np.zeros(self.c_size, dtype=np.uint8)
        out[self._c_pos] = cdr[self._cdr_pos]
        return out

    def decode(self, data: bytes) -> np.void:
        """Serialized sample -> C-layout message (structured scalar)."""
        return self.decode_c(data).view(self.dtype)[0]


LOWCMD = Codec(LOWCMD_DTYPE)
LOWSTATE = Codec(LOWSTATE_DTYPE)


# -- conversions to and from the IDL objects (tests, tools; not on the hot path) ----------------
def _fill(obj: object, value: np.void) -> None:
    """Copy a structured scalar into an IDL object, field by field."""
    for name in value.dtype.names or ():
        v = value[name]
        cur = getattr(obj, name)
        if isinstance(cur, IdlStruct):
            _fill(cur, v)
        elif isinstance(cur, list) and cur and isinstance(cur[0], IdlStruct):
            for o, vi in zip(cur, v, strict=True):
                _fill(o, vi)
        elif np.asarray(v).ndim and v.dtype == np.uint8:
            setattr(obj, name, np.asarray(v).tobytes())  # as the IDL deserializer gives uint8 arrays
        elif np.asarray(v).ndim:
            setattr(obj, name, [x.item() for x in np.asarray(v)])
        else:
            setattr(obj, name, np.asarray(v).item())


def _gather(obj: object, out: np.void) -> None:
    for name in out.dtype.names or ():
        cur = getattr(obj, name)
        if isinstance(cur, IdlStruct):
            _gather(cur, out[name])
        elif isinstance(cur, list) and cur and isinstance(cur[0], IdlStruct):
            for i, o in enumerate(cur):
                _gather(o, out[name][i])
        elif isinstance(cur, bytes):
            out[name] = np.frombuffer(cur, dtype=np.uint8)
        else:
            out[name] = cur


def to_idl(msg: np.void) -> LowCmd_ | LowState_:
    """C-layout message -> the IDL object (LowCmd_ or LowState_)."""
    obj: LowCmd_ | LowState_ = LowCmd_() if msg.dtype == LOWCMD_DTYPE else LowState_()
    _fill(obj, msg)
    return obj


def from_idl(obj: LowCmd_ | LowState_) -> np.void:
    """IDL object -> C-layout message."""
    out = (LOWCMD if isinstance(obj, LowCmd_) else LOWSTATE).zeros()
    _gather(obj, out)
    return out

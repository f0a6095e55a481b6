"""Where a few of mjData's fields sit in the C struct, for the compiled cycle (sim/kernels.py).

The compiled cycle reads, after each mj_step2, what the bindings read as `data.ne`, `data.nf` and
`data.efc_force` (the friction rows' forces, in the arena: the pointer changes per step), and after
the cycle `data.warning[i].number`. Their byte offsets in `mjData` are found here on a probe MjData
(no header parsing): each candidate offset near an array the bindings expose (`energy`,
`solver_fwdinv`) is written with a sentinel, kept only when the bindings then read that sentinel,
and restored. None when a field is not found exactly once (the plant then keeps the bindings' path).
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

_PROBE_XML = """<mujoco><worldbody><body><joint type="hinge" frictionloss="0.1"/>
<geom size="0.1" mass="1"/></body></worldbody></mujoco>"""

_SENTINEL = 0x5A17C0DE


@dataclass(frozen=True)
class DataLayout:
    """Byte offsets in `mjData` (valid for every MjData of this libmujoco)."""

    ne: int  # int
    nf: int  # int
    efc_force: int  # mjtNum*
    warning_number: int  # int: warning[0].number
    warning_stride: int  # sizeof(mjWarningStat)
    n_warnings: int


def _int_offset(base: int, offsets: range, read: Callable[[], int]) -> int | None:
    """The one offset in `offsets` whose int32, set to a sentinel, `read` returns (else None)."""
    hits = []
    for off in offsets:
        cell = ctypes.c_int32.from_address(base + off)
        old = cell.value
        cell.value = _SENTINEL
        try:
            if read() == _SENTINEL:
                hits.append(off)
        finally:
            cell.value = old
    return hits[0] if len(hits) == 1 else None


def _pointer_offset(data: mujoco.MjData, base: int, offsets: range) -> int | None:
    """The one offset in `offsets` holding `data.efc_force`'s pointer, checked by pointing it at
    another buffer and reading it back through the bindings (then restored)."""
    current = int(data.efc_force.ctypes.data)
    other = np.zeros(max(int(data.nefc), 1))
    hits = []
    for off in offsets:
        cell = ctypes.c_uint64.from_address(base + off)
        if cell.value != current:
            continue
        cell.value = other.ctypes.data
        try:
            if int(data.efc_force.ctypes.data) == other.ctypes.data:
                hits.append(off)
        finally:
            cell.value = current
    return hits[0] if len(hits) == 1 else None


@functools.cache
def data_layout() -> DataLayout | None:
    """The offsets, found once per process (None if any is ambiguous or missing)."""
    model = mujoco.MjModel.from_xml_string(_PROBE_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    if data.nf != 1 or data.nefc != 1:
        return None
    base = int(data._address)
    energy = int(data.energy.ctypes.data) - base
    fwdinv = int(data.solver_fwdinv.ctypes.data) - base
    header = range(max(energy - 512, 0), energy, 4)  # the int sizes before time, energy
    ne = _int_offset(base, header, lambda: int(data.ne))
    nf = _int_offset(base, header, lambda: int(data.nf))
    warnings = data.warning
    stats = range(fwdinv + 16, min(fwdinv + 16 + 4096, energy), 4)
    w0 = _int_offset(base, stats, lambda: int(warnings[0].number))
    w1 = _int_offset(base, stats, lambda: int(warnings[1].number)) if len(warnings) > 1 else None
    efc = _pointer_offset(data, base, range(energy + 16, energy + 16 + 8 * 1024, 8))
    if ne is None or nf is None or w0 is None or w1 is None or efc is None:
        return None
    return DataLayout(ne, nf, efc, w0, w1 - w0, len(warnings))

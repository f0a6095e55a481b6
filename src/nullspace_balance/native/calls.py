# mypy: disable-error-code="attr-defined,call-overload,call-arg"
"""numba intrinsics that call C functions by address (`native.mujoco_c()`), and arrays at addresses.

`c_call(fn, args)` calls `void fn(...)` with the tuple `args`: every int64 / uint64 entry is passed
as a pointer (an `mjModel*`, `mjData*` or `array.ctypes.data`), every int32 entry as a C int. Imported
only by kernel modules (it imports numba). The caller keeps every pointed-to object alive.
"""

from __future__ import annotations

from typing import Any

import numba
from llvmlite import ir
from numba import types
from numba.extending import intrinsic


@intrinsic
def c_call(typingctx: Any, fn: Any, args: Any) -> Any:
    """void fn(args...): int64 / uint64 entries as void*, int32 entries as int."""
    if not isinstance(fn, types.Integer) or not isinstance(args, types.BaseTuple):
        return None
    kinds = []
    for t in args:
        if t in (types.int64, types.uint64):
            kinds.append("p")
        elif t == types.int32:
            kinds.append("i")
        else:
            return None
    sig = types.void(fn, args)

    def codegen(context: Any, builder: Any, signature: Any, llargs: Any) -> Any:
        fn_address, packed = llargs
        void_p = ir.IntType(8).as_pointer()
        arg_types = [void_p if k == "p" else ir.IntType(32) for k in kinds]
        values = []
        for i, k in enumerate(kinds):
            v = builder.extract_value(packed, i)
            values.append(builder.inttoptr(v, void_p) if k == "p" else v)
        fn_type = ir.FunctionType(ir.VoidType(), arg_types)
        fn_ptr = builder.inttoptr(fn_address, fn_type.as_pointer())
        builder.call(fn_ptr, values)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _void_pointer(typingctx: Any, address: Any) -> Any:
    if not isinstance(address, types.Integer):
        return None

    def codegen(context: Any, builder: Any, signature: Any, llargs: Any) -> Any:
        return builder.inttoptr(llargs[0], ir.IntType(8).as_pointer())

    return types.voidptr(address), codegen


@numba.njit(cache=True, inline="always")
def float_array(address: int, n: int) -> Any:
    """The n float64 values at `address` as an array (a view; no copy)."""
    return numba.carray(_void_pointer(address), (n,), numba.float64)


@numba.njit(cache=True, inline="always")
def float_matrix(address: int, rows: int, cols: int) -> Any:
    """rows x cols float64 values (row-major) at `address` as an array (a view; no copy)."""
    return numba.carray(_void_pointer(address), (rows, cols), numba.float64)

# mypy: disable-error-code="attr-defined,call-overload,call-arg"
"""numba intrinsics that call C functions by address (`native.mujoco_c()`), and arrays at addresses.

`c_call(fn, args)` calls `void fn(...)` with the tuple `args`: every int64 / uint64 entry is passed
as a pointer (an `mjModel*`, `mjData*` or `array.ctypes.data`), every int32 entry as a C int, every
float64 as a double; `c_call_double` the same for a function that returns a double. Imported
only by kernel modules (it imports numba). The caller keeps every pointed-to object alive.
"""

from __future__ import annotations

from typing import Any

import numba
from llvmlite import ir
from numba import types
from numba.extending import intrinsic


def _argument_kinds(args: Any) -> list[str] | None:
    """'p' (pointer) for int64 / uint64 entries, 'i' (int) for int32, 'd' (double) for float64."""
    kinds = []
    for t in args:
        if t in (types.int64, types.uint64):
            kinds.append("p")
        elif t == types.int32:
            kinds.append("i")
        elif t == types.float64:
            kinds.append("d")
        else:
            return None
    return kinds


def _call_codegen(kinds: list[str], returns_double: bool) -> Any:
    """The LLVM code of a call through a function address with arguments of `kinds`."""

    def codegen(context: Any, builder: Any, signature: Any, llargs: Any) -> Any:
        fn_address, packed = llargs
        void_p = ir.IntType(8).as_pointer()
        lltypes = {"p": void_p, "i": ir.IntType(32), "d": ir.DoubleType()}
        values = []
        for i, k in enumerate(kinds):
            v = builder.extract_value(packed, i)
            values.append(builder.inttoptr(v, void_p) if k == "p" else v)
        result = ir.DoubleType() if returns_double else ir.VoidType()
        fn_type = ir.FunctionType(result, [lltypes[k] for k in kinds])
        fn_ptr = builder.inttoptr(fn_address, fn_type.as_pointer())
        value = builder.call(fn_ptr, values)
        return value if returns_double else context.get_dummy_value()

    return codegen


@intrinsic
def c_call(typingctx: Any, fn: Any, args: Any) -> Any:
    """void fn(args...): int64 / uint64 entries as void*, int32 as int, float64 as double."""
    if not isinstance(fn, types.Integer) or not isinstance(args, types.BaseTuple):
        return None
    kinds = _argument_kinds(args)
    if kinds is None:
        return None
    return types.void(fn, args), _call_codegen(kinds, returns_double=False)


@intrinsic
def c_call_double(typingctx: Any, fn: Any, args: Any) -> Any:
    """double fn(args...), the arguments as for `c_call` (e.g. mj_geomDistance)."""
    if not isinstance(fn, types.Integer) or not isinstance(args, types.BaseTuple):
        return None
    kinds = _argument_kinds(args)
    if kinds is None:
        return None
    return types.float64(fn, args), _call_codegen(kinds, returns_double=True)


@intrinsic
def void_pointer(typingctx: Any, address: Any) -> Any:
    """The integer `address` as a void* (for numba.carray and C calls)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context: Any, builder: Any, signature: Any, llargs: Any) -> Any:
        return builder.inttoptr(llargs[0], ir.IntType(8).as_pointer())

    return types.voidptr(address), codegen


@numba.njit(cache=True, inline="always")
def float_array(address: int, n: int) -> Any:
    """The n float64 values at `address` as an array (a view; no copy)."""
    return numba.carray(void_pointer(address), (n,), numba.float64)


@numba.njit(cache=True, inline="always")
def float_matrix(address: int, rows: int, cols: int) -> Any:
    """rows x cols float64 values (row-major) at `address` as an array (a view; no copy)."""
    return numba.carray(void_pointer(address), (rows, cols), numba.float64)

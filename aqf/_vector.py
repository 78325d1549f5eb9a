"""A float64 SIMD vector for numba kernels: LLVM ``<W x double>``, lane-wise IEEE arithmetic.

numba vectorises nothing by itself in the lockstep filter (its loops over lanes touch many
arrays whose aliasing LLVM cannot rule out, docs/performance.md), so the lockstep kernel
(:mod:`aqf._lockstep`) spells the vector out: a value of type :data:`VEC` holds one double
per lane and every operation on it is one LLVM vector instruction, ``fadd``/``fsub``/
``fmul``/``fdiv``/``fneg``/``fcmp``/``select`` without fast-math flags. Each lane therefore
gets exactly the IEEE operation its scalar code performs (no contraction into FMA, no
reassociation), so the lane's results are those of the scalar code bit for bit. With
:data:`WIDTH` 4 each instruction is one AVX2 ``ymm`` instruction (``vmulpd``, ``vaddpd``,
``vdivpd``, ``vblendvpd``).

The values live in float64 arrays whose last axis is the lane axis of length :data:`WIDTH`
(C order); :func:`vload` / :func:`vstore` move slot ``i`` (elements ``i*W .. i*W+W-1`` of
the flattened array) to and from a vector.
"""

from __future__ import annotations

import operator

from llvmlite import ir
from numba import types
from numba.extending import intrinsic, models, overload, register_model

__all__ = ["WIDTH", "VEC", "vload", "vstore", "vsplat", "vwhere_positive", "vwhere_number", "vwhere_finite"]

#: Lanes per vector: one AVX2 register (8 lanes, two registers or one AVX-512 register,
#: measured no faster per lane: docs/performance.md).
WIDTH = 4

_DOUBLE = ir.DoubleType()


class _F64Vector(types.Type):
    def __init__(self, width: int):
        self.width = width
        super().__init__(name=f"f64x{width}")


#: The numba type of a vector of :data:`WIDTH` doubles.
VEC = _F64Vector(WIDTH)


@register_model(_F64Vector)
class _F64VectorModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, ir.VectorType(_DOUBLE, fe_type.width))


def _llvm_vector(width: int) -> ir.VectorType:
    return ir.VectorType(_DOUBLE, width)


def _slot_pointer(context, builder, array_type, array, index, index_type):
    ary = context.make_array(array_type)(context, builder, array)
    i = context.cast(builder, index, index_type, types.intp)
    offset = builder.mul(i, ir.Constant(i.type, WIDTH))
    return builder.bitcast(builder.gep(ary.data, [offset]), _llvm_vector(WIDTH).as_pointer())


def _is_f64_c_array(t) -> bool:
    return isinstance(t, types.Array) and t.dtype == types.float64 and t.layout == "C"


@intrinsic
def vload(typingctx, array, index):
    """The vector of slot ``index`` of a C-order float64 array whose last axis has WIDTH."""
    if not (_is_f64_c_array(array) and isinstance(index, types.Integer)):
        return None

    def codegen(context, builder, sig, args):
        ptr = _slot_pointer(context, builder, sig.args[0], args[0], args[1], sig.args[1])
        return builder.load(ptr, align=8)

    return VEC(array, index), codegen


@intrinsic
def vstore(typingctx, array, index, value):
    """Store ``value`` into slot ``index`` of ``array`` (see :func:`vload`)."""
    if not (_is_f64_c_array(array) and isinstance(index, types.Integer) and value == VEC):
        return None

    def codegen(context, builder, sig, args):
        ptr = _slot_pointer(context, builder, sig.args[0], args[0], args[1], sig.args[1])
        builder.store(args[2], ptr, align=8)
        return context.get_dummy_value()

    return types.none(array, index, value), codegen


@intrinsic
def vsplat(typingctx, x):
    """The vector with ``x`` in every lane."""
    if not isinstance(x, types.Float):
        return None

    def codegen(context, builder, sig, args):
        v = context.cast(builder, args[0], sig.args[0], types.float64)
        out = ir.Constant(_llvm_vector(WIDTH), ir.Undefined)
        for i in range(WIDTH):
            out = builder.insert_element(out, v, ir.Constant(ir.IntType(32), i))
        return out

    return VEC(x), codegen


def _binary(op_name):
    @intrinsic
    def op(typingctx, a, b):
        if not (a == VEC and b == VEC):
            return None

        def codegen(context, builder, sig, args):
            return getattr(builder, op_name)(args[0], args[1])

        return VEC(a, b), codegen

    return op


_vadd, _vsub, _vmul, _vdiv = (_binary(name) for name in ("fadd", "fsub", "fmul", "fdiv"))


@intrinsic
def _vneg(typingctx, a):
    if a != VEC:
        return None

    def codegen(context, builder, sig, args):
        return builder.fneg(args[0])

    return VEC(a), codegen


def _overload_binary(operator_function, implementation):
    @overload(operator_function)
    def _ov(a, b):
        if a == VEC and b == VEC:
            return lambda a, b: implementation(a, b)
        return None


for _op, _impl in ((operator.add, _vadd), (operator.sub, _vsub), (operator.mul, _vmul), (operator.truediv, _vdiv)):
    _overload_binary(_op, _impl)


@overload(operator.neg)
def _ov_neg(a):
    if a == VEC:
        return lambda a: _vneg(a)
    return None


def _where(mask, doc):
    """The intrinsic ``where(c, x, y)``: lane-wise x where ``mask(builder, c)`` holds, else y."""

    @intrinsic
    def where(typingctx, c, x, y):
        if not (c == VEC and x == VEC and y == VEC):
            return None

        def codegen(context, builder, sig, args):
            return builder.select(mask(builder, args[0]), args[1], args[2])

        return VEC(c, x, y), codegen

    where.__doc__ = doc
    return where


def _positive(builder, c):
    return builder.fcmp_ordered(">", c, ir.Constant(_llvm_vector(WIDTH), [0.0] * WIDTH))


def _number(builder, c):
    return builder.fcmp_ordered("ord", c, c)


def _finite(builder, c):
    diff = builder.fsub(c, c)  # NaN exactly where c is infinite or NaN
    return builder.fcmp_ordered("ord", diff, diff)


vwhere_positive = _where(_positive, "Lane-wise ``x if c > 0 else y`` (NaN in c selects y, as ``c > 0.0`` is false).")
vwhere_number = _where(_number, "Lane-wise ``x if c is not NaN else y``.")
vwhere_finite = _where(_finite, "Lane-wise ``x if c is finite else y``.")

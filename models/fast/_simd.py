"""One explicit-SIMD primitive for the MLP's lane layout, written as LLVM IR (numba intrinsic).

``lane_row4/8(w, o, nin, src, dst)``: dst[o, :] <- sum_{i < nin} w[o, i] src[i, :] for
C-contiguous float64 w (rows, >= nin), src (>= nin, LB) and dst (rows, LB), LB = 4 or 8 lanes;
``lane_scale4/8(h, o, g)``: h[o, :] *= g.

Why IR: numba compiles with LLVM's SLP vectoriser off (numba #8705), and the loop vectoriser
only vectorises the innermost loop, so written in Python the LB accumulators of a row stay
scalar (or LLVM vectorises the reduction over i with strided loads and shuffles).  Here they
are LB / 4 vector registers of <4 x double>, each input a broadcast and one fused multiply-add
a register: ~3x the Python loop's speed on a 16 x 16 x 8 product.  The lanes never mix, so
each lane is exactly the sum that a scalar loop in the order i = 0, 1, ... would give (with
fused multiply-adds).
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

_F64 = ir.DoubleType()
_V4 = ir.VectorType(_F64, 4)


def _data(context, builder, ty, value):
    ary = context.make_array(ty)(context, builder, value)
    return ary.data, cgutils.unpack_tuple(builder, ary.shape)


def _row_codegen(nvec):
    """The codegen of a row of LB = 4 nvec lanes."""
    def codegen(context, builder, sig, args):
        wty, _, _, sty, dty = sig.args
        w, o, nin, src, dst = args
        wp, wshape = _data(context, builder, wty, w)
        sp, sshape = _data(context, builder, sty, src)
        dp, dshape = _data(context, builder, dty, dst)
        zero = ir.Constant(_V4, [0.0] * 4)
        accs = [cgutils.alloca_once_value(builder, zero) for _ in range(nvec)]  # -> registers
        fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_V4, [_V4] * 3),
                                             "llvm.fma.v4f64")
        wrow = builder.gep(wp, [builder.mul(o, wshape[1])])
        with cgutils.for_range(builder, nin) as loop:
            i = loop.index
            wv = builder.load(builder.gep(wrow, [i]))
            bc = builder.insert_element(ir.Constant(_V4, ir.Undefined), wv, _I32(0))
            bc = builder.shuffle_vector(bc, ir.Constant(_V4, ir.Undefined),
                                        ir.Constant(ir.VectorType(ir.IntType(32), 4), [0] * 4))
            srow = builder.gep(sp, [builder.mul(i, sshape[1])])
            for h, acc in enumerate(accs):
                sv = builder.load(_vec_at(builder, srow, h), align=8)
                builder.store(builder.call(fma, [bc, sv, builder.load(acc)]), acc)
        drow = builder.gep(dp, [builder.mul(o, dshape[1])])
        for h, acc in enumerate(accs):
            builder.store(builder.load(acc), _vec_at(builder, drow, h), align=8)
        return context.get_dummy_value()
    return codegen


def _scale_codegen(nvec):
    """The codegen of h[o, :LB] *= g, LB = 4 nvec."""
    def codegen(context, builder, sig, args):
        h, o, g = args
        hp, hshape = _data(context, builder, sig.args[0], h)
        bc = builder.insert_element(ir.Constant(_V4, ir.Undefined), g, _I32(0))
        bc = builder.shuffle_vector(bc, ir.Constant(_V4, ir.Undefined),
                                    ir.Constant(ir.VectorType(ir.IntType(32), 4), [0] * 4))
        row = builder.gep(hp, [builder.mul(o, hshape[1])])
        for j in range(nvec):
            vp = _vec_at(builder, row, j)
            builder.store(builder.fmul(bc, builder.load(vp, align=8)), vp, align=8)
        return context.get_dummy_value()
    return codegen


def _I32(v):
    return ir.Constant(ir.IntType(32), v)


def _vec_at(builder, row, h):
    """The h-th <4 x double> of a row of doubles."""
    return builder.bitcast(builder.gep(row, [ir.Constant(ir.IntType(64), 4 * h)]),
                           _V4.as_pointer())


def _signature(w, src, dst):
    if not all(isinstance(a, types.Array) and a.ndim == 2 and a.layout == "C"
               and a.dtype == types.float64 for a in (w, src, dst)):
        return None
    return types.void(w, types.intp, types.intp, src, dst)


@intrinsic
def lane_row4(typingctx, w, o, nin, src, dst):
    """dst[o, :4] <- w[o, :nin] @ src[:nin, :4] (module docstring; no checks of the shapes)."""
    return _signature(w, src, dst), _row_codegen(1)


@intrinsic
def lane_row8(typingctx, w, o, nin, src, dst):
    """dst[o, :8] <- w[o, :nin] @ src[:nin, :8] (module docstring; no checks of the shapes)."""
    return _signature(w, src, dst), _row_codegen(2)


def _scale_signature(h, g):
    if not (isinstance(h, types.Array) and h.ndim == 2 and h.layout == "C"
            and h.dtype == types.float64 and g == types.float64):
        return None
    return types.void(h, types.intp, types.float64)


@intrinsic
def lane_scale4(typingctx, h, o, g):
    """h[o, :4] *= g."""
    return _scale_signature(h, g), _scale_codegen(1)


@intrinsic
def lane_scale8(typingctx, h, o, g):
    """h[o, :8] *= g."""
    return _scale_signature(h, g), _scale_codegen(2)

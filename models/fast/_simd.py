"""The kernel's primitives written as LLVM IR (numba intrinsics): the MLP's register tiles, its
vectorised tanh and activation (``tanh8``, ``activate8``), and ``borrowed`` (an array without
its reference count).

``tile(wt, nin, o0, src, l0, lg, nv, dst)``: for the lanes l0 <= l < l0 + lg and the output
units o0 <= o < o0 + 8 nv,

    dst[l, o] <- sum_{i < nin} src[l, i] wt[i, o]

for C-contiguous float64 wt (>= nin, units), src (lanes, >= nin) and dst (lanes, units); nv is
1, 2 or 4 (8, 16 or 32 units) and lg 1 to 8, a pair of ``SHAPES`` (those that fit this CPU's
registers: ``tile_shapes``).  Other values do nothing.

Why IR: numba compiles with LLVM's SLP vectoriser off (numba #8705), and the loop vectoriser
only vectorises the innermost loop, so written in Python the accumulators of a tile stay
scalar or round-trip through memory.  Here they are registers of VEC doubles, lg x (8 nv / VEC)
of them, each weight row a vector load shared by the lg lanes, each src element a broadcast,
one fused multiply-add a register: about 50 GFLOP/s (0.12 us) on a 32 x 32 layer of 3 lanes
with AVX-512, 2.5x the previous kernel's row-at-a-time products over 4 padded lanes.

The tile fits the CPU that numba compiles for (``VEC``, ``tile_shapes``): its accumulators,
one lane's weights and a broadcast in registers.  With AVX-512 (32 registers of 8 doubles) a
tile is up to 32 units x 4 lanes or 16 units x 8; with AVX2 (16 of 4) up to 16 units x 2 lanes
or 8 units x 6.  The AVX-512 tiles on an AVX2 machine spill their accumulators to the stack:
a 32 x 32 layer took about 2x as long and a whole query 1.1x (docs/performance.md, "The tile
on AVX2").  The terms are added in the order i = 0, 1, ..., so every element is exactly the
sum that a scalar loop with fused multiply-adds would give.
"""

from __future__ import annotations

import math

from llvmlite import ir
from numba import types
from numba.core import cgutils, codegen, config
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array


def target_vector_doubles() -> int:
    """Doubles in one SIMD register of the CPU numba compiles for (its host, or
    $NUMBA_CPU_FEATURES): 8 with AVX-512, else 4 (AVX2; narrower ones split the vectors)."""
    features = config.CPU_FEATURES
    if features is None:
        features = codegen.get_host_cpu_features()
    return 8 if "+avx512f" in features.split(",") else 4


VEC = target_vector_doubles()
_F64 = ir.DoubleType()
_V = ir.VectorType(_F64, 8)  # tanh and the activation: 8 units (two registers on AVX2)
_VT = ir.VectorType(_F64, VEC)  # a tile's register
_I64 = ir.IntType(64)
_I32 = ir.IntType(32)


def tile_shapes(vec: int) -> list[tuple[int, int]]:
    """The (nv, lg) tiles of 8 nv units x lg lanes that stay in registers with ``vec`` doubles a
    register: lg accumulators a lane of 8 nv / vec registers each, one lane's weights and one
    broadcast (of 32 registers with AVX-512, 16 with AVX2), and at most 16 accumulators (the
    largest measured with AVX-512)."""
    registers = 32 if vec == 8 else 16
    shapes = []
    for nv in (1, 2, 4):
        per_lane = nv * 8 // vec
        shapes += [(nv, lg) for lg in range(1, 9)
                   if lg * per_lane + per_lane + 1 <= registers and lg * per_lane <= 16]
    return shapes


SHAPES = tile_shapes(VEC)
LANES_PER_TILE = tuple(max((lg for v, lg in SHAPES if v == nv), default=0) for nv in (1, 2, 4))


def _data(context, builder, ty, value):
    ary = context.make_array(ty)(context, builder, value)
    return ary.data, cgutils.unpack_tuple(builder, ary.shape)


def _broadcast(builder, x):
    v = builder.insert_element(ir.Constant(_VT, ir.Undefined), x, ir.Constant(_I32, 0))
    return builder.shuffle_vector(v, ir.Constant(_VT, ir.Undefined),
                                  ir.Constant(ir.VectorType(_I32, VEC), [0] * VEC))


def _vec_at(builder, row, h):
    """The h-th tile register (VEC doubles) of a row of doubles."""
    return builder.bitcast(builder.gep(row, [ir.Constant(_I64, VEC * h)]), _VT.as_pointer())


def _emit_tile(builder, fma, w, s, d, nin, o0, l0, nv, lg, accs):
    """One (nv, lg) tile; w, s, d: (data pointer, row stride) of wt, src, dst."""
    regs = nv * 8 // VEC  # registers a lane
    for lane in accs[:lg]:
        for acc in lane[:regs]:
            builder.store(ir.Constant(_VT, [0.0] * VEC), acc)
    srows = [builder.gep(s[0], [builder.mul(builder.add(l0, ir.Constant(_I64, k)), s[1])])
             for k in range(lg)]
    with cgutils.for_range(builder, nin) as loop:
        i = loop.index
        wrow = builder.gep(w[0], [builder.add(builder.mul(i, w[1]), o0)])
        wv = [builder.load(_vec_at(builder, wrow, h), align=8) for h in range(regs)]
        for k in range(lg):
            x = _broadcast(builder, builder.load(builder.gep(srows[k], [i])))
            for h in range(regs):
                acc = accs[k][h]
                builder.store(builder.call(fma, [x, wv[h], builder.load(acc)]), acc)
    for k in range(lg):
        drow = builder.gep(d[0], [builder.add(builder.mul(builder.add(l0, ir.Constant(_I64, k)),
                                                          d[1]), o0)])
        for h in range(regs):
            builder.store(builder.load(accs[k][h]), _vec_at(builder, drow, h), align=8)


def _tile_codegen(context, builder, sig, args):
    wty, _, _, sty, _, _, _, dty = sig.args
    wt, nin, o0, src, l0, lg, nv, dst = args
    wp, wsh = _data(context, builder, wty, wt)
    sp, ssh = _data(context, builder, sty, src)
    dp, dsh = _data(context, builder, dty, dst)
    fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_VT, [_VT] * 3),
                                         f"llvm.fma.v{VEC}f64")
    accs = [[cgutils.alloca_once(builder, _VT) for _ in range(32 // VEC)] for _ in range(8)]
    end = builder.append_basic_block("tile.end")
    switch = builder.switch(builder.add(builder.mul(nv, ir.Constant(_I64, 16)), lg), end)
    for nvc, lgc in SHAPES:
        case = builder.append_basic_block(f"tile.{nvc}x{lgc}")
        switch.add_case(ir.Constant(_I64, 16 * nvc + lgc), case)
        builder.position_at_end(case)
        _emit_tile(builder, fma, (wp, wsh[1]), (sp, ssh[1]), (dp, dsh[1]), nin, o0, l0, nvc,
                   lgc, accs)
        builder.branch(end)
    builder.position_at_end(end)
    return context.get_dummy_value()


@intrinsic
def tile(typingctx, wt, nin, o0, src, l0, lg, nv, dst):
    """dst[l0:l0+lg, o0:o0+8nv] <- src[l0:l0+lg, :nin] @ wt[:nin, o0:o0+8nv] (module
    docstring; no checks of the shapes)."""
    if not all(isinstance(a, types.Array) and a.ndim == 2 and a.layout == "C"
               and a.dtype == types.float64 for a in (wt, src, dst)):
        return None
    return types.void(wt, types.intp, types.intp, src, types.intp, types.intp, types.intp,
                      dst), _tile_codegen


# --- tanh and the activation of a lane block -----------------------------------------------------
LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01  # fdlibm's split of ln 2: LN2_HI * k is exact for k < 2^11
LN2_LO = 1.90821492927058770002e-10
SHIFTER = 6755399441055744.0  # 1.5 * 2^52: x + SHIFTER rounds x to an integer in the low bits
_EXP_TAYLOR = [1.0 / math.factorial(j) for j in range(14)]  # e^r to r^13


def _const(v):
    return ir.Constant(_V, [v] * 8)


def _emit_tanh(builder, fma, x):
    """tanh of a <8 x double> (``_mlp_kernels.tanh_into`` gives the maths and its error).

    k = round(y log2 e) with the shifter: two adds instead of two integer conversions, and
    k's bits are the low bits of the shifted sum.  (Estrin's scheme for e^r, four dependent
    levels instead of Horner's thirteen, measured 2-3% faster per MLP and raised the largest
    error from 2.2e-16 to 3.0e-16: not kept.)"""
    ax = builder.call(cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(_V, [_V]), "llvm.fabs.v8f64"), [x])
    y = builder.fmul(ax, _const(2.0))
    y = builder.select(builder.fcmp_ordered("<", y, _const(40.0)), y, _const(40.0))
    shifted = builder.call(fma, [y, _const(LOG2E), _const(SHIFTER)])
    kf = builder.fsub(shifted, _const(SHIFTER))
    r = builder.call(fma, [builder.fneg(kf), _const(LN2_HI), y])
    r = builder.call(fma, [builder.fneg(kf), _const(LN2_LO), r])
    p = _const(_EXP_TAYLOR[13])
    for c in _EXP_TAYLOR[12::-1]:  # Horner, r^13 down to 1
        p = builder.call(fma, [p, r, _const(c)])
    vi64 = ir.VectorType(_I64, 8)
    bits = builder.shl(builder.add(builder.bitcast(shifted, vi64),
                                   ir.Constant(vi64, [1023] * 8)),
                       ir.Constant(vi64, [52] * 8))  # the low bits of shifted are k
    scale = builder.bitcast(bits, _V)  # 2^k
    t = builder.fsub(_const(1.0), builder.fdiv(_const(2.0),
                                               builder.call(fma, [p, scale, _const(1.0)])))
    return builder.select(builder.fcmp_ordered(">=", x, _const(0.0)), t, builder.fneg(t))


def _fma(builder):
    return cgutils.get_or_insert_function(builder.module, ir.FunctionType(_V, [_V] * 3),
                                          "llvm.fma.v8f64")


def _tanh8_codegen(context, builder, sig, args):
    x, i, out = args
    xp, _ = _data(context, builder, sig.args[0], x)
    op, _ = _data(context, builder, sig.args[2], out)
    v = builder.load(builder.bitcast(builder.gep(xp, [i]), _V.as_pointer()), align=8)
    t = _emit_tanh(builder, _fma(builder), v)
    builder.store(t, builder.bitcast(builder.gep(op, [i]), _V.as_pointer()), align=8)
    return context.get_dummy_value()


@intrinsic
def tanh8(typingctx, x, i, out):
    """out[i:i+8] <- tanh(x[i:i+8]) for C-contiguous float64 vectors (no checks)."""
    if not all(isinstance(a, types.Array) and a.ndim == 1 and a.layout == "C"
               and a.dtype == types.float64 for a in (x, out)):
        return None
    return types.void(x, types.intp, out), _tanh8_codegen


def _activate8_codegen(context, builder, sig, args):
    h, o, r0, nl = args
    hp, hsh = _data(context, builder, sig.args[0], h)
    p0 = builder.bitcast(builder.gep(hp, [builder.add(builder.mul(r0, hsh[1]), o)]),
                         _V.as_pointer())
    t = _emit_tanh(builder, _fma(builder), builder.load(p0, align=8))
    builder.store(t, p0, align=8)
    g = builder.fsub(_const(1.0), builder.fmul(t, t))  # tanh' = 1 - tanh^2
    with cgutils.for_range(builder, builder.sub(nl, ir.Constant(_I64, 1))) as loop:
        row = builder.add(r0, builder.add(loop.index, ir.Constant(_I64, 1)))
        pk = builder.bitcast(builder.gep(hp, [builder.add(builder.mul(row, hsh[1]), o)]),
                             _V.as_pointer())
        builder.store(builder.fmul(builder.load(pk, align=8), g), pk, align=8)
    return context.get_dummy_value()


@intrinsic
def activate8(typingctx, h, o, r0, nl):
    """h[r0, o:o+8] <- tanh(h[r0, o:o+8]) and h[r0+1:r0+nl, o:o+8] *= 1 - tanh^2 (one
    evaluation's value lane and its direction lanes in ``_mlp_kernels``), h C-contiguous
    float64 (lanes, units)."""
    if not (isinstance(h, types.Array) and h.ndim == 2 and h.layout == "C"
            and h.dtype == types.float64):
        return None
    return types.void(h, types.intp, types.intp, types.intp), _activate8_codegen


# --- arrays without a reference count ---------------------------------------------------------
def _borrowed_codegen(context, builder, sig, args):
    src = context.make_array(sig.args[0])(context, builder, args[0])
    out = context.make_array(sig.return_type)(context, builder)
    populate_array(out, data=src.data, shape=src.shape, strides=src.strides,
                   itemsize=src.itemsize, meminfo=None)
    return out._getvalue()


@intrinsic
def borrowed(typingctx, a):
    """The array a without its memory owner: the same data, shape and strides, no meminfo.

    Why: numba increments and decrements an array's reference count (an atomic operation,
    ~20 cycles) wherever a view or an argument changes hands, some 40 times in one chart step
    of the kernel: about a third of a query.  Views of a borrowed array carry no owner either,
    and NRT skips them.  Valid while the caller holds a (the kernel's arguments: for the whole
    call)."""
    if not isinstance(a, types.Array):
        return None
    return a(a), _borrowed_codegen

"""``fma(a, b, c)`` = a·b + c with one rounding, for numba-compiled kernels (LLVM's ``llvm.fma``).

Written out, not left to the compiler: with fastmath "contract" LLVM fuses products and sums where it
sees fit, and the same loop compiled in two places (the one-thread step's C callback and another
step path) fused differently, so their results differed in the last bits. An explicit fma is the same
correctly rounded operation everywhere: one instruction on a CPU with FMA, the C library's ``fma`` on
one without.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def fma(typingctx, a, b, c):
    """a·b + c, rounded once (float64)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(d, [d, d, d]), "llvm.fma.f64")
        return builder.call(fn, args)

    return sig, codegen

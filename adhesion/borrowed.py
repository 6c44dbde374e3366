"""Arrays borrowed for the length of a compiled call, without numba's reference counting.

Every time a compiled function takes an array out of a tuple, makes a row of it or passes it
on, numba counts a reference to its memory up and down again, and each count is an atomic
operation. A filter step moved about 750 of them (the work arrays of its named tuples taken
apart and passed on, the rows of its sigma points): a sixth of the estimator service's time
under perf, a quarter of the filter's (benchmarks/bench_worker.py). An array whose memory
record is null is not counted (numba's NRT_incref tests for it first), so a batch loop that
borrows its arguments at its start works on them uncounted.

Safe where the borrowed arrays are neither kept, returned nor handed to Python (printed,
boxed) past the call: their memory belongs to the caller's own (counted) arrays, which live at
least as long as the call. Only a kernel's arguments are borrowed, never its own allocations.
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload


def _uncounted(context, builder, ty, value):
    """``value`` of numba type ``ty`` with every array in it (through nested tuples) carrying a
    null memory record and no parent object."""
    if isinstance(ty, types.Array):
        ary = context.make_array(ty)(context, builder, value=value)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    if isinstance(ty, types.BaseTuple):
        for i, member in enumerate(ty.types):
            inner = _uncounted(context, builder, member, builder.extract_value(value, i))
            value = builder.insert_value(value, inner, i)
        return value
    return value


def borrowed(tree):
    """The same arrays (or tuple of arrays and numbers, nested) with their reference counting
    off, for use within the calling compiled function only; in Python, ``tree`` itself (a
    kernel's pure-Python form, its ``py_func``, runs as it reads)."""
    return tree


@intrinsic
def _borrowed(typingctx, tree):
    def codegen(context, builder, signature, args):
        return _uncounted(context, builder, signature.args[0], args[0])

    return tree(tree), codegen


# not inline="always": inlined into a kernel, numba lost the stores through a 2-D array of a
# borrowed tuple inside loops (a filter's block never held its samples; tests/test_borrowed.py)
@overload(borrowed)
def _borrowed_compiled(tree):
    return lambda tree: _borrowed(tree)

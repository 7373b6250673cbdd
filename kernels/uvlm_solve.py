"""The dense solve of the vortex lattice (kernels/uvlm.py step 4): Gaussian elimination with partial pivoting of each
instance's K x K influence system, one thread per instance (solve_dense, the CPU's) or column by column with threads
over rows and instances (lu_pivot, lu_eliminate, lu_back_substitute, lu_finish, the CUDA solve).  Built into the UVLM
module by kernels/uvlm.py (uvlm(S)); host side warpmoth/core/uvlm.py VortexLattice.launch_solve."""

import types

import warp as wp

FLAG_SINGULAR = 1  # a zero or non-finite pivot / solution in this instance (re-exported by kernels/uvlm.py)


def dense_solve_kernels(S, MOD, mat_index):
    """The solve kernels of scalar type S in the Warp module MOD; mat_index(b, r, c, K, B, inter) is the matrix
    layout function of kernels/uvlm.py (instance-major or interleaved)."""
    zero = S(0.0)

    @wp.func
    def partial_pivot(A: wp.array(dtype=S), rhs: wp.array2d(dtype=S), b: int, col: int, K: int, B: int,
                      inter: int) -> int:
        """Partial pivoting of column col of instance b: swap the row of the largest |A[r, col]|, r >= col, into row
        col (columns >= col and rhs); 1 (and nothing swapped) when that pivot is zero or not finite, else 0."""
        piv = col
        amax = wp.abs(A[mat_index(b, col, col, K, B, inter)])
        for r in range(col + 1, K):
            a = wp.abs(A[mat_index(b, r, col, K, B, inter)])
            if a > amax:
                amax = a
                piv = r
        if not (amax > zero) or not wp.isfinite(amax):
            return 1
        if piv != col:
            for cc in range(col, K):
                i0 = mat_index(b, col, cc, K, B, inter)
                i1 = mat_index(b, piv, cc, K, B, inter)
                t = A[i0]
                A[i0] = A[i1]
                A[i1] = t
            t = rhs[b, col]
            rhs[b, col] = rhs[b, piv]
            rhs[b, piv] = t
        return 0

    @wp.func
    def eliminate_row(A: wp.array(dtype=S), rhs: wp.array2d(dtype=S), b: int, col: int, r: int, K: int, B: int,
                      inter: int):
        """Row r > col of instance b minus f = A[r, col] / A[col, col] times the pivot row (columns > col, rhs)."""
        inv = S(1.0) / A[mat_index(b, col, col, K, B, inter)]
        f = A[mat_index(b, r, col, K, B, inter)] * inv
        if f != zero:
            for cc in range(col + 1, K):
                i1 = mat_index(b, r, cc, K, B, inter)
                A[i1] = A[i1] - f * A[mat_index(b, col, cc, K, B, inter)]
            rhs[b, r] = rhs[b, r] - f * rhs[b, col]

    @wp.kernel(module=MOD)
    def solve_dense(A: wp.array(dtype=S), rhs: wp.array2d(dtype=S), K: int, B: int, inter: int,
                    gamma: wp.array2d(dtype=S), flag: wp.array(dtype=int)):
        """gamma[b] = A(b)^-1 rhs[b] by Gaussian elimination with partial pivoting, one thread per instance; A and
        rhs are scratch (overwritten by the factors).  A zero or non-finite pivot flags the instance and zeroes its
        gamma."""
        b = wp.tid()
        bad = int(0)
        for col in range(K):
            bad = partial_pivot(A, rhs, b, col, K, B, inter)
            if bad != 0:
                break
            for r in range(col + 1, K):
                eliminate_row(A, rhs, b, col, r, K, B, inter)
        if bad == 0:
            for q in range(K):
                r = K - 1 - q
                s = rhs[b, r]
                for cc in range(r + 1, K):
                    s = s - A[mat_index(b, r, cc, K, B, inter)] * gamma[b, cc]
                x = s / A[mat_index(b, r, r, K, B, inter)]
                if not wp.isfinite(x):
                    bad = 1
                gamma[b, r] = x
        if bad != 0:
            flag[b] = flag[b] | FLAG_SINGULAR
            for r in range(K):
                gamma[b, r] = zero

    # --- the same elimination with parallelism inside an instance (the CUDA solve): one launch per pivot column,
    # threads over (row, instance); the host launches lu_pivot + lu_eliminate for col = 0..K-1, lu_back_substitute
    # for col = K-1..0, then lu_finish (warpmoth/core/uvlm.py VortexLattice._launch_columns, graph-captured on CUDA).
    # The pivoting and the row update are solve_dense's own functions (tests/kernels/test_uvlm.py compares them).
    @wp.kernel(module=MOD)
    def lu_pivot(A: wp.array(dtype=S), rhs: wp.array2d(dtype=S), col: int, K: int, B: int, inter: int,
                 bad: wp.array(dtype=int)):
        """partial_pivot of column col of instance b (one thread per instance); a failed pivot marks it bad."""
        b = wp.tid()
        if bad[b] != 0:
            return
        if partial_pivot(A, rhs, b, col, K, B, inter) != 0:
            bad[b] = 1

    @wp.kernel(module=MOD)
    def lu_eliminate(A: wp.array(dtype=S), rhs: wp.array2d(dtype=S), col: int, K: int, B: int, inter: int,
                     bad: wp.array(dtype=int)):
        """eliminate_row for row r > col of instance b (thread (r, b): rows are independent once the pivot row is
        fixed)."""
        r, b = wp.tid()
        if r <= col or bad[b] != 0:
            return
        eliminate_row(A, rhs, b, col, r, K, B, inter)

    @wp.kernel(module=MOD)
    def lu_back_substitute(A: wp.array(dtype=S), rhs: wp.array2d(dtype=S), col: int, K: int, B: int, inter: int,
                           bad: wp.array(dtype=int), x: wp.array2d(dtype=S)):
        """Back substitution, column-oriented: x[col] = rhs[col] / U[col, col] (final: the columns > col are done),
        then rhs[r] -= U[r, col] x[col] for the rows r < col (thread (r, b))."""
        r, b = wp.tid()
        if r > col or bad[b] != 0:
            return
        xc = rhs[b, col] / A[mat_index(b, col, col, K, B, inter)]
        if r == col:
            x[b, col] = xc
        else:
            rhs[b, r] = rhs[b, r] - A[mat_index(b, r, col, K, B, inter)] * xc

    @wp.kernel(module=MOD)
    def lu_finish(x: wp.array2d(dtype=S), K: int, bad: wp.array(dtype=int), gamma: wp.array2d(dtype=S),
                  flag: wp.array(dtype=int)):
        """gamma[b] = x[b], or zero with FLAG_SINGULAR when the elimination failed or x is not finite (solve_dense's
        rule)."""
        b = wp.tid()
        fail = bad[b]
        if fail == 0:
            for r in range(K):
                if not wp.isfinite(x[b, r]):
                    fail = 1
        for r in range(K):
            if fail != 0:
                gamma[b, r] = zero
            else:
                gamma[b, r] = x[b, r]
        if fail != 0:
            flag[b] = flag[b] | FLAG_SINGULAR

    return types.SimpleNamespace(solve_dense=solve_dense, lu_pivot=lu_pivot, lu_eliminate=lu_eliminate,
                                 lu_back_substitute=lu_back_substitute, lu_finish=lu_finish)

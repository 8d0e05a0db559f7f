"""Many box-constrained QPs with one Hessian, solved together.

``minimize ½ xᵀ H x + f_bᵀ x  subject to  lb_b ≤ x ≤ ub_b``  for b = 1..B.

A primal-dual active-set method (Hintermüller, Ito & Kunisch, SIAM J. Optim. 13(3),
2002), vectorized over the batch: each iteration fixes the variables it predicts
active at their bounds and solves for the free ones. Problems whose free set is
the same share one factorization, so a fleet in which most local problems have the
same active pattern (typically: none) costs little more than one matrix product;
many distinct patterns go through one batched LAPACK solve. Only problems whose
active sets still change are iterated again. The method stops when no active set
changes; the KKT conditions then hold exactly (up to the linear solves), so the
result is the optimum an active-set solver such as DAQP finds. Problems not
converged after ``max_iter`` iterations are handed to DAQP one by one.

If ``H`` is block diagonal up to a permutation (a planar double integrator with
diagonal weights: x and y decouple), each block is solved as its own smaller
batch. Work is split over ``threads`` threads (NumPy's LAPACK releases the GIL).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from flotilla.solvers.base import QP, Array, SolveStatus, make_solver

Bool = NDArray[np.bool_]


@dataclass(frozen=True)
class BatchSolution:
    """Solutions of a batch.

    Parameters
    ----------
    x : ndarray, shape (B, n)
    iterations : int
        Largest number of active-set iterations any problem needed.
    fallbacks : int
        Problems solved one by one by DAQP because the batch iteration had not converged.
    status : ndarray of object, shape (B,)
        A :class:`SolveStatus` per problem.
    time : float
        Wall time, s.
    """

    x: Array
    iterations: int
    fallbacks: int
    status: NDArray[np.object_]
    time: float


class _Block:
    """PDAS on one diagonal block of the Hessian."""

    def __init__(self, H: Array, max_iter: int, cache_size: int, group_limit: int) -> None:
        self.H = np.ascontiguousarray(H)
        self.n = H.shape[0]
        self.max_iter = max_iter
        self.group_limit = group_limit
        self._cache: OrderedDict[bytes, Array] = OrderedDict()
        self._cache_size = cache_size
        self._w = (1 << np.arange(self.n, dtype=np.int64)) if self.n <= 62 else None

    def _inverse(self, free: Bool) -> Array:
        key = free.tobytes()
        cached = self._cache.get(key)
        if cached is not None:
            self._cache.move_to_end(key)
            return cached
        idx = np.flatnonzero(free)
        inv: Array = np.asarray(np.linalg.inv(self.H[np.ix_(idx, idx)]), dtype=np.float64)
        self._cache[key] = inv
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return inv

    def solve_fixed(self, f: Array, fixed: Bool, xfix: Array) -> Array:
        """Minimize over the free variables with the fixed ones at ``xfix``."""
        n = self.n
        x = np.where(fixed, xfix, 0.0)
        free = ~fixed
        if not free.any():
            return x
        rhs = -(f + x @ self.H)  # H symmetric; x is zero on the free variables
        if self._w is not None:
            uniq, inverse = np.unique(free.astype(np.int64) @ self._w, return_inverse=True)
        else:
            uniq, inverse = np.unique(np.packbits(free, axis=1), axis=0, return_inverse=True)
        if len(uniq) > self.group_limit:
            M = np.where(free[:, :, None] & free[:, None, :], self.H[None, :, :], 0.0)
            M[:, np.arange(n), np.arange(n)] += fixed
            sol = np.linalg.solve(M, np.where(free, rhs, 0.0)[..., None])[..., 0]
            return np.where(free, sol, x)
        if len(uniq) == 1:
            idx = np.flatnonzero(free[0])
            x[:, idx] = rhs[:, idx] @ self._inverse(free[0]).T
            return x
        for g in range(len(uniq)):
            members = np.flatnonzero(inverse == g)
            fr = free[members[0]]
            idx = np.flatnonzero(fr)
            if idx.size:
                x[np.ix_(members, idx)] = rhs[np.ix_(members, idx)] @ self._inverse(fr).T
        return x

    def solve(
        self, f: Array, lb: Array, ub: Array, up: Bool | None, lo: Bool | None
    ) -> tuple[Array, Bool, int]:
        """PDAS over the batch; returns (x, converged, iterations)."""
        B, n = f.shape
        if up is None or lo is None:
            x0 = self.solve_fixed(f, np.zeros((B, n), dtype=bool), np.zeros((B, n)))
            up, lo = x0 > ub, x0 < lb
        else:
            up = up & np.isfinite(ub)
            lo = lo & np.isfinite(lb) & ~up
        x = np.zeros((B, n))
        converged = np.zeros(B, dtype=bool)
        work = np.arange(B)
        iters = 0
        for it in range(1, self.max_iter + 1):
            iters = it
            fw, lbw, ubw, upw, low = f[work], lb[work], ub[work], up[work], lo[work]
            fixed = upw | low
            xw = self.solve_fixed(fw, fixed, np.where(upw, ubw, np.where(low, lbw, 0.0)))
            mu = -(xw @ self.H + fw)  # H x + f + mu = 0, mu = mu_up - mu_lo
            mu[~fixed] = 0.0
            new_up = (mu + (xw - ubw)) > 0.0
            new_lo = ((mu + (xw - lbw)) < 0.0) & ~new_up
            same = np.all((new_up == upw) & (new_lo == low), axis=1)
            x[work] = xw
            converged[work[same]] = True
            keep = ~same
            if not keep.any():
                break
            up[work[keep]] = new_up[keep]
            lo[work[keep]] = new_lo[keep]
            work = work[keep]
        return x, converged, iters


class BatchedBoxQP:
    """Solve ``B`` box-constrained QPs sharing the Hessian ``H``.

    Parameters
    ----------
    H : ndarray, shape (n, n)
        Symmetric positive definite.
    max_iter : int
        Active-set iterations before the DAQP fallback.
    cache_size : int
        Factorizations of free sets kept between calls (per diagonal block).
    group_limit : int
        Above this many distinct free sets in one iteration, solve all masked systems in
        one batched LAPACK call instead of one matrix product per free set.
    threads : int
        Threads to split the batch over.
    min_chunk : int
        Smallest batch worth a thread of its own.
    """

    def __init__(
        self,
        H: Array,
        max_iter: int = 30,
        cache_size: int = 256,
        group_limit: int = 24,
        threads: int = 2,
        min_chunk: int = 512,
    ) -> None:
        self.H = np.ascontiguousarray(H, float)
        self.n = self.H.shape[0]
        ncomp, labels = connected_components(np.abs(self.H) > 0, directed=False)
        self.blocks = [np.flatnonzero(labels == k) for k in range(ncomp)]
        self._solvers = [
            _Block(self.H[np.ix_(b, b)], max_iter, cache_size, group_limit) for b in self.blocks
        ]
        self.threads = max(1, threads)
        self.min_chunk = min_chunk
        self._pool: ThreadPoolExecutor | None = None

    def _tasks(self, B: int) -> list[tuple[int, slice]]:
        chunks = (
            max(1, min(self.threads, B // self.min_chunk)) if len(self.blocks) < self.threads else 1
        )
        bounds = np.linspace(0, B, chunks + 1).astype(int)
        return [
            (k, slice(bounds[c], bounds[c + 1]))
            for k in range(len(self.blocks))
            for c in range(chunks)
        ]

    def solve(
        self,
        f: Array,
        lb: Array,
        ub: Array,
        warm_upper: Bool | None = None,
        warm_lower: Bool | None = None,
    ) -> BatchSolution:
        """Solve the batch.

        Parameters
        ----------
        f : ndarray, shape (B, n)
        lb, ub : ndarray, shape (B, n)
            Bounds (``±inf`` allowed).
        warm_upper, warm_lower : ndarray of bool, shape (B, n), optional
            Initial guesses of the variables at their upper / lower bounds.
        """
        t0 = time.perf_counter()
        B, n = f.shape
        x = np.zeros((B, n))
        converged = np.ones(B, dtype=bool)
        tasks = self._tasks(B)

        def run(task: tuple[int, slice]) -> tuple[int, slice, Array, Bool, int]:
            k, rows = task
            idx = self.blocks[k]
            up = None if warm_upper is None else warm_upper[rows][:, idx]
            lo = None if warm_lower is None else warm_lower[rows][:, idx]
            xb, conv, it = self._solvers[k].solve(
                f[rows][:, idx], lb[rows][:, idx], ub[rows][:, idx], up, lo
            )
            return k, rows, xb, conv, it

        if len(tasks) > 1 and self.threads > 1:  # (one thread: no pool to hand the tasks to)
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads)
            results = list(self._pool.map(run, tasks))
        else:
            results = [run(t) for t in tasks]
        iters = 0
        for k, rows, xb, conv, it in results:
            x[rows, self.blocks[k]] = xb
            converged[rows] &= conv
            iters = max(iters, it)
        status = np.full(B, SolveStatus.OPTIMAL, dtype=object)
        bad = np.flatnonzero(~converged)
        for b in bad:
            solver = make_solver("daqp")
            solver.setup(QP(self.H, f[b].copy(), lb[b].copy(), ub[b].copy()))
            sol = solver.solve()
            status[b] = sol.status
            x[b] = sol.x
        return BatchSolution(x, iters, len(bad), status, time.perf_counter() - t0)

    def close(self) -> None:
        """Stop the worker threads."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    @staticmethod
    def active_sets(x: Array, lb: Array, ub: Array, tol: float = 1e-9) -> tuple[Bool, Bool]:
        """Which variables of a solution sit at their upper and lower bounds."""
        at_up = x >= ub - tol
        return at_up, (x <= lb + tol) & ~at_up

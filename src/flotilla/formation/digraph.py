"""Directed graphs over agents plus a target node, and their Laplacians.

The convention is Ren's: ``a_ij = 1`` when agent ``i`` receives information from
(measures) ``j``, so ``L = Δ − A`` has the in-degrees on its diagonal. The target is
node ``n + 1``: it listens to nobody (its row of ``L`` is zero). A *directed spanning
tree rooted at the target* exists when every agent is reached from the target by
following edges in the direction information flows.

With ``b_i = a_i,target``, the agents' errors ``e_i = q_i − c − k_i`` obey
``ė = −(L̃ ⊗ I₂) e`` under the attractive law, where ``L̃ = diag(Σ_j a_ij + b_i) − A``
(the *grounded* Laplacian: the agents' block of ``L``). ``L̃`` is a nonsingular
M-matrix (every eigenvalue has a positive real part) exactly when the spanning tree
exists (Ren & Beard; El Kamel et al.'s Theorem 4.1).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: The id of the target node in neighbour lists.
TARGET = "target"


@dataclass(frozen=True)
class TargetDigraph:
    """Who listens to whom among ``n`` agents and a target.

    Parameters
    ----------
    agents : tuple of str
        Agent ids, in state order (``"target"`` is reserved).
    in_neighbors : mapping of str to sequence of str
        ``in_neighbors[i]``: the agents (or :data:`TARGET`) whose positions agent ``i``
        uses, i.e. every ``j`` with ``a_ij = 1``. Agents missing from the mapping
        listen to nobody.

    Raises
    ------
    ValueError
        On an unknown id, a self-loop, a repeated neighbour or an agent called ``"target"``.

    Examples
    --------
    >>> g = TargetDigraph(("1", "2"), {"1": ["target"], "2": ["1"]})
    >>> g.has_spanning_tree, g.grounded_laplacian().tolist()
    (True, [[1.0, 0.0], [-1.0, 1.0]])
    >>> TargetDigraph(("1", "2"), {"1": ["2"], "2": ["1"]}).unreached()
    ('1', '2')
    """

    agents: tuple[str, ...]
    in_neighbors: Mapping[str, Sequence[str]]

    def __post_init__(self) -> None:
        known = set(self.agents)
        if len(known) != len(self.agents):
            raise ValueError("agent ids are not unique")
        if TARGET in known:
            raise ValueError(f"{TARGET!r} is the target node, not an agent id")
        for i, nbrs in self.in_neighbors.items():
            if i not in known:
                raise ValueError(f"agent {i!r} does not exist")
            if len(set(nbrs)) != len(nbrs):
                raise ValueError(f"agent {i!r} lists a neighbour twice")
            for j in nbrs:
                if j == i:
                    raise ValueError(f"agent {i!r} listens to itself")
                if j != TARGET and j not in known:
                    raise ValueError(f"neighbour {j!r} of agent {i!r} does not exist")

    @property
    def n(self) -> int:
        """Number of agents."""
        return len(self.agents)

    def neighbors_of(self, agent: str) -> tuple[str, ...]:
        """The agents (not the target) whose positions ``agent`` uses."""
        return tuple(j for j in self.in_neighbors.get(agent, ()) if j != TARGET)

    def listens_to_target(self, agent: str) -> bool:
        """Whether ``a_i,target = 1``."""
        return TARGET in self.in_neighbors.get(agent, ())

    def adjacency(self) -> tuple[Array, Array]:
        """``(A, b)``: agent-to-agent adjacency (n, n) and target column (n,), entries 0 or 1."""
        index = {v: k for k, v in enumerate(self.agents)}
        A = np.zeros((self.n, self.n))
        b = np.zeros(self.n)
        for i, nbrs in self.in_neighbors.items():
            for j in nbrs:
                if j == TARGET:
                    b[index[i]] = 1.0
                else:
                    A[index[i], index[j]] = 1.0
        return A, b

    def laplacian(self) -> Array:
        """The full Laplacian ``L = Δ − A`` over agents and target, shape (n+1, n+1).

        The last row (the target's) is zero: the target listens to nobody.
        """
        A, b = self.adjacency()
        full = np.zeros((self.n + 1, self.n + 1))
        full[: self.n, : self.n] = A
        full[: self.n, self.n] = b
        return np.diag(full.sum(axis=1)) - full

    def grounded_laplacian(self) -> Array:
        """``L̃ = diag(Σ_j a_ij + b_i) − A``, shape (n, n): the agents' block of :meth:`laplacian`."""
        return self.laplacian()[: self.n, : self.n]

    def unreached(self) -> tuple[str, ...]:
        """Agents with no directed path from the target (empty iff the spanning tree exists)."""
        reached = {TARGET}
        changed = True
        while changed:
            changed = False
            for i in self.agents:
                if i not in reached and any(j in reached for j in self.in_neighbors.get(i, ())):
                    reached.add(i)
                    changed = True
        return tuple(i for i in self.agents if i not in reached)

    @property
    def has_spanning_tree(self) -> bool:
        """Whether a directed spanning tree rooted at the target exists."""
        return not self.unreached()


def lyapunov_weights(M: Array) -> Array:
    """Positive weights ``p`` with ``diag(p) M + Mᵀ diag(p)`` positive definite.

    ``V = ½ Σ_i p_i ‖e_i‖²`` is then a Lyapunov function of ``ė = −(M ⊗ I) e``. When the
    symmetric part of ``M`` is already positive definite (undirected graphs, chains,
    small stars) the weights are all 1: the paper's ``V = ½‖q̄ − k‖²``. Otherwise (a
    directed graph in which some agent is listened to by many) the paper's ``V`` can
    rise, and the M-matrix weights ``p_i = y_i / x_i`` with ``x = M⁻¹ 1``, ``y = M⁻ᵀ 1``
    are used: ``S = PM + MᵀP`` is a symmetric Z-matrix with ``S x = P(Mx) + Mᵀy > 0``
    for ``x > 0``, hence positive definite.

    Parameters
    ----------
    M : ndarray, shape (n, n)
        A nonsingular M-matrix (the grounded Laplacian of a graph with a spanning tree).

    Returns
    -------
    ndarray, shape (n,)
        Weights normalised so that the largest is 1 (all ones in the symmetric case).

    Raises
    ------
    ValueError
        If ``M`` is not a nonsingular M-matrix.
    """
    M = np.asarray(M, float)
    sym = 0.5 * (M + M.T)
    if np.linalg.eigvalsh(sym).min() > 1e-12:
        return np.ones(M.shape[0])
    try:
        x = np.linalg.solve(M, np.ones(M.shape[0]))
        y = np.linalg.solve(M.T, np.ones(M.shape[0]))
    except np.linalg.LinAlgError:
        raise ValueError("the matrix is singular (no spanning tree rooted at the target)") from None
    if x.min() <= 0 or y.min() <= 0:
        raise ValueError("the matrix is not a nonsingular M-matrix")
    p = y / x
    return p / p.max()


def decay_rate(M: Array, p: Array) -> float:
    """Guaranteed exponential decay rate of ``V = ½ Σ p_i ‖e_i‖²``, 1/s.

    Along ``ė = −(M ⊗ I) e + r`` with ``r_i ⊥ e_i`` (the regulation term),
    ``V̇ = −eᵀ (PM ⊗ I) e ≤ −½ λ_min(PM + MᵀP) ‖e‖² ≤ −(λ_min(PM + MᵀP) / p_max) V``, so
    ``V(t) ≤ V(0) exp(−μ t)`` with the returned ``μ``, whatever the obstacles do.

    Parameters
    ----------
    M : ndarray, shape (n, n)
    p : ndarray, shape (n,)
        From :func:`lyapunov_weights`.
    """
    P = np.diag(p)
    lam = float(np.linalg.eigvalsh(P @ M + M.T @ P).min())
    return lam / float(np.max(p))

"""Inter-vehicle and obstacle keep-out for the QP families, as linear rows of the local problem.

Every vehicle sends, with its assumed control, the positions it predicts for itself
(:class:`PredictedControl`). At an update a vehicle ``i``:

1. finds the neighbours whose current predicted position lies within the sensing
   radius (a :class:`scipy.spatial.cKDTree` query, nearest ``max_neighbors`` only), so
   the size of its problem stays bounded as the fleet grows;
2. for each such neighbour ``j`` and predicted step ``k = 1..N`` writes the separating
   plane of the two predictions: with ``n = (p̄_i,k − p̂_j,k)/g`` (``p̄_i`` its own
   previous prediction, ``p̂_j`` the neighbour's, ``g`` their distance) the half-plane
   ``nᵀ p_i,k ≥ nᵀ p̂_j,k + (g + D)/2`` (Luis & Schoellig's linearization about the
   communicated predictions). Vehicle ``j`` writes the same plane with ``−n``: if both
   hold, ``‖p_i,k − p_j,k‖ ≥ nᵀ(p_i,k − p_j,k) ≥ D``. ``D = r_i + r_j + margin``;
3. for each obstacle (circle or axis-aligned box) within the sensing radius writes the
   half-plane tangent at the point of the obstacle closest to ``p̄_i,k``;
4. solves its QP with the rows *soft* (one slack per row with the exact ℓ1 penalty
   ``ρ Σ s``, so the local problem always has a solution, and for ``ρ`` above the
   largest multiplier it is the hard solution whenever the hard problem is feasible),
   *hard* (an infeasible problem falls back to the assumed control), or *exact* (the
   keep-out of the nearest neighbours on the first steps as the ∞-norm disjunction of
   the Fukushima family, with binaries on the same backends).

``mode = "corridor"`` (the default where it applies) writes other rows in step 2: Park & Kim's
linear safe corridors, hard rows on the segments of plans that end at rest, which the shifted
previous plan always satisfies (:mod:`flotilla.control.keepout.corridors`); the deadlock rules
are in :mod:`flotilla.control.keepout.subgoals`.

Buffered Voronoi cells
----------------------
With ``planes = "voronoi"`` step 2 writes instead, for every step, the face of the buffered
Voronoi cell of the *current* positions (Zhou, Wang, Bandyopadhyay & Schwager, RA-L 2017):
``nᵀ p_i,k ≥ nᵀ (p_i + p̂_j)/2 + D/2`` with ``n = (p_i − p̂_j)/‖p_i − p̂_j‖`` (``p̂_j`` the
neighbour's communicated position at the update, its prediction's row 0). The buffer
``r_s = D/2`` is half the keep-out; ``j`` writes the same plane with ``−n``, so the two cells
are disjoint and ``D`` apart. The predictions only decide which rows the plan can reach (and
which neighbours are nearest to a conflict). With ``between_samples`` the buffer is
``(D + ⅛ a_max δ²)/2``: the plane is the same on every step and a half-plane is convex, so
the chord between two samples needs no margin, only the bend of the path.

Safe between samples
--------------------
The rows hold at the samples ``t + k δ``. Between two samples the relative position
``r(τ)`` of two double integrators is the chord between ``r_k`` and ``r_{k+1}`` plus
``½ a τ(τ − δ)``: a chord between two points at least ``D_s`` from the origin stays
``√(D_s² − Δ²/4)`` away (``Δ = ‖r_{k+1} − r_k‖``), and the curvature term is at most
``⅛ ‖a‖ δ²``. With ``between_samples`` the rows use
``D_s = √((D + ⅛ a_max δ²)² + Δ²/4)``, ``a_max = 2 √d u_max`` (relative) and ``Δ`` from
the predictions, so the keep-out holds at every time, not only at the samples, as
long as the executed plan stays near the predictions (the compatibility constraint).
Obstacles use the same bound with the inflated circle radius, or the corner radius
``r_i + margin`` of an inflated box.
"""

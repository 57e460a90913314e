"""Output-feedback distributed predictive control (DPC) of a partitioned LTI system, spec chapter 3.

Off-line, `DpcDesign.build` computes every gain, weight and set of the chapter; on-line,
`DpcController` runs one `DpcAgent` per subsystem. Agents share nothing but the messages of the
algorithm, which cross a counting `Channel`.

The algorithm, for every subsystem i at every sample t (spec section 3.3):

    given the estimate x̄_t^[i] and the reference pieces x̃_[t:t+N−1]^[j], j ∈ N_i ∪ 𝓗_i ∪ {i}:
    1. solve the i-DPC problem (3.10)–(3.15) for x̂_{t/t} and û_[t:t+N−1]/t;
    2. apply u_t^[i] = û_{t/t} + K_i (x̄_t − x̂_{t/t})                         (3.16);
    3. append x̃_{t+N}^[i] = x̂_{t+N/t} to the own reference                    (3.17);
    4. send x̃_{t+N}^[i] to every subsystem that has i as a neighbour (N_j ∪ 𝓗_j), and x̄_t^[i]
       to those that have i as a dynamic neighbour (N_j);
    5. with y_t^[i] and the neighbours' x̄_t^[j], update the observer              (3.3).

At t = 0 every subsystem also sends its initial reference x̃_[0:N−1]^[i] to the same receivers.
Step 4 sends the estimate as well as the reference piece because the observer (3.3) uses the
neighbours' estimates x̄_t^[j].

Sign conventions are the spec's: A_ii + B_i K_i and A + L C are Schur, and the observer (3.3)
corrects with −L_i (y − C_i x̄).

Design choices. The chapter leaves these to its reference [5]; they follow the route of
shared/notes/sets-and-dpc.md §6.3–6.4, and each is a field of `DpcTuning` or an argument of
`DpcDesign.build`:

- K_i, L_i: pole placement on (A_ii, B_i) and (A_iiᵀ, C_iᵀ) at `controller_poles` and
  `observer_poles` (spec section 3.5: 0.5 and 0.6), or gains passed in (`gains`).
- Σ_i = s_i S_i (Assumption 1). S_i is the λ-contractive set of A_ii + L_i C_i inside the user's
  bound `sigma_bounds[i]` (the maximal positively invariant set of (A_ii + L_i C_i)/λ, λ =
  `contraction`). s ∈ (0, 1]^M maximises Σ s_i in one LP that makes Π Σ_i invariant for the
  coupled error σ⁺ = (A + L C) σ (notes §6.4).
- 𝓔_i = μ_i 𝓔_i⁰ for the user's shapes `deviation_shapes` (Assumption 4). μ ∈ (0, 1]^M maximises
  Σ μ_i in the LP of notes §6.3 step 4: along every facet of 𝓔_i⁰ the support of the minimal RPI
  set of (3.7), summed to `support_terms` powers, is at most θ μ_i d_l (θ = `theta`), and K_i Z_i
  (Z_i ⊕ Σ_i) takes at most `tube_share` of U_i (of X_i).
- W_i = ⊕_j A_ij 𝓔_j ⊕ (−L_i C_i) Σ_i as written below (3.4), a thin term A_ij 𝓔_j bounded by
  its support (`THIN_IMAGE`); Z_i the ε-outer approximation (ε = `mrpi_eps`) of the minimal RPI
  set of (3.7).
- E_i = 𝓔_i ⊖ Z_i, the largest E_i with E_i ⊕ Z_i ⊆ 𝓔_i; it must contain the origin in its
  interior.
- X̂_i = X_i ⊖ (Z_i ⊕ Σ_i) and Û_i = U_i ⊖ K_i Z_i, the tightenings below (3.12).
- X̂_i^F = f_i T_i (Assumption 3 (iii)–(iv)). T_i is the λ-contractive set of A_ii + B_i K_i inside
  X̂_i ∩ {x : K_i x ∈ Û_i}, and f ∈ (0, 1]^M comes from the LP that makes Π X̂_i^F invariant for
  x̂⁺ = (A + B K) x̂.
- l_i = ‖x̂‖²_{Q_i} + ‖û‖²_{R_i} and V_i^F = ‖x̂‖²_{P_i} (3.15). P_i = γ P_i⁰, where P_i⁰ solves
  the local Lyapunov equation F_iiᵀ P F_ii − P = −(Q_i + K_iᵀ R_i K_i), and γ is the least scale
  for which (3.18) holds for the coupled F = A + B K with κ = `kappa`.
- Scale. The three LPs, the Schur checks and γ are solved per batch of whole coupled groups
  of subsystems (`BATCH_SUBSYSTEMS`): the same optimum as one LP over all subsystems, since
  groups share no variable. Every other step is per subsystem and its neighbours, and the
  couplings are read from the model's nonzero pattern, so the design's cost grows linearly
  with M for bounded groups.
- Initial reference: the caller's, or by default x̃_k = (A + B K)^k x̄_0 (notes §6.5).
- Regional constraints (3.13): `DpcDesign.build(..., joint=...)` takes the rows gx x + gu u ≤
  limit of `models.JointConstraint` (the whole model's vectors, its units). Subsystem i holds
  each row on it at k = t..t+N−1 through its constraint neighbours' references x̃^[j], j ∈ 𝓗_i
  (a row makes neighbours without A_ij; they send references, not estimates), tightened by the
  support of Z_i and Σ_i along its own entries (u_i = û_i + K_i z_i), of 𝓔_j ⊕ Σ_j along the
  neighbours' states and of U_j along their inputs, so the true states and applied inputs meet
  the row (the property stated below (3.13); `LocalJoint`). The 𝓔 LP keeps each row's predicted
  tightening within `tube_share` of its limit; the terminal LP puts Π X̂_i^F inside the tightened
  rows (Assumption 3 (ii), exact on the product set); a row DPC cannot hold is refused by name.
- Input coupling. The chapter assumes B = diag(B_i) (section 3.2), but a ZOH of coupled
  continuous dynamics (the trucks) is not exactly block diagonal. A partition with B_ij ≠ 0 is
  accepted: the observer (3.3) does not model those terms, so they enter only the estimation
  error, σ⁺ = (A + L C) σ + B_off u with u ∈ U, and Σ is made robustly invariant for that
  bounded term (U must then be bounded). With B block diagonal this is Assumption 1 as written.

An infeasible i-DPC problem never stops the loop. The agent applies the shifted previous plan
(the candidate of the feasibility proof, section 3.6.2), or the auxiliary law scaled into U_i
when it has no plan, and counts the event. The regional rows are guaranteed only while
the problems are feasible.

The package: `design` (off-line: gains, weights, sets), `regional` (the regional rows (3.13) in
the design), `qp` (the i-DPC problem), `agent` (on-line: the agents and the controller).
"""

from __future__ import annotations

from .agent import DpcAgent, DpcController, DpcSnapshot
from .design import BATCH_SUBSYSTEMS, THIN_IMAGE, DpcDesign, DpcTuning, LocalDesign, place_poles
from .qp import DpcQp
from .regional import LocalJoint

__all__ = [
    "BATCH_SUBSYSTEMS",
    "THIN_IMAGE",
    "DpcAgent",
    "DpcController",
    "DpcDesign",
    "DpcQp",
    "DpcSnapshot",
    "DpcTuning",
    "LocalDesign",
    "LocalJoint",
    "place_poles",
]

"""An agent's predictions and its share of the centralized cost."""

from __future__ import annotations

import numpy as np

from ..._validate import FloatArray


class Prediction:
    """X = Φ x_0 + Γ U + G c for x_{k+1} = A x_k + B u_k + c_k, k < N: stacked X = (x_1..x_N),
    U = (u_0..u_{N−1}), c = (c_0..c_{N−1}). With a control horizon N_c, `moves` maps the free
    moves to U (the last one held). Dense and built once: the agents' models are small."""

    def __init__(self, a: FloatArray, b: FloatArray, horizon: int, control_horizon: int) -> None:
        nx, nu = b.shape
        n = horizon
        powers = [np.linalg.matrix_power(a, k) for k in range(n + 1)]
        self.phi = np.vstack(powers[1:])
        self.g = np.zeros((n * nx, n * nx))
        self.gamma = np.zeros((n * nx, n * nu))
        for k in range(n):
            for j in range(k + 1):
                self.g[k * nx:(k + 1) * nx, j * nx:(j + 1) * nx] = powers[k - j]
                self.gamma[k * nx:(k + 1) * nx, j * nu:(j + 1) * nu] = powers[k - j] @ b
        blocking = np.zeros((n, control_horizon))
        blocking[np.arange(n), np.minimum(np.arange(n), control_horizon - 1)] = 1.0
        self.gamma_moves = self.gamma @ np.kron(blocking, np.eye(nu))
        self.horizon, self.nx, self.nu, self.control_horizon = n, nx, nu, control_horizon

    def free(self, x0: FloatArray, c: FloatArray) -> FloatArray:
        """(N·n_x,) stacked x_1..x_N for zero moves and (N, n_x) additive terms: Φ x_0 + G c."""
        return self.phi @ x0 + self.g @ c.ravel()

    def responses(self, moves: FloatArray) -> FloatArray:
        """(k, N·n_x) Γ U of each of k move sequences stacked as (k, ≥ N_c, n_u) (rows past N_c
        unused): the predictions are affine in U, so the states of any combination of plans are
        `free` plus their responses."""
        return moves[:, : self.control_horizon].reshape(len(moves), -1) @ self.gamma_moves.T


class LocalCost:
    """Agent i's share of the centralized cost,

        J_i = Σ_{k<N} ‖x_ik − x_s,i‖²_{Q_ii} + ‖u_ik − u_s,i‖²_{R_ii} + ‖x_iN − x_s,i‖²_{P_ii}
              + Σ_{j≠i} (x_iN − x_s,i)ᵀ P_ij (x_jN − x_s,j),

    so that Σ_i J_i is the centralized cost exactly (Q and R block-diagonal by agent, P the
    centralized terminal weight, `terminal` its off-diagonal blocks). In the gradient of the
    centralized cost with respect to this agent's states, the others' held, the cross terms
    enter twice (once from each side's share: `cross_gradient`)."""

    def __init__(self, q: FloatArray, r: FloatArray, p: FloatArray, terminal: dict[str, FloatArray]) -> None:
        self.q, self.r, self.p, self.terminal = q, r, p, terminal

    def cross_gradient(self, ends: dict[str, FloatArray]) -> FloatArray:
        """(n_x,): ∂/∂x_iN of the terminal cross terms, both shares, the peers' ends held."""
        out = np.zeros(self.p.shape[0])
        for j, p_ij in self.terminal.items():
            out += 2.0 * p_ij @ ends[j]
        return out

    def values(self, x0: FloatArray, states: FloatArray, inputs: FloatArray, x_s: FloatArray,
               u_s: FloatArray, ends: dict[str, FloatArray]) -> FloatArray:
        """J_i of plans stacked along leading axes: (..., N, n_x) states x_1..x_N and (..., N, n_u)
        inputs u_0..u_{N−1}, whose leading axes broadcast against each other, from x_0 and the
        peers' terminal states `ends` (one each); the result has the broadcast leading shape."""
        dx, d0, du = states - x_s, x0 - x_s, inputs - u_s
        stage = (d0 @ self.q @ d0 + ((dx[..., :-1, :] @ self.q) * dx[..., :-1, :]).sum(axis=(-2, -1))
                 + ((du @ self.r) * du).sum(axis=(-2, -1)))
        end = dx[..., -1, :]
        out = stage + ((end @ self.p) * end).sum(axis=-1)
        for j, p_ij in self.terminal.items():
            out = out + end @ (p_ij @ ends[j])
        return np.asarray(out)

"""UAV plant of the flagship problem (docs/FLAGSHIP.md), integrated with RK4 substeps.

State x = (px, py, pz, vx, vy, vz, phi, theta), input u = (T, phi_ref, theta_ref)::

    d/dt p     = v
    d/dt vx    =  cos(phi) sin(theta) T - Ax vx
    d/dt vy    = -sin(phi) T            - Ay vy
    d/dt vz    =  cos(phi) cos(theta) T - g - Az vz
    d/dt phi   = (K_phi   phi_ref   - phi)   / tau_phi
    d/dt theta = (K_theta theta_ref - theta) / tau_theta

The controller predicts with forward Euler at Ts = 0.05 s; the simulated plant integrates the
same ODE (optionally with different coefficients: model mismatch) with classical RK4 on finer
substeps, holding the input constant over the control period (zero-order hold).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

NX = 8
NU = 3
G = 9.81
TS = 0.05
U_MIN = np.array([5.0, -0.2, -0.2])
U_MAX = np.array([13.5, 0.2, 0.2])
U_HOVER = np.array([G, 0.0, 0.0])


@dataclass(frozen=True)
class ModelParams:
    """Coefficients of the UAV model; the defaults are the nominal values of docs/FLAGSHIP.md."""

    g: float = G
    Ax: float = 0.1
    Ay: float = 0.1
    Az: float = 0.2
    tau_phi: float = 0.23
    tau_theta: float = 0.25
    K_phi: float = 1.0
    K_theta: float = 1.0

    def scaled(self, damping: float = 1.0, time_constants: float = 1.0, gains: float = 1.0) -> "ModelParams":
        """Return a copy with the damping, the attitude time constants and gains multiplied."""
        return replace(
            self,
            Ax=self.Ax * damping, Ay=self.Ay * damping, Az=self.Az * damping,
            tau_phi=self.tau_phi * time_constants, tau_theta=self.tau_theta * time_constants,
            K_phi=self.K_phi * gains, K_theta=self.K_theta * gains,
        )


NOMINAL = ModelParams()


def dynamics(x: np.ndarray, u: np.ndarray, mp: ModelParams = NOMINAL) -> np.ndarray:
    """Right-hand side f(x, u) of the continuous-time model."""
    _, _, _, vx, vy, vz, phi, theta = x
    T, phi_ref, theta_ref = u
    return np.array([
        vx,
        vy,
        vz,
        np.cos(phi) * np.sin(theta) * T - mp.Ax * vx,
        -np.sin(phi) * T - mp.Ay * vy,
        np.cos(phi) * np.cos(theta) * T - mp.g - mp.Az * vz,
        (mp.K_phi * phi_ref - phi) / mp.tau_phi,
        (mp.K_theta * theta_ref - theta) / mp.tau_theta,
    ])


def euler_step(x: np.ndarray, u: np.ndarray, ts: float = TS, mp: ModelParams = NOMINAL) -> np.ndarray:
    """One forward-Euler step, exactly the controller's prediction model."""
    return x + ts * dynamics(x, u, mp)


def rk4_step(x: np.ndarray, u: np.ndarray, h: float, mp: ModelParams = NOMINAL) -> np.ndarray:
    """One classical Runge-Kutta-4 step of length h with the input held constant."""
    k1 = dynamics(x, u, mp)
    k2 = dynamics(x + 0.5 * h * k1, u, mp)
    k3 = dynamics(x + 0.5 * h * k2, u, mp)
    k4 = dynamics(x + h * k3, u, mp)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def integrate(x: np.ndarray, u: np.ndarray, duration: float, substeps: int,
              mp: ModelParams = NOMINAL) -> np.ndarray:
    """Integrate over `duration` with `substeps` RK4 steps; returns the (substeps + 1, 8) trajectory."""
    if substeps < 1:
        raise ValueError(f"substeps must be at least 1, got {substeps}")
    h = duration / substeps
    out = np.empty((substeps + 1, NX))
    out[0] = x
    for i in range(substeps):
        out[i + 1] = rk4_step(out[i], u, h, mp)
    return out


@dataclass
class NoiseModel:
    """Zero-mean Gaussian noise on the state estimate, standard deviation per state group."""

    position: float = 0.0
    velocity: float = 0.0
    angle: float = 0.0

    def std(self) -> np.ndarray:
        """Standard deviations of the 8 states."""
        return np.array([self.position] * 3 + [self.velocity] * 3 + [self.angle] * 2)


@dataclass
class Plant:
    """Simulated UAV.

    Args:
        x0: initial true state (8 numbers).
        params: coefficients used by the simulation (differ from NOMINAL for model mismatch).
        noise: noise added to the state estimate returned by `estimate`.
        ts: control period in seconds.
        substeps: RK4 substeps per control period.
        seed: seed of the noise generator.
    """

    x0: np.ndarray
    params: ModelParams = field(default_factory=ModelParams)
    noise: NoiseModel = field(default_factory=NoiseModel)
    ts: float = TS
    substeps: int = 10
    seed: int = 0

    def __post_init__(self) -> None:
        x0 = np.asarray(self.x0, dtype=float).reshape(-1)
        if x0.shape != (NX,):
            raise ValueError(f"x0 must hold {NX} numbers, got {x0.size}")
        self.x = x0.copy()
        self.t = 0.0
        self.rng = np.random.default_rng(self.seed)

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply u (clipped to the input box) for one control period.

        Returns the true-state trajectory over the period, shape (substeps + 1, 8), row 0 the
        state before the step; the plant's state becomes the last row.
        """
        u = np.clip(np.asarray(u, dtype=float).reshape(NU), U_MIN, U_MAX)
        traj = integrate(self.x, u, self.ts, self.substeps, self.params)
        self.x = traj[-1].copy()
        self.t += self.ts
        return traj

    def estimate(self) -> np.ndarray:
        """The state estimate: the true state plus the configured Gaussian noise."""
        return self.x + self.rng.normal(size=NX) * self.noise.std()

"""Plant sanity: hover, RK4 accuracy, mismatch and noise."""
import numpy as np
import pytest

from sim.model import NOMINAL, TS, NoiseModel, Plant, dynamics, euler_step, integrate, rk4_step


def test_hover_keeps_altitude():
    x0 = np.array([1.0, 2.0, 1.0, 0, 0, 0, 0, 0])
    plant = Plant(x0, substeps=10)
    for _ in range(200):
        plant.step([9.81, 0.0, 0.0])
    assert np.allclose(plant.x, x0, atol=1e-12)
    assert plant.t == pytest.approx(10.0)
    assert np.allclose(dynamics(x0, np.array([9.81, 0, 0])), 0.0)


def test_rk4_matches_a_fine_reference():
    x0 = np.array([0, 0, 1, 0.5, -0.3, 0.1, 0.05, -0.1])
    u = np.array([10.5, 0.15, 0.2])
    ref = x0.copy()
    for _ in range(20000):                       # fine reference: 20000 RK4 steps over 1 s
        ref = rk4_step(ref, u, 1.0 / 20000)
    coarse = integrate(x0, u, 1.0, 200)[-1]       # the plant's step size, 5 ms
    assert np.max(np.abs(coarse - ref)) < 1e-9
    # fourth order: halving the step cuts the error about 16-fold
    e1 = np.max(np.abs(integrate(x0, u, 1.0, 10)[-1] - ref))
    e2 = np.max(np.abs(integrate(x0, u, 1.0, 20)[-1] - ref))
    assert 10 < e1 / e2 < 20
    # forward Euler at Ts (the controller's model) is much coarser
    eul = x0.copy()
    for _ in range(20):
        eul = euler_step(eul, u, TS)
    assert np.max(np.abs(eul - ref)) > 100 * np.max(np.abs(coarse - ref))


def test_input_is_clipped_and_mismatch_changes_response():
    x0 = np.array([0, 0, 1, 0, 0, 0, 0, 0.0])
    a, b = Plant(x0), Plant(x0, params=NOMINAL.scaled(damping=2.0, time_constants=1.5))
    for _ in range(20):
        a.step([20.0, 0.0, 0.5])
        b.step([20.0, 0.0, 0.5])
    assert a.x[7] == pytest.approx(0.2, abs=0.02)       # theta_ref clipped to 0.2
    assert a.x[5] > 0 and not np.allclose(a.x, b.x)
    with pytest.raises(ValueError, match="x0"):
        Plant(np.zeros(7))


def test_estimate_noise_is_seeded():
    x0 = np.zeros(8)
    p1 = Plant(x0, noise=NoiseModel(0.02, 0.05, 0.01), seed=7)
    p2 = Plant(x0, noise=NoiseModel(0.02, 0.05, 0.01), seed=7)
    e1 = np.array([p1.estimate() for _ in range(2000)])
    e2 = np.array([p2.estimate() for _ in range(2000)])
    assert np.array_equal(e1, e2)
    assert np.std(e1[:, 0]) == pytest.approx(0.02, rel=0.1)
    assert np.std(e1[:, 4]) == pytest.approx(0.05, rel=0.1)
    assert np.array_equal(Plant(x0).estimate(), x0)

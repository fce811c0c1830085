"""Truth mode: the sensing model adds realistic, configurable, seeded errors to the true skeleton."""
import math

import numpy as np
from scipy.spatial.transform import Rotation

from shared.workcell.geometry import x_axis
from services.perception.sensing import SensingModel
from services.perception.config import SensingConfig
from shared.contract.messages import HumanSkeleton

FACING_MINUS_X = Rotation.from_euler("z", 180, degrees=True).as_quat(scalar_first=True)


def _sk(t, palm=(0.9, 0.1, 0.2)):
    return HumanSkeleton(t=t, palm=np.array(palm, float), elbow=np.array([1.1, 0.15, 0.3]),
                         shoulder=np.array([1.3, 0.2, 0.5]), head_pos=np.array([1.35, 0.0, 0.6]),
                         head_quat=FACING_MINUS_X, placement_id=3)  # simulator truth: not passed on


def _run(cfg, n=3000, seed=None):
    model = SensingModel(cfg, seed)
    return [model.step(_sk(k / 30)) for k in range(n)], model


def test_with_every_effect_off_the_measurement_is_the_truth():
    cfg = SensingConfig(keypoint_noise_m=0, head_noise_deg=0, dropout_prob=0, frame_drop_prob=0,
                        swap_prob=0, latency_s=0)
    out, _ = _run(cfg, 5)
    assert all(kp is not None for kp in out)
    np.testing.assert_allclose(out[-1].palm, [0.9, 0.1, 0.2])
    np.testing.assert_allclose(out[-1].head_normal, [-1, 0, 0], atol=1e-12)
    assert out[-1].t == 4 / 30 and not hasattr(out[-1], "placement_id")


def test_keypoint_and_head_noise_have_the_configured_size():
    cfg = SensingConfig(keypoint_noise_m=0.02, head_noise_deg=3.0, dropout_prob=0, frame_drop_prob=0,
                        swap_prob=0, latency_s=0, noise_corr_s=0.1)
    out, _ = _run(cfg)
    err = np.stack([kp.palm for kp in out]) - [0.9, 0.1, 0.2]
    assert 0.015 < err.std(axis=0).min() and err.std(axis=0).max() < 0.025
    ang = [math.degrees(math.acos(np.clip(kp.head_normal @ np.array([-1.0, 0, 0]), -1, 1))) for kp in out]
    # angle of a 2-D Gaussian tilt (the roll about the normal does not move it): Rayleigh, mean s*sqrt(pi/2)
    assert 3.0 < np.mean(ang) < 4.6
    lag1 = np.corrcoef(err[1:, 0], err[:-1, 0])[0, 1]
    assert 0.6 < lag1 < 0.8  # AR(1) with tau 0.1 s at 30 Hz: exp(-1/3) = 0.72


def test_dropouts_lost_frames_and_swaps_happen_at_their_rates():
    cfg = SensingConfig(dropout_prob=0.1, frame_drop_prob=0.05, swap_prob=0.02, latency_s=0)
    out, model = _run(cfg, 4000)
    lost = sum(kp is None for kp in out) / len(out)
    assert 0.035 < lost < 0.065
    kept = [kp for kp in out if kp is not None]
    assert 0.08 < sum(kp.elbow is None for kp in kept) / len(kept) < 0.12
    assert sum(kp.head_pos is None and kp.head_normal is None for kp in kept) / len(kept) > 0.08
    assert 0.01 < model.counters["swaps"] / len(kept) < 0.03
    swapped = [kp for kp in kept if kp.palm is not None and np.linalg.norm(kp.palm - [1.1, 0.15, 0.3]) < 0.1]
    assert len(swapped) > 0  # a swapped palm sits at the elbow


def test_latency_delays_the_measurement_by_the_configured_time():
    cfg = SensingConfig(keypoint_noise_m=0, head_noise_deg=0, dropout_prob=0, frame_drop_prob=0,
                        swap_prob=0, latency_s=0.1)
    model = SensingModel(cfg)
    out = [model.step(_sk(k / 30, palm=(k, 0, 0))) for k in range(20)]
    assert all(kp is None for kp in out[:3])
    for k, kp in enumerate(out[3:], start=3):
        assert kp.t == (k - 3) / 30 and kp.palm[0] == k - 3


def test_the_same_seed_gives_the_same_measurements_and_another_seed_does_not():
    a, _ = _run(SensingConfig(seed=5), 50)
    b, _ = _run(SensingConfig(seed=5), 50)
    c, _ = _run(SensingConfig(seed=6), 50)
    pa = [None if k is None or k.palm is None else k.palm.tolist() for k in a]
    pb = [None if k is None or k.palm is None else k.palm.tolist() for k in b]
    pc = [None if k is None or k.palm is None else k.palm.tolist() for k in c]
    assert pa == pb and pa != pc


def test_the_noisy_head_normal_stays_a_unit_vector():
    out, _ = _run(SensingConfig(head_noise_deg=10, dropout_prob=0, frame_drop_prob=0), 200)
    kept = [kp for kp in out if kp is not None]
    assert len(kept) >= 190
    for kp in kept:
        assert abs(np.linalg.norm(kp.head_normal) - 1) < 1e-9
    np.testing.assert_allclose(x_axis(FACING_MINUS_X), [-1, 0, 0], atol=1e-12)


def test_skeletons_on_the_physics_grid_32_or_34_ms_apart_each_give_one_measurement_a_latency_old():
    # the simulator's 30 Hz skeletons land on its 2 ms steps; an exact 33 ms cut used to lose a third
    cfg = SensingConfig(keypoint_noise_m=0, head_noise_deg=0, dropout_prob=0, frame_drop_prob=0,
                        swap_prob=0, latency_s=0.033)
    model = SensingModel(cfg)
    times = [round(k / 30 / 0.002) * 0.002 for k in range(300)]
    out = [model.step(_sk(t)) for t in times]
    assert all(kp is not None for kp in out[1:])
    assert all(kp.t == times[k - 1] for k, kp in enumerate(out) if k >= 1)  # the frame before: ~33 ms old

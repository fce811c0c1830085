"""Labels, loss and weighted predictions follow the paper's formulas (hand-computed values)."""
import math

import numpy as np
import pytest
import torch

from services.intent.labels import WeightedPrediction, confidence, gaussian_label, placement_loss


def test_confidence_is_one_minus_exp_of_minus_five_t_over_T():
    assert confidence(0, 50) == 0.0
    assert confidence(10, 50) == pytest.approx(1 - math.exp(-1.0))  # 5*10/50 = 1
    assert confidence(50, 50) == pytest.approx(0.993262053, abs=1e-9)
    np.testing.assert_allclose(confidence(np.array([0, 5, 20]), 20), [0.0, 1 - math.exp(-1.25), 1 - math.exp(-5)])


def test_gaussian_label_is_one_at_the_true_cell_and_falls_off_with_s_x_and_s_y():
    lab = gaussian_label(5, 10, 2, 4, s_x=1.0, s_y=2.0)
    assert lab.shape == (5, 10)
    assert lab.max() == pytest.approx(1.0) and lab[2, 4] == pytest.approx(1.0)
    assert lab[3, 4] == pytest.approx(math.exp(-0.5))  # one x-cell away, s_x = 1
    assert lab[2, 6] == pytest.approx(math.exp(-0.5))  # two y-cells away, s_y = 2
    assert lab[0, 0] == pytest.approx(math.exp(-4 / 2 - 16 / 8))


def test_label_is_normalised_to_max_one_even_when_the_peak_is_between_cells():
    lab = gaussian_label(5, 10, 1.5, 3.5)
    assert lab.max() == pytest.approx(1.0)
    assert lab[1, 3] == pytest.approx(lab[2, 4])


def test_loss_is_zero_for_a_perfect_prediction():
    labels = torch.rand(2, 6, 5, 10, generator=torch.Generator().manual_seed(1))
    assert placement_loss(labels.clone(), labels, torch.ones(2, 6)).item() == 0.0


def test_loss_is_the_weighted_sum_of_squared_errors_hand_computed():
    # one sequence of 2 frames on a 1x2 grid, label zero, prediction 0.5 everywhere, weights c_0 = 0 and
    # c_1 = 1 - exp(-2.5): sum_t w_t * sum_cells 0.25 = c_1 * 0.5
    pred = torch.full((1, 2, 1, 2), 0.5)
    weights = torch.tensor([[0.0, 1 - math.exp(-2.5)]])
    assert placement_loss(pred, torch.zeros_like(pred), weights).item() == pytest.approx((1 - math.exp(-2.5)) * 0.5)


def test_loss_ignores_padding_frames_whatever_they_hold():
    weights = torch.tensor([[1.0, 1, 1, 1, 1], [0.5, 1, 1, 0, 0]])  # the second sequence is 3 frames long
    labels = torch.zeros(2, 5, 2, 3)
    pred = torch.rand(2, 5, 2, 3, generator=torch.Generator().manual_seed(0))
    base = placement_loss(pred, labels, weights).item()
    pred2, labels2 = pred.clone(), labels.clone()
    pred2[1, 3:] = 1.0
    labels2[1, 3:] = float("nan")  # not even a NaN in the padding leaks in
    assert placement_loss(pred2, labels2, weights).item() == pytest.approx(base)
    alone = placement_loss(pred[1:, :3], labels[1:, :3], weights[1:, :3]).item()
    first = placement_loss(pred[:1], labels[:1], weights[:1]).item()
    assert base == pytest.approx((alone + first) / 2)  # the batch mean


def test_weighted_prediction_is_the_decayed_mean_over_h_maps():
    wp = WeightedPrediction(history=3, decay=0.5)  # w = 1, 0.5, 0.25
    ones = np.ones((2, 3))
    for v in (1.0, 2.0, 3.0):
        p_bar, p_hat, cell = wp.push(v * ones)
    assert p_bar[0, 0] == pytest.approx((3 * 1 + 2 * 0.5 + 1 * 0.25) / 3)
    p_bar, _, _ = wp.push(4.0 * ones)  # the oldest (1.0) drops out
    assert p_bar[0, 0] == pytest.approx((4 + 3 * 0.5 + 2 * 0.25) / 3)


def test_weighted_prediction_counts_maps_not_yet_seen_as_zero_and_reports_p_hat_and_cell():
    wp = WeightedPrediction(history=4, decay=0.1)
    p = np.zeros((5, 10))
    p[3, 7] = 0.8
    p_bar, p_hat, cell = wp.push(p)
    assert p_hat == pytest.approx(0.8 / 4)
    assert cell == (3, 7)
    assert p_hat == pytest.approx(p_bar.max())
    wp.reset()
    assert wp.push(np.zeros((5, 10)))[1] == 0.0

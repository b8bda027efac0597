"""The one reweighting rule every robust estimate uses (RobustWeights.reweight): one
rejection per estimate and round, a rejected observation back below k1 (with hysteresis
only below k0), and inseparable suspects not rejected."""

import numpy as np

from core.stats.robust import HUBER, IGG


def column(values):
    return np.asarray(values, dtype=float)[:, None]


def test_only_the_worst_beyond_k1_is_rejected_in_a_round():
    weights, inseparable = IGG.reweight(column([0.5, 2.0, 4.0, 6.0]), column([1, 1, 1, 1]))
    np.testing.assert_allclose(weights[:, 0], [1.0, 0.75, 1.5 / 4.0, 0.0])
    assert not inseparable.any()


def test_a_rejected_observation_comes_back_below_k1_or_with_hysteresis_below_k0():
    current = column([1, 1, 0, 0, 0])
    u = column([0.5, 0.5, 1.0, 2.0, 3.5])  # the rejected ones now fit well, fairly, badly
    plain, _ = IGG.reweight(u, current)
    np.testing.assert_allclose(plain[:, 0], [1, 1, 1, 0.75, 0])
    with_hysteresis, _ = IGG.reweight(u, current, hysteresis=True)
    # Below k0 (1.5) it comes back; between k0 and k1 it stays out.
    np.testing.assert_allclose(with_hysteresis[:, 0], [1, 1, 1, 0, 0])


def test_suspects_that_cannot_be_told_apart_are_not_rejected():
    u, current = column([5.0, 4.9, 0.1]), column([1, 1, 1])
    weights, inseparable = IGG.reweight(u, current, correlation=lambda a, b: np.array([0.999]))
    assert inseparable[0]
    assert np.all(weights[:, 0] > 0)


def test_huber_never_rejects():
    weights, _ = HUBER.reweight(column([0.1, 3.0, 100.0]), column([1, 1, 1]))
    assert np.all(weights > 0)
    np.testing.assert_allclose(weights[:, 0], [1.0, 1.345 / 3.0, 1.345 / 100.0])

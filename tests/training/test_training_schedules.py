import math

import pytest

from mdd_core.training.schedules import learning_rate, warmup_cosine, warmup_step_decay


def test_t2m_gpt_warmup_then_step_decay():
    lr = 2e-4
    # reference warm-up iterations it = 1..999 run at lr * (it + 1) / 1001 -> our steps 0..998
    assert math.isclose(warmup_step_decay(0, lr, 1000, [200000]), lr * 2 / 1001)
    assert math.isclose(warmup_step_decay(998, lr, 1000, [200000]), lr * 1000 / 1001)
    # then main iterations; MultiStepLR decays after 200000 of them
    assert warmup_step_decay(999, lr, 1000, [200000]) == lr
    assert warmup_step_decay(999 + 199999, lr, 1000, [200000]) == lr
    assert math.isclose(warmup_step_decay(999 + 200000, lr, 1000, [200000]), lr * 0.05)
    assert math.isclose(warmup_step_decay(10**6, lr, 1000, [50000, 400000], 0.05), lr * 0.05**2)


def test_no_warmup():
    assert warmup_step_decay(0, 1.0, 0, [2], 0.1) == 1.0
    assert math.isclose(warmup_step_decay(2, 1.0, 0, [2], 0.1), 0.1)


def test_cosine_end_points():
    assert math.isclose(warmup_cosine(0, 1.0, 10, 110), 0.1)
    assert warmup_cosine(9, 1.0, 10, 110) == 1.0
    assert warmup_cosine(10, 1.0, 10, 110) == 1.0
    assert math.isclose(warmup_cosine(60, 1.0, 10, 110, 0.2), 0.6)
    assert math.isclose(warmup_cosine(110, 1.0, 10, 110, 0.2), 0.2)


def test_dispatch_and_errors():
    assert learning_rate("constant", 5, 0.5, 0, 10) == 0.5
    assert learning_rate("step", 0, 1.0, 2, 10) == warmup_step_decay(0, 1.0, 2)
    with pytest.raises(ValueError, match="schedule must be one of"):
        learning_rate("plateau", 0, 1.0, 0, 10)
    with pytest.raises(ValueError, match="step"):
        warmup_step_decay(-1, 1.0, 10)

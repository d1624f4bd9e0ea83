import numpy as np
import pytest

from racing.perception.segmentation.metrics import confusion_matrix, segmentation_scores, severe_error_rate
from racing.perception.segmentation.model import CLASSES

SKY, ROAD, MARKING, KERB, GRASS, BARRIER = range(6)


def test_scores_match_a_hand_computed_confusion_matrix():
    # 20 pixels: truth and prediction laid out by hand
    truth = np.array([ROAD] * 8 + [GRASS] * 5 + [BARRIER] * 3 + [SKY] * 4).reshape(4, 5)
    predicted = np.array([ROAD] * 6 + [KERB, GRASS]            # road: 6 right, 1 kerb, 1 grass
                         + [GRASS] * 3 + [ROAD, MARKING]       # grass: 3 right, 1 road, 1 marking (severe)
                         + [BARRIER, KERB, GRASS]              # barrier: 1 right, 1 kerb (severe), 1 grass
                         + [SKY] * 4).reshape(4, 5)
    confusion = confusion_matrix(truth, predicted)
    expected = np.zeros((6, 6), int)
    expected[ROAD, ROAD], expected[ROAD, KERB], expected[ROAD, GRASS] = 6, 1, 1
    expected[GRASS, GRASS], expected[GRASS, ROAD], expected[GRASS, MARKING] = 3, 1, 1
    expected[BARRIER, BARRIER], expected[BARRIER, KERB], expected[BARRIER, GRASS] = 1, 1, 1
    expected[SKY, SKY] = 4
    assert np.array_equal(confusion, expected)

    scores = segmentation_scores(confusion)
    c = scores["classes"]
    # road: TP 6, FN 2, FP 1 (the grass pixel read as road)
    assert c["road"] == pytest.approx({"iou": 6 / 9, "recall": 6 / 8, "precision": 6 / 7})
    # grass: TP 3, FN 2, FP 2 (a road and a barrier pixel read as grass)
    assert c["grass"] == pytest.approx({"iou": 3 / 7, "recall": 3 / 5, "precision": 3 / 5})
    assert c["barrier"] == pytest.approx({"iou": 1 / 3, "recall": 1 / 3, "precision": 1.0})
    assert c["sky"] == pytest.approx({"iou": 1.0, "recall": 1.0, "precision": 1.0})
    # kerb is never true but twice predicted: IoU 0, precision 0, no recall
    assert c["kerb"] == {"iou": 0.0, "recall": None, "precision": 0.0}
    assert c["marking"] == {"iou": 0.0, "recall": None, "precision": 0.0}
    assert scores["miou"] == pytest.approx(np.mean([6 / 9, 0.0, 0.0, 3 / 7, 1 / 3, 1.0]))
    assert scores["pixel_accuracy"] == pytest.approx(14 / 20)
    # 8 grass or barrier pixels, of which 3 went to road, marking or kerb
    assert scores["severe_error_rate"] == pytest.approx(3 / 8)
    assert scores["confusion"] == expected.tolist()
    assert set(scores) == {"classes", "miou", "pixel_accuracy", "severe_error_rate", "confusion"}
    assert list(c) == list(CLASSES)


def test_a_class_neither_true_nor_predicted_is_left_out_of_the_mean():
    truth = np.array([[ROAD, ROAD], [SKY, SKY]])
    scores = segmentation_scores(confusion_matrix(truth, truth))
    assert scores["classes"]["grass"] == {"iou": None, "recall": None, "precision": None}
    assert scores["miou"] == 1.0 and scores["pixel_accuracy"] == 1.0
    assert scores["severe_error_rate"] is None  # no grass or barrier to misread


def test_severe_errors_are_only_not_drivable_read_as_drivable():
    confusion = np.zeros((6, 6), int)
    confusion[ROAD, GRASS] = 50  # drivable read as not drivable: not severe
    confusion[GRASS, BARRIER] = 10  # not drivable either way: not severe
    confusion[GRASS, GRASS] = 30
    confusion[BARRIER, SKY] = 5
    confusion[BARRIER, KERB] = 5
    assert severe_error_rate(confusion) == pytest.approx(5 / 50)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="truth has 4 pixels, the prediction 2"):
        confusion_matrix(np.zeros(4, int), np.zeros(2, int))
    with pytest.raises(ValueError, match="class indices must be in 0..5"):
        confusion_matrix(np.array([6]), np.array([0]))

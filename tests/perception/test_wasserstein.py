import json

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from racing.perception.segmentation.model import CLASSES
from racing.perception.segmentation.wasserstein import (GroundMatrixError, kappa_schedule, load_ground_matrix, normalise_ground,
                                           update_ground, wasserstein_loss)

N = len(CLASSES)
SHIPPED_D = "pipelines/ground_matrix.toml"


def lp_wasserstein(s: np.ndarray, t: np.ndarray, ground: np.ndarray) -> float:
    """Eq. 1 by linear programming: move the prediction's mass s_i to the target's t_j at cost
    D[j, i] (truth j, prediction i), every row of M summing to s_i and every column to t_j."""
    n = len(s)
    cost = np.array([[ground[j, i] for j in range(n)] for i in range(n)])  # cost[i, j]: from prediction i to truth j
    rows = np.zeros((n, n * n))
    cols = np.zeros((n, n * n))
    for i in range(n):
        rows[i, i * n:(i + 1) * n] = 1.0
        cols[i, i::n] = 1.0
    result = linprog(cost.ravel(), A_eq=np.vstack([rows, cols]), b_eq=np.concatenate([s, t]), bounds=(0, None),
                     method="highs")
    assert result.success
    return float(result.fun)


def closed_form(s: np.ndarray, true_class: int, ground: np.ndarray) -> float:
    logits = torch.log(torch.as_tensor(s, dtype=torch.float64)).reshape(1, -1, 1, 1)
    target = torch.tensor([[[true_class]]])
    return float(wasserstein_loss(logits, target, torch.as_tensor(ground, dtype=torch.float64)))


def random_ground(rng, n: int) -> np.ndarray:
    ground = rng.uniform(0.05, 2.0, (n, n))
    np.fill_diagonal(ground, 0.0)
    return ground


@pytest.mark.parametrize("seed", range(8))
def test_closed_form_equals_the_linear_programme_for_one_hot_targets(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 7))
    ground = random_ground(rng, n)
    assert not np.allclose(ground, ground.T)  # asymmetric
    s = rng.dirichlet(np.full(n, 0.5))
    for true_class in range(n):
        t = np.eye(n)[true_class]
        assert closed_form(s, true_class, ground) == pytest.approx(lp_wasserstein(s, t, ground), abs=1e-7)


def test_the_truth_indexes_the_rows_of_d():
    ground = load_ground_matrix(SHIPPED_D).matrix
    road, grass = CLASSES.index("road"), CLASSES.index("grass")
    all_grass = np.full(N, 1e-12)
    all_grass[grass] = 1.0
    all_grass /= all_grass.sum()
    all_road = np.roll(all_grass, road - grass)
    # road read as grass costs D[road, grass]; grass read as road costs D[grass, road], more
    assert closed_form(all_grass, road, ground) == pytest.approx(ground[road, grass], abs=1e-9)
    assert closed_form(all_road, grass, ground) == pytest.approx(ground[grass, road], abs=1e-9)
    assert ground[grass, road] > ground[road, grass]


def test_one_minus_identity_gives_one_minus_the_true_probability():
    rng = np.random.default_rng(3)
    logits = torch.as_tensor(rng.normal(size=(2, N, 5, 7)))
    target = torch.as_tensor(rng.integers(0, N, (2, 5, 7)))
    s = torch.softmax(logits, 1)
    expected = (1.0 - s.gather(1, target[:, None]).squeeze(1)).mean()
    got = wasserstein_loss(logits, target, 1.0 - torch.eye(N, dtype=torch.float64))
    assert float(got) == pytest.approx(float(expected), abs=1e-12)


def test_the_loss_has_a_gradient_that_moves_mass_to_the_cheap_classes():
    ground = torch.as_tensor(load_ground_matrix(SHIPPED_D).matrix, dtype=torch.float32)
    logits = torch.zeros(1, N, 1, 1, requires_grad=True)
    grass = CLASSES.index("grass")
    wasserstein_loss(logits, torch.tensor([[[grass]]]), ground).backward()
    grad = logits.grad.reshape(-1)
    # descending the gradient raises grass most, and lowers road (cost 1.0) more than barrier (0.3)
    assert int(torch.argmin(grad)) == grass
    assert grad[CLASSES.index("road")] > grad[CLASSES.index("barrier")]


def test_the_shipped_matrix_is_valid_asymmetric_and_every_entry_has_a_reason():
    ground = load_ground_matrix(SHIPPED_D)
    assert ground.matrix.shape == (N, N) and not np.allclose(ground.matrix, ground.matrix.T)
    wanted = {f"{t}->{p}" for t in CLASSES for p in CLASSES if t != p}
    assert set(ground.reasons) == wanted
    assert ground.matrix.max() == 1.0


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def _toml(rows) -> str:
    return f"classes = {json.dumps(list(CLASSES))}\nmatrix = [\n" + ",\n".join(
        "[" + ", ".join(str(v) for v in row) + "]" for row in rows) + "\n]\n"


def _good() -> list[list[str]]:
    return [["0.0" if t == p else "0.5" for p in range(N)] for t in range(N)]


def test_good_toml_and_json_files_read_alike(tmp_path):
    rows = _good()
    a = load_ground_matrix(_write(tmp_path, "d.toml", _toml(rows)))
    b = load_ground_matrix(_write(tmp_path, "d.json", json.dumps({"classes": list(CLASSES),
                                                                   "matrix": [[float(v) for v in r] for r in rows]})))
    assert np.array_equal(a.matrix, b.matrix)


@pytest.mark.parametrize("edit, message", [
    (lambda rows: rows[:-1], r"matrix must be 6×6 \(rows: true class, columns: predicted; .*\), not 5×6"),
    (lambda rows: [r[:-1] for r in rows], "matrix must be 6×6 .*, not 6×5"),
    (lambda rows: [r if t != 4 else r[:1] + ["-0.2"] + r[2:] for t, r in enumerate(rows)],
     r"matrix\[4\]\[1\] \(grass->road\) is -0.2; ground distances must be >= 0"),
    (lambda rows: [r if t != 2 else r[:2] + ["0.1"] + r[3:] for t, r in enumerate(rows)],
     r"matrix\[2\]\[2\] \(marking->marking\) is 0.1; a correct prediction must cost 0"),
    (lambda rows: [r if t != 0 else r[:5] + ["nan"] for t, r in enumerate(rows)],
     r"matrix\[0\]\[5\] \(sky->barrier\) is nan; ground distances must be finite"),
    (lambda rows: [r if t != 0 else r[:5] + ["inf"] for t, r in enumerate(rows)],
     r"matrix\[0\]\[5\] \(sky->barrier\) is inf; ground distances must be finite"),
    (lambda rows: [r if t != 3 else r[:1] + ['"x"'] + r[2:] for t, r in enumerate(rows)],
     r"matrix\[3\]\[1\] \(kerb->road\) must be a number, not 'x'"),
    (lambda rows: [["0.0"] * N for _ in range(N)], "every entry is 0, so every mistake would be free"),
])
def test_bad_toml_matrices_are_named_in_one_line(tmp_path, edit, message):
    path = _write(tmp_path, "bad.toml", _toml(edit(_good())))
    with pytest.raises(GroundMatrixError, match=f"^{tmp_path}/bad.toml: {message}") as err:
        load_ground_matrix(path)
    assert "\n" not in str(err.value)


def test_bad_files_and_keys(tmp_path):
    cases = [
        (_write(tmp_path, "nan.json", '{"matrix": [' + ",".join(
            "[" + ",".join("NaN" if (t, p) == (1, 4) else ("0" if t == p else "1") for p in range(N)) + "]"
            for t in range(N)) + "]}"), r"matrix\[1\]\[4\] \(road->grass\) is nan"),
        (_write(tmp_path, "syntax.toml", "matrix = [[0, 1"), "not valid TOML"),
        (_write(tmp_path, "syntax.json", "{"), "not valid JSON"),
        (_write(tmp_path, "d.yaml", "matrix: []"), "a ground matrix file must be .toml or .json"),
        (tmp_path / "missing.toml", "no such ground matrix file"),
        (_write(tmp_path, "classes.toml", _toml(_good()).replace('"sky", "road"', '"road", "sky"')),
         r"classes must be \['sky', 'road', 'marking', 'kerb', 'grass', 'barrier'\] in this order"),
        (_write(tmp_path, "nomatrix.toml", "classes = []\n".replace("[]", json.dumps(list(CLASSES)))), "no 'matrix'"),
        (_write(tmp_path, "typo.toml", _toml(_good()) + "reason = 1\n"), r"unknown keys \['reason'\]"),
        (_write(tmp_path, "reason.toml", _toml(_good()) + '[reasons]\n"road->road" = "x"\n'),
         "reason key 'road->road' must be"),
        (_write(tmp_path, "list.json", "[1, 2]"), "must be a table with 'classes' and 'matrix'"),
    ]
    for path, message in cases:
        with pytest.raises(GroundMatrixError, match=f"^{path}: {message}"):
            load_ground_matrix(path)


def test_kappa_falls_linearly_from_ten_to_zero():
    assert kappa_schedule(1) == [0.0]
    assert kappa_schedule(5) == pytest.approx([10.0, 7.5, 5.0, 2.5, 0.0])


def test_update_blends_normalised_matrices_and_keeps_absent_classes():
    current = 2.0 * (1.0 - np.eye(3))  # normalises to 1 - I
    distances = np.array([[0.0, 4.0, 2.0], [4.0, 0.0, 1.0], [2.0, 1.0, 0.0]])
    assert np.allclose(normalise_ground(distances), distances / 4.0)
    assert np.allclose(update_ground(current, distances, 0.0), distances / 4.0)
    blended = update_ground(current, distances, 3.0)
    assert np.allclose(blended, (distances / 4.0 + 3.0 * (1.0 - np.eye(3))) / 4.0)
    absent = update_ground(current, distances, 0.0, present=np.array([True, True, False]))
    assert np.allclose(absent[2], [1.0, 1.0, 0.0]) and np.allclose(absent[:, 2], [1.0, 1.0, 0.0])
    assert absent[0, 1] == pytest.approx(1.0)

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from racing.cli import app
from racing.perception.common.checkpoint import PerceptionCheckpointError, load_perception, read_perception_metadata
from racing.perception.common.dataset import load_split
from racing.perception.evaluate import evaluate_perception
from racing.perception.segmentation.model import CLASSES, SegNet, SegNetConfig, load_segmenter, predict_segmentation
from racing.perception.segmentation.train import LearnedGroundConfig, SegmenterTrainConfig, train_segmenter
from racing.perception.segmentation.wasserstein import load_ground_matrix

from tests.perception.conftest import REFERENCE, assert_trained_as_recorded

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"

ROOT = Path(__file__).resolve().parents[2]
SMALL = SegNetConfig(encoder_channels=(8, 16, 32, 64), bottleneck_channels=64)
QUICK = SegmenterTrainConfig(epochs=2, batch_size=32, max_train_frames=64, torch_threads=1, eval_batch_size=64,
                             model=SMALL)
GROUND = ROOT / "pipelines" / "ground_matrix.toml"
quiet = {"progress": False, "log": lambda line: None}


def test_the_decoder_unpools_with_the_encoder_indices_back_to_full_resolution():
    model = SegNet(SMALL).eval()
    sizes = []
    model.unpool.register_forward_hook(lambda module, args, out: sizes.append(tuple(out.shape[-2:])))
    frames = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (2, 3, 64, 64), dtype=np.uint8))
    out = model(frames)
    assert sizes == [(8, 8), (16, 16), (32, 32), (64, 64)]
    assert out.logits.shape == (2, len(CLASSES), 64, 64) and out.rays is None
    assert out.bottleneck.shape == (2, 64, 4, 4)
    joint = SegNet(replace(SMALL, n_rays=19)).eval()
    with torch.no_grad():
        rays = joint(frames).rays
    assert rays.shape == (2, 19) and float(rays.min()) >= 0 and float(rays.max()) <= 1
    # unpooling puts each value back where the encoder's max was: the rest of each 2×2 block is 0
    x = torch.rand(1, 1, 4, 4)
    pooled, index = model.pool(x)
    restored = model.unpool(pooled, index)
    assert torch.equal(restored.flatten()[index.flatten()], pooled.flatten())
    assert int((restored != 0).sum()) == 4


def test_the_shipped_ray_cnns_load_and_predict_as_before():
    """models/perception-*: same weights, same SonarNet, same rays as recorded before the segmenter existed."""
    reference = json.loads((Path(__file__).parent / "shipped_rays.json").read_text())
    frames = np.random.default_rng(reference["frames_seed"]).integers(0, 256, reference["frames_shape"], dtype=np.uint8)
    for weighting in ("uniform", "heuristic", "gradient"):
        model, metadata = load_perception(ROOT / "models" / f"perception-{weighting}" / "perception.safetensors")
        assert "architecture" not in metadata
        with torch.no_grad():
            rays = model(torch.from_numpy(frames)).numpy()
        assert np.allclose(rays, np.asarray(reference[weighting]), atol=1e-5), weighting
        with pytest.raises(PerceptionCheckpointError, match="a ray CNN \\(SonarNet\\) checkpoint, not a segmenter"):
            load_segmenter(ROOT / "models" / f"perception-{weighting}" / "perception.safetensors")


def test_the_shipped_segmenters_give_the_logits_recorded_before_the_shared_trunk():
    """models/segmenter-*: bit for bit the logits of the commit before SonarNet and SegNet shared one trunk
    (on one thread, as recorded)."""
    frames = np.random.default_rng(REFERENCE["frames_seed"]).integers(0, 256, REFERENCE["frames_shape"], dtype=np.uint8)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for name in ("segmenter-ce", "segmenter-wasserstein", "segmenter-wasserstein-learned"):
            model, _ = load_segmenter(ROOT / "models" / name / "perception.safetensors")
            with torch.no_grad():
                logits = model(torch.from_numpy(frames)).logits
            assert logits[:, :, ::8, ::8].flatten().tolist() == REFERENCE[name]["logits_every_8th_px"], name
            assert float(logits.double().sum()) == REFERENCE[name]["logits_sum"], name
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def ce(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("segmenter-ce")
    return train_segmenter(tiny_dataset, out, QUICK, **quiet), out


def test_ce_training_writes_checkpoint_figures_and_reproducible_scores(ce, tiny_dataset):
    result, out = ce
    for name in ("perception.safetensors", "history.json", "metrics.json", "loss_curves.png", "sample.png",
                 "confusion.png"):
        assert (out / name).stat().st_size > 0, name
    history = json.loads((out / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2]
    assert result.best_epoch == min(history, key=lambda h: h["dev_loss"])["epoch"]
    metadata = read_perception_metadata(result.checkpoint)
    assert metadata["architecture"] == "segnet" and metadata["loss"] == "ce" and metadata["classes"] == list(CLASSES)
    assert metadata["ground_matrix"] is None and metadata["dataset"]["train"] == 64
    with pytest.raises(PerceptionCheckpointError, match="a segmenter \\(SegNet\\) checkpoint, not a ray CNN"):
        load_perception(result.checkpoint)
    evaluation = evaluate_perception(result.checkpoint, [tiny_dataset], "test")
    assert evaluation.report["miou"] == pytest.approx(result.test["miou"], abs=1e-12)
    assert evaluation.report["confusion"] == result.test["confusion"]
    assert sum(map(sum, evaluation.report["confusion"])) == len(load_split(tiny_dataset, "test")) * 64 * 64


def test_same_seed_same_weights(ce, tiny_dataset, tmp_path):
    assert_trained_as_recorded(ce[0].checkpoint, load_segmenter, "train_segmenter_ce")
    again = train_segmenter(tiny_dataset, tmp_path, QUICK, **quiet)
    a, _ = load_segmenter(ce[0].checkpoint)
    b, _ = load_segmenter(again.checkpoint)
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), name


def test_wasserstein_fine_tunes_from_ce_and_ships_its_ground_matrix(ce, tiny_dataset, tmp_path):
    ground = load_ground_matrix(GROUND)
    config = replace(QUICK, loss="wasserstein", epochs=1, learning_rate=3e-4)
    result = train_segmenter(tiny_dataset, tmp_path, config, ground=ground, init=ce[0].checkpoint, **quiet)
    assert_trained_as_recorded(result.checkpoint, load_segmenter, "train_segmenter_wasserstein")
    _, metadata = load_segmenter(result.checkpoint)
    assert metadata["loss"] == "wasserstein" and metadata["init"] == str(ce[0].checkpoint)
    assert np.array_equal(np.asarray(metadata["ground_matrix"]["matrix"]), ground.matrix)
    assert metadata["ground_matrix"]["reasons"] == ground.reasons
    assert metadata["ground_matrix"]["source"] == str(GROUND)
    # the dev loss recorded is the expected ground distance: below the worst cost, above 0
    assert 0 < metadata["dev"]["pixel_loss"] < 1


def test_joint_training_predicts_rays_and_is_scored_on_them(tiny_dataset, tmp_path):
    result = train_segmenter(tiny_dataset, tmp_path, replace(QUICK, task="joint", epochs=1), **quiet)
    assert_trained_as_recorded(result.checkpoint, load_segmenter, "train_segmenter_joint")
    assert result.test["ray_mae_m"] > 0 and len(result.test["per_ray_mae_m"]) == 19
    model, metadata = load_segmenter(result.checkpoint)
    assert model.config.n_rays == 19 and metadata["task"] == "joint" and len(metadata["ray_angles_deg"]) == 19
    report = evaluate_perception(result.checkpoint, [tiny_dataset], "test").report
    assert report["ray_mae_m"] == pytest.approx(result.test["ray_mae_m"], rel=1e-5)
    test = load_split(tiny_dataset, "test")
    masks, rays = predict_segmentation(model, test.frames)
    assert masks.shape == test.segmentation.shape and rays.shape == test.sonar.shape


def test_oracle_rays_fine_tunes_the_segmenter_on_the_soft_oracle_rays(ce, tiny_dataset, tmp_path):
    control = replace(QUICK, mirror=False, epochs=1)
    config = replace(control, task="oracle-rays", weighting="gradient")
    result = train_segmenter(tiny_dataset, tmp_path / "rays", config, init=ce[0].checkpoint, **quiet)
    model, metadata = load_segmenter(result.checkpoint)
    assert model.config.n_rays == 0 and metadata["task"] == "oracle-rays" and metadata["weighting"] == "gradient"
    assert metadata["mean_steer_sensitivity"] > 0 and metadata["ray_angles_deg"] is None  # no ray head
    assert result.test["soft_ray_mae_m"] > 0 and result.test["loss"] > result.test["pixel_loss"]
    history = json.loads((tmp_path / "rays" / "history.json").read_text())
    assert history[0]["dev_soft_ray_mae_m"] == pytest.approx(metadata["dev"]["soft_ray_mae_m"])
    # the same frames and seed without the ray loss train other weights
    plain = train_segmenter(tiny_dataset, tmp_path / "ce", control, init=ce[0].checkpoint, **quiet)
    a, _ = load_segmenter(plain.checkpoint)
    assert any(not torch.equal(x, y) for x, y in zip(a.state_dict().values(), model.state_dict().values()))


def test_learned_ground_matrix_alternates_actor_critic_and_feature_distances(ce, tiny_dataset, tmp_path):
    learned = LearnedGroundConfig(rounds=2, centre_frames=32, rl_steps=40, rl_episode_steps=30)
    config = replace(QUICK, loss="wasserstein-learned", epochs=1, learned=learned)
    result = train_segmenter(tiny_dataset, tmp_path, config, init=ce[0].checkpoint,
                             reference_ground=load_ground_matrix(GROUND), **quiet)
    assert_trained_as_recorded(result.checkpoint, load_segmenter, "train_segmenter_wasserstein_learned")
    rounds = json.loads((tmp_path / "ground_rounds.json").read_text())
    assert [r["kappa"] for r in rounds] == [10.0, 0.0]
    for r in rounds:
        d = np.asarray(r["ground_matrix"])
        assert d.shape == (6, 6) and np.all(np.diag(d) == 0) and d.min() >= 0
        assert r["actor_critic"]["steps"] >= 40 and r["actor_critic"]["trunk_relative_change"] > 0
    # κ = 0 in the last round: D is the normalised feature distances alone, symmetric like ℓ1
    final = np.asarray(rounds[-1]["ground_matrix"])
    assert final.max() == pytest.approx(1.0) and np.allclose(final, final.T, atol=1e-6)
    # round 1 is 10/11 of 1 − I plus 1/11 of the distances
    first = np.asarray(rounds[0]["ground_matrix"])
    distances = np.asarray(rounds[0]["feature_distances"])
    np.fill_diagonal(distances, 0)
    assert np.allclose(first, (distances / distances.max() + 10 * (1 - np.eye(6))) / 11, atol=1e-5)
    _, metadata = load_segmenter(result.checkpoint)
    assert np.allclose(metadata["ground_matrix"]["matrix"], final, atol=1e-6)
    assert (tmp_path / "ground_matrix.png").stat().st_size > 0
    assert result.best_epoch == 2  # only the last round's epochs are candidates


def test_evaluate_perception_cli_writes_exactly_the_documented_keys(ce, tiny_dataset, tmp_path):
    result, _ = ce
    out = tmp_path / "eval.json"
    plot, sample = tmp_path / "confusion.png", tmp_path / "sample.png"
    run = CliRunner().invoke(app, ["evaluate-perception", "--perception", str(result.checkpoint), "--data",
                                   str(tiny_dataset), "--split", "test", "--json", str(out), "--plot", str(plot),
                                   "--sample", str(sample), "--threads", "1"])
    assert run.exit_code == 0, run.output
    report = json.loads(out.read_text())
    assert set(report) == {"classes", "miou", "pixel_accuracy", "severe_error_rate", "confusion"}
    assert set(report["classes"]) == set(CLASSES)
    assert all(set(v) == {"iou", "recall", "precision"} for v in report["classes"].values())
    assert report["miou"] == pytest.approx(result.test["miou"])
    assert plot.stat().st_size > 0 and sample.stat().st_size > 0
    # a ray CNN: only the ray error, and no masks to draw
    ray_cnn = ROOT / "models" / "perception-gradient" / "perception.safetensors"
    run = CliRunner().invoke(app, ["evaluate-perception", "--perception", str(ray_cnn), "--data", str(tiny_dataset),
                                   "--json", str(out), "--threads", "1"])
    assert run.exit_code == 0, run.output
    assert set(json.loads(out.read_text())) == {"ray_mae_m"}
    run = CliRunner().invoke(app, ["evaluate-perception", "--perception", str(ray_cnn), "--data", str(tiny_dataset),
                                   "--plot", str(plot)])
    assert run.exit_code == 2 and "is a ray CNN; it predicts no masks" in run.output


@pytest.mark.parametrize("args, message", [
    (["--task", "segmentation", "--loss", "wasserstein", "--ground-matrix", "{bad}"],
     "error: {bad}: matrix[1][1] (road->road) is 0.5; a correct prediction must cost 0"),
    (["--task", "segmentation", "--loss", "wasserstein"], "error: --loss wasserstein: give the ground matrix D"),
    (["--task", "segmentation", "--loss", "hinge"],
     "error: --loss: must be one of ce, wasserstein, wasserstein-learned"),
    (["--task", "pixels"], "error: --task: must be one of rays, segmentation, joint, oracle-rays, not 'pixels'"),
    (["--loss", "ce"], "error: --loss: for segmenters only (--task segmentation, joint or oracle-rays, or a [segnet] recipe)"),
    (["--task", "segmentation", "--ground-matrix", "{good}"], "error: --ground-matrix: the ce loss has no ground"),
])
def test_bad_segmenter_options_fail_in_one_line(tmp_path, args, message):
    bad = tmp_path / "bad.toml"
    text = GROUND.read_text().replace("[0.4, 0.0, 0.2, 0.2, 0.6, 0.7]", "[0.4, 0.5, 0.2, 0.2, 0.6, 0.7]")
    bad.write_text(text)
    args = [a.format(bad=bad, good=GROUND) for a in args]
    run = CliRunner().invoke(app, ["train-perception", "--data", str(tmp_path / "none"), "--out",
                                   str(tmp_path / "out"), *args])
    assert run.exit_code == 2, run.output
    assert message.format(bad=bad) in run.output
    assert "Traceback" not in run.output


def test_the_actor_critic_trains_the_shared_trunk_but_not_its_batch_norm_statistics():
    from racing.perception.segmentation.ground_learning import train_actor_critic

    torch.manual_seed(0)
    model = SegNet(SMALL)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    stats = train_actor_critic(model, LearnedGroundConfig(rl_steps=40, rl_episode_steps=30), seed=0)
    after = model.state_dict()
    assert stats["steps"] >= 40 and stats["trunk_relative_change"] > 0
    assert not torch.equal(before["encoder.0.0.weight"], after["encoder.0.0.weight"])
    for name in before:
        if "running_" in name or name.startswith(("decoder", "classifier")):
            assert torch.equal(before[name], after[name]), name
    frozen = SegNet(SMALL)
    before = {k: v.clone() for k, v in frozen.state_dict().items()}
    stats = train_actor_critic(frozen, LearnedGroundConfig(rl_steps=40, rl_episode_steps=30, trunk_lr_scale=0.0),
                               seed=0)
    assert stats["trunk_relative_change"] == 0.0
    assert all(torch.equal(before[k], v) for k, v in frozen.state_dict().items())
    assert all(p.requires_grad for p in frozen.parameters())

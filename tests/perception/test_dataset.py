import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from racing.perception.common.collect import CollectConfig
from racing.perception.common.dataset import DatasetError, load_split, random_subset, read_manifest, write_manifest, write_shard
from tests.perception.conftest import TINY, collect_tiny

pytestmark = pytest.mark.slow  # the tiny dataset every test here reads is collected by driving


def test_manifest_and_arrays(tiny_dataset):
    manifest = read_manifest(tiny_dataset)
    assert [s["file"] for s in manifest["shards"]] == ["train-00000.npz", "train-00001.npz", "dev-00000.npz",
                                                        "test-00000.npz"]
    assert len(manifest["ray_angles_deg"]) == 19 and manifest["n_actions"] == 2
    train = load_split(tiny_dataset, "train")
    assert len(train) == 96
    assert train.frames.shape == (96, 3, 64, 64) and train.frames.dtype == np.uint8
    assert train.segmentation.shape == (96, 64, 64)
    assert train.sonar.shape == (96, 19) and 0.0 <= train.sonar.min() and train.sonar.max() <= 1.0
    assert train.action_grad.shape == (96, 2, 19) and np.abs(train.action_grad).sum() > 0
    assert set(train.track) <= {"Sweepfield", "procedural-0", "procedural-technical-0"}
    assert set(load_split(tiny_dataset, "test").track) == {"Harbour"}
    # frames are a moving stack, not one frame three times
    assert any(not np.array_equal(f[0], f[2]) for f in train.frames)


def test_perturbations_leave_the_ideal_line(tiny_dataset):
    train = load_split(tiny_dataset, "train")
    assert np.abs(train.action - train.teacher_action).max() > 0.1
    assert np.abs(train.pose[:, 1]).max() > 0.2  # off-centre states, as start poses and drifts give


def test_same_seed_same_shards_and_resume_rewrites_a_lost_shard(tiny_dataset, tmp_path):
    directory = tmp_path / "copy"
    shutil.copytree(tiny_dataset, directory)
    (directory / "train-00001.npz").unlink()
    collect_tiny(directory)
    for name in ("train-00000.npz", "train-00001.npz"):
        with np.load(tiny_dataset / name) as a, np.load(directory / name) as b:
            for key in a.files:
                np.testing.assert_array_equal(a[key], b[key])


def test_resume_with_other_options_is_refused(tiny_dataset, tmp_path):
    directory = tmp_path / "copy"
    shutil.copytree(tiny_dataset, directory)
    with pytest.raises(DatasetError, match="different config"):
        collect_tiny(directory, replace(TINY, seed=1))


def test_truncated_and_mismatched_shards_are_named(tiny_dataset, tmp_path):
    directory = tmp_path / "copy"
    shutil.copytree(tiny_dataset, directory)
    shard = directory / "dev-00000.npz"
    shard.write_bytes(shard.read_bytes()[:1000])
    with pytest.raises(DatasetError, match="dev-00000.npz: shard does not match its checksum"):
        load_split(directory, "dev")
    manifest = json.loads((directory / "manifest.json").read_text())
    del manifest["shards"][2]["sha256"]
    manifest["format_version"] = 1  # read without checksums
    (directory / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="dev-00000.npz: shard is truncated or corrupt"):
        load_split(directory, "dev")
    manifest["shards"][0]["rows"] = 50
    (directory / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"train-00000.npz: array 'frames' is uint8\[48, 3, 64, 64\], the manifest says uint8\[50"):
        load_split(directory, "train")
    with pytest.raises(DatasetError, match="no manifest"):
        load_split(tmp_path, "train")


def test_held_out_tracks_cannot_be_training_data(tmp_path):
    with pytest.raises(DatasetError, match="'meadow' is a dev track"):
        collect_tiny(tmp_path, replace(TINY, train_tracks=("meadow",)))


def test_procedural_frames_split_the_pool_among_the_styles():
    default = CollectConfig(train_tracks=("sweepfield",), procedural_tracks=4)
    assert default.sources("train") == ["sweepfield", "procedural:0", "procedural:1",
                                        "procedural:technical:0", "procedural:technical:1"]
    three = CollectConfig(train_tracks=(), procedural_tracks=7, procedural_styles=("flowing", "technical", "circuit"))
    assert three.sources("train") == ["procedural:0", "procedural:1", "procedural:technical:0",
                                      "procedural:technical:1", "procedural:circuit:0", "procedural:circuit:1",
                                      "procedural:circuit:2"]
    with pytest.raises(ValueError, match="procedural_styles"):
        CollectConfig(procedural_styles=("curvy",))


def test_a_shard_copied_over_another_is_refused(tiny_dataset, tmp_path):
    directory = tmp_path / "copy"
    shutil.copytree(tiny_dataset, directory)
    shutil.copyfile(directory / "dev-00000.npz", directory / "train-00000.npz")
    with pytest.raises(DatasetError, match="train-00000.npz: shard does not match its checksum in the manifest"):
        load_split(directory, "train")


@pytest.mark.parametrize("key, value, message", [
    ("sonar", np.nan, "array 'sonar' has a NaN or infinite value in row 3"),
    ("sonar", 2.0, "array 'sonar' holds rays outside"),
    ("action_grad", np.inf, "array 'action_grad' has a NaN or infinite value in row 3"),
])
def test_non_finite_shard_values_are_named(tiny_dataset, tmp_path, key, value, message):
    directory = tmp_path / "copy"
    shutil.copytree(tiny_dataset, directory)
    with np.load(directory / "dev-00000.npz") as archive:
        arrays = {name: archive[name] for name in archive.files}
    arrays[key][3] = value
    manifest = read_manifest(directory)
    manifest["shards"][2]["sha256"] = write_shard(directory / "dev-00000.npz", arrays)
    write_manifest(directory, manifest)
    with pytest.raises(DatasetError, match=message):
        load_split(directory, "dev")


def test_a_random_subset_is_seeded_in_order_and_all_rows_by_default(tiny_dataset):
    train = load_split(tiny_dataset, "train")
    n = len(train) // 2
    a, b = random_subset(train, n, seed=3), random_subset(train, n, seed=3)
    assert len(a) == n and np.array_equal(a.frames, b.frames) and np.array_equal(a.sonar, b.sonar)
    rows = [int(np.flatnonzero((train.sonar == row).all(1))[0]) for row in a.sonar]
    assert rows == sorted(rows)  # the rows keep their order: episodes stay contiguous
    assert not np.array_equal(random_subset(train, n, seed=4).sonar, a.sonar)
    assert random_subset(train, 0, seed=3) is train and random_subset(train, len(train), seed=3) is train

"""Files that must not be trusted: the gaps left by tests/model. A model file that would run code
if unpickled, datasets and episodes of another version, another product or another index."""

from __future__ import annotations

import json
import os

import h5py
import numpy as np
import pytest
import torch

from ihvs.cli import main
from ihvs.collect import CollectSettings, collection_meta
from ihvs.dataset import META_FILE, Dataset, DatasetWriter, Episode, FrameLog, episode_name, read_episode
from ihvs.errors import CheckpointError, DataError


class _Payload:
    """Unpickling this runs a shell command that leaves a marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_model_file_that_would_run_code_is_refused_without_running_it(tmp_path, sim_cell_path, product_path, capsys):
    from ihvs.model import IhvsModel

    marker, path = tmp_path / "ran", tmp_path / "evil.safetensors"
    torch.save({"weights": _Payload(marker)}, path)
    with pytest.raises(CheckpointError, match="not a readable model file"):
        IhvsModel.load(path)
    argv = ["eval", "--cell", str(sim_cell_path), "--product", str(product_path("led_package")), "--model", str(path),
            "--trials", "1", "--sequences", "0", "--json", str(tmp_path / "r.json")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "not a readable model file" in err and "Traceback" not in err
    assert not marker.exists(), "code from the file was executed"
    copy = tmp_path / "evil.pt"
    copy.write_bytes(path.read_bytes())
    torch.load(copy, weights_only=False)  # the payload is live: unpickling the same bytes does run it
    assert marker.exists()


def _episode(index: int, steps: int = 2) -> Episode:
    frames = FrameLog(np.zeros((steps + 1, 8, 8, 3), np.uint8), np.zeros((steps + 1, 6)), np.arange(steps + 1) / 2.0,
                      np.arange(steps + 1), np.arange(steps + 1) / 2.0)
    inhand = FrameLog(np.zeros((1, 8, 8, 3), np.uint8), np.zeros((1, 6)), np.zeros(1), np.zeros(1, np.int64), np.zeros(1))
    return Episode(index, 1.0, 1, np.zeros(6), 0.5, frames, inhand, np.zeros((steps, 6)), np.zeros((steps, 6)), np.zeros(steps),
                   np.zeros(steps), np.zeros(steps), np.zeros((steps, 2), bool))


@pytest.fixture
def dataset(tmp_path, sim_cell_config, led_config):
    writer = DatasetWriter(tmp_path / "data", collection_meta(sim_cell_config, led_config, 0, 2, CollectSettings()))
    for index in range(2):
        writer.write(_episode(index))
    return tmp_path / "data"


def test_a_dataset_of_another_format_version_is_refused(dataset):
    meta = json.loads((dataset / META_FILE).read_text())
    meta["version"] = 99
    (dataset / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(DataError, match="dataset format version 99, this ihvs reads 1"):
        Dataset(dataset)


def test_an_episode_of_another_version_or_not_an_episode_is_refused(dataset):
    path = dataset / episode_name(1)
    with h5py.File(path, "r+") as f:
        f.attrs["version"] = 99
    with pytest.raises(DataError, match="episode format version 99"):
        read_episode(path)
    with h5py.File(path, "w") as f:
        f.create_dataset("images", data=np.zeros(3))
    with pytest.raises(DataError, match="not an ihvs episode file"):
        Dataset(dataset).episode(1)


def test_an_episode_under_another_index_is_refused(dataset):
    os.replace(dataset / episode_name(1), dataset / episode_name(5))
    with pytest.raises(DataError, match="holds episode 1, not 5"):
        Dataset(dataset).episode(5)


def test_training_on_data_of_another_product_is_refused(dataset, product_path):
    from ihvs.config import load_product
    from ihvs.training import TrainRequest, train_ihvs

    request = TrainRequest(data=dataset, out=dataset.parent / "m.safetensors", product=load_product(product_path("cable_package")))
    with pytest.raises(DataError, match="collected for product 'led_package', not 'cable_package'"):
        train_ihvs(request)
    assert not (dataset.parent / "m.safetensors").exists()


def test_resuming_into_a_dataset_of_another_product_is_refused(dataset, sim_cell_config, product_path):
    from ihvs.config import load_product

    cable = load_product(product_path("cable_package"))
    with pytest.raises(DataError, match="different settings .*product"):
        DatasetWriter(dataset, collection_meta(sim_cell_config, cable, 0, 2, CollectSettings()), resume=True)
    assert Dataset(dataset).product().name == "led_package"


def test_a_dataset_from_before_the_retry_settings_still_resumes(dataset, sim_cell_config, led_config):
    meta = json.loads((dataset / META_FILE).read_text())
    for key in ("retry", "watch_hz", "max_frame_delay_s", "max_displacement_mm"):
        del meta["cell"]["control"][key]  # what an older ihvs wrote
    (dataset / META_FILE).write_text(json.dumps(meta))
    writer = DatasetWriter(dataset, collection_meta(sim_cell_config, led_config, 0, 3, CollectSettings()), resume=True)
    assert writer.completed() == [0, 1] and writer.meta["episodes"] == 3
    changed = sim_cell_config.model_copy(update={"arm": sim_cell_config.arm.model_copy(update={"protective_stop_force_n": 30.0})})
    with pytest.raises(DataError, match="cell.arm.protective_stop_force_n"):
        DatasetWriter(dataset, collection_meta(changed, led_config, 0, 3, CollectSettings()), resume=True)

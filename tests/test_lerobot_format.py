"""Datasets in LeRobot's v3.0 layout, as LeRobot 0.4.4 reads them: the task texts, the statistics, the
episode table's columns, and camera images as LeRobot `image` features (and our own round trip)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from spikepingpong.data.dataset import QUANTILES, DatasetError, EpisodeDataset, EpisodeWriter, read_tasks
from spikepingpong.data.images import IMAGE_KEY, ImageColumn, decode, encode

TASKS = ["return the ball to region A", "return the ball to region B", "return the ball to region C"]


def _frames(n: int, v: float, image: ImageColumn | None = None) -> dict:
    rng = np.random.default_rng(int(abs(v) * 10))
    out = {"timestamp": np.arange(n) * 0.004, "observation.state": (v + rng.normal(size=(n, 6))).astype(np.float32)}
    if image is not None:
        out[IMAGE_KEY] = image
    return out


def _image(seed: int, w: int = 32, h: int = 24) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = np.zeros((h, w, 3), np.uint8)
    base[:, :, 0] = np.linspace(0, 255, w, dtype=np.uint8)  # smooth, so JPEG keeps it close
    base[:, :, 1] = 40 * seed % 256
    base[:, :, 2] = rng.integers(0, 256)
    return base


def _column(n: int, seed: int) -> ImageColumn:
    jpegs = [encode(_image(seed + j), (32, 24)) for j in range(3)]
    index = np.minimum(np.arange(n) // 3, 2)  # a new frame every third row, as 60 Hz frames in 250 Hz rows
    return ImageColumn(jpegs, index, (32, 24))


def test_tasks_are_the_index_of_tasks_parquet_as_lerobot_reads_it(tmp_path):
    pd = pytest.importorskip("pandas")
    w = EpisodeWriter(tmp_path / "ds")
    for i, task in enumerate([TASKS[0], TASKS[1], TASKS[0], TASKS[2]]):
        w.add_episode(_frames(5, i), task, {"outcome": "success"})
    tasks = pd.read_parquet(tmp_path / "ds" / "meta" / "tasks.parquet")  # lerobot.datasets.utils.load_tasks
    assert list(tasks.columns) == ["task_index"]
    # LeRobotDataset.__getitem__: item["task"] = self.meta.tasks.iloc[task_idx].name
    ds = EpisodeDataset(tmp_path / "ds")
    for i in range(len(ds)):
        task_idx = int(ds.frames(i).column("task_index")[0].as_py())
        assert tasks.iloc[task_idx].name == ds.episode(i)["tasks"][0]
    assert tasks.loc[TASKS[2]].task_index == 2  # and the writer's lookup, tasks.loc[task].task_index
    assert ds.tasks() == TASKS


def test_datasets_written_the_old_way_still_read_and_continue(tmp_path):
    w = EpisodeWriter(tmp_path / "ds")
    w.add_episode(_frames(5, 1), TASKS[1], {"outcome": "a"})
    w.add_episode(_frames(5, 2), TASKS[0], {"outcome": "b"})
    path = tmp_path / "ds" / "meta" / "tasks.parquet"
    pq.write_table(pa.table({"task_index": [0, 1], "task": [TASKS[1], TASKS[0]]}), path)  # before v3.0's index
    assert read_tasks(path) == [TASKS[1], TASKS[0]]
    w2 = EpisodeWriter(tmp_path / "ds")
    w2.add_episode(_frames(5, 3), TASKS[2], {"outcome": "c"})
    assert EpisodeDataset(tmp_path / "ds").tasks() == [TASKS[1], TASKS[0], TASKS[2]]
    pq.write_table(pa.table({"task_index": [0, 5]}), path)
    with pytest.raises(DatasetError, match="no task text"):
        read_tasks(path)


def test_stats_have_lerobots_keys_and_its_aggregate_of_episode_quantiles(tmp_path):
    w = EpisodeWriter(tmp_path / "ds")
    eps = [_frames(n, v) for n, v in ((50, 0.0), (80, 3.0), (20, -2.0))]
    for i, f in enumerate(eps):
        w.add_episode(f, TASKS[i], {"outcome": "x"})
    stats = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())["observation.state"]
    assert set(stats) == {"min", "max", "mean", "std", "count", *QUANTILES}
    counts = np.array([len(f["timestamp"]) for f in eps])
    for q, level in QUANTILES.items():  # lerobot.datasets.compute_stats.aggregate_feature_stats
        per_ep = np.array([np.quantile(f["observation.state"].astype(float), level, axis=0) for f in eps])
        np.testing.assert_allclose(stats[q], (per_ep * counts[:, None]).sum(0) / counts.sum(), rtol=1e-9)
    allv = np.concatenate([f["observation.state"] for f in eps]).astype(float)
    np.testing.assert_allclose(stats["mean"], allv.mean(0), rtol=1e-9)
    np.testing.assert_allclose(stats["std"], allv.std(0), rtol=1e-6)
    assert stats["count"] == [150] * 6
    # a continued dataset whose sums predate the quantiles rebuilds them from its frames, exactly
    sums = tmp_path / "ds" / "meta" / "stats_sums.json"
    old = json.loads(sums.read_text())
    for s in old["sums"].values():
        for q in QUANTILES:
            s.pop(q, None)
    sums.write_text(json.dumps(old))
    EpisodeWriter(tmp_path / "ds").add_episode(_frames(10, 1.0), TASKS[0], {"outcome": "x"})
    again = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())["observation.state"]
    eps.append(_frames(10, 1.0))
    counts = np.array([len(f["timestamp"]) for f in eps])
    per_ep = np.array([np.quantile(f["observation.state"].astype(float), 0.5, axis=0) for f in eps])
    np.testing.assert_allclose(again["q50"], (per_ep * counts[:, None]).sum(0) / counts.sum(), rtol=1e-9)


def test_the_episode_table_has_lerobots_columns(tmp_path):
    w = EpisodeWriter(tmp_path / "ds")
    w.add_episode(_frames(5, 1), TASKS[0], {"outcome": "a"})
    w.add_episode(_frames(7, 2), TASKS[1], {"outcome": "b"})
    t = pq.read_table(tmp_path / "ds" / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    lerobot = {"episode_index": pa.int64(), "length": pa.int64(), "data/chunk_index": pa.int64(),
               "data/file_index": pa.int64(), "dataset_from_index": pa.int64(), "dataset_to_index": pa.int64(),
               "meta/episodes/chunk_index": pa.int64(), "meta/episodes/file_index": pa.int64(),
               "tasks": pa.list_(pa.string())}
    for name, typ in lerobot.items():
        assert t.schema.field(name).type == typ, name
    assert t.column("dataset_from_index").to_pylist() == [0, 5]
    assert t.column("dataset_to_index").to_pylist() == [5, 12]
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["total_frames"] == 12 and info["total_episodes"] == 2 and info["codebase_version"] == "v3.0"
    for name in ("index", "episode_index", "frame_index", "timestamp", "task_index"):
        assert name in info["features"]
    # every data file holds exactly the features info.json lists (LeRobot casts each file to them)
    assert set(pq.read_schema(tmp_path / "ds" / "data" / "chunk-000" / "file-001.parquet").names) == \
        set(info["features"])


def test_a_key_only_newer_episodes_carry_is_kept(tmp_path):
    w = EpisodeWriter(tmp_path / "ds")
    w.add_episode(_frames(5, 1), TASKS[0], {"outcome": "a"})
    w.add_episode(_frames(5, 2), TASKS[0], {"outcome": "b", "camera_calibration": "{\"K\": 1}"})
    rows = EpisodeDataset(tmp_path / "ds").episode_rows()
    assert rows[0].get("camera_calibration") is None and rows[1]["camera_calibration"] == "{\"K\": 1}"


def test_adding_an_episode_does_not_redo_the_rows_already_written(tmp_path, monkeypatch):
    """The episode table is rewritten (atomically) after each episode; the rows already in it are not made
    JSON-safe again each time: the Python work per episode does not grow with the dataset (it did: at a few
    thousand episodes, rewriting the table took as long as simulating the episode). A writer that continues
    a dataset gives the same table as one that wrote it all."""
    import spikepingpong.data.dataset as D

    calls = []
    real = D.json_safe
    monkeypatch.setattr(D, "json_safe", lambda obj: calls.append(1) or real(obj))

    def one_more(w, i):
        calls.clear()
        w.add_episode(_frames(3, i), TASKS[i % 3], {"outcome": "x", "shot": i, **({"late": i} if i > 5 else {})})
        return len(calls)

    w = EpisodeWriter(tmp_path / "ds")
    per_episode = [one_more(w, i) for i in range(12)]
    assert per_episode[-1] == per_episode[2]  # episode 12 costs what episode 3 did
    again = EpisodeWriter(tmp_path / "ds")
    one_more(again, 12)
    rows = EpisodeDataset(tmp_path / "ds").episode_rows()
    assert [r["shot"] for r in rows] == list(range(13))
    assert [r.get("late") for r in rows] == [None] * 6 + list(range(6, 13))
    whole = EpisodeWriter(tmp_path / "whole")  # the same 13 episodes by one writer: the same table
    for i in range(13):
        one_more(whole, i)
    table = "meta/episodes/chunk-000/file-000.parquet"
    assert pq.read_table(tmp_path / "ds" / table).equals(pq.read_table(tmp_path / "whole" / table))


def test_a_writer_that_lists_at_intervals_lists_the_rest_when_asked(tmp_path):
    with pytest.raises(ValueError, match="list_every_s"):
        EpisodeWriter(tmp_path / "bad", list_every_s=float("nan"))
    w = EpisodeWriter(tmp_path / "ds", list_every_s=1e9)
    for i in range(3):
        w.add_episode(_frames(4, i), TASKS[0], {"outcome": "x", "shot": i})
    assert len(EpisodeDataset(tmp_path / "ds")) == 1 and w.total_episodes == 3  # the first, then deferred
    w.write_meta_if_stale()
    ds = EpisodeDataset(tmp_path / "ds")
    assert [r["shot"] for r in ds.episode_rows()] == [0, 1, 2] and ds.info["total_episodes"] == 3
    now = EpisodeWriter(tmp_path / "now")  # the default lists every episode at once
    for i in range(3):
        now.add_episode(_frames(4, i), TASKS[0], {"outcome": "x", "shot": i})
        assert len(EpisodeDataset(tmp_path / "now")) == i + 1
    table = "meta/episodes/chunk-000/file-000.parquet"
    assert pq.read_table(tmp_path / "ds" / table).equals(pq.read_table(tmp_path / "now" / table))


def test_a_writer_stopped_inside_an_episode_lists_nothing_more_and_the_dataset_reopens_whole(tmp_path, monkeypatch):
    """A stop (Ctrl-C) between the running sums and the episode's row leaves the writer's state half-changed:
    it must not be written (the episode, appended again by the next writer, would count twice), and the
    writer refuses more episodes; a writer opened again continues to the stats of an uninterrupted run."""
    import spikepingpong.data.dataset as D

    w = EpisodeWriter(tmp_path / "ds", list_every_s=1e9)
    w.add_episode(_frames(4, 0), TASKS[0], {"outcome": "x"})
    w.add_episode(_frames(5, 1), TASKS[0], {"outcome": "x"})  # deferred: not listed yet
    real = D.EpisodeWriter._add_row

    def stopped(self, row, before):
        raise KeyboardInterrupt("stopped")

    monkeypatch.setattr(D.EpisodeWriter, "_add_row", stopped)
    with pytest.raises(KeyboardInterrupt):
        w.add_episode(_frames(6, 2), TASKS[0], {"outcome": "x"})
    monkeypatch.setattr(D.EpisodeWriter, "_add_row", real)
    w.write_meta_if_stale()  # what a session does on its way out: nothing, from a broken writer
    assert len(EpisodeDataset(tmp_path / "ds")) == 1
    with pytest.raises(DatasetError, match="stopped in the middle"):
        w.add_episode(_frames(6, 2), TASKS[0], {"outcome": "x"})
    again = EpisodeWriter(tmp_path / "ds")
    for i, n in ((1, 5), (2, 6)):
        again.add_episode(_frames(n, i), TASKS[0], {"outcome": "x"})
    whole = EpisodeWriter(tmp_path / "whole")
    for i, n in ((0, 4), (1, 5), (2, 6)):
        whole.add_episode(_frames(n, i), TASKS[0], {"outcome": "x"})
    for name in ("stats.json", "info.json"):
        assert (tmp_path / "ds" / "meta" / name).read_text() == (tmp_path / "whole" / "meta" / name).read_text()


def test_images_are_lerobot_image_features_that_round_trip(tmp_path):
    w = EpisodeWriter(tmp_path / "ds")
    cols = [_column(10, 1), _column(7, 5)]
    for i, c in enumerate(cols):
        w.add_episode(_frames(len(c), i, c), TASKS[i], {"outcome": "x"})
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert info["features"][IMAGE_KEY] == {"dtype": "image", "shape": [24, 32, 3],
                                           "names": ["height", "width", "channels"]}
    t = pq.read_table(tmp_path / "ds" / "data" / "chunk-000" / "file-000.parquet")
    # Hugging Face datasets' Image storage, which LeRobot decodes with PIL
    assert t.schema.field(IMAGE_KEY).type == pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    import io

    from PIL import Image

    row = t.column(IMAGE_KEY)[4].as_py()
    pil = np.asarray(Image.open(io.BytesIO(row["bytes"])).convert("RGB"))
    np.testing.assert_array_equal(pil, decode(cols[0].images[cols[0].index[4]]))
    ds = EpisodeDataset(tmp_path / "ds")
    back = ds.images(1, IMAGE_KEY)
    assert back.row_bytes() == cols[1].row_bytes()  # the exact JPEGs, each row's
    arr = ds.array(0, IMAGE_KEY)
    assert arr.shape == (10, 24, 32, 3) and arr.dtype == np.uint8
    assert np.abs(arr[0].astype(int) - _image(1)[:, :, ::-1]).mean() < 4  # RGB, close to the BGR original
    # per-channel stats in LeRobot's image form: (3, 1, 1) in 0..1, counted in images
    st = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())[IMAGE_KEY]
    assert np.asarray(st["mean"]).shape == (3, 1, 1) and st["count"] == [17]
    pixels = np.concatenate([ds.array(i, IMAGE_KEY).reshape(-1, 3) for i in range(2)]).astype(float) / 255
    np.testing.assert_allclose(np.asarray(st["mean"]).ravel(), pixels.mean(0), atol=1e-9)
    np.testing.assert_allclose(np.asarray(st["max"]).ravel(), pixels.max(0), atol=1e-9)
    # the sums continue across writers exactly as one run would write them
    before = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())
    (tmp_path / "ds" / "meta" / "stats_sums.json").unlink()  # rebuilt from the frames, images included
    w2 = EpisodeWriter(tmp_path / "ds")
    w2.write_meta_if_stale()
    after = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())
    np.testing.assert_allclose(np.asarray(after[IMAGE_KEY]["std"]), np.asarray(before[IMAGE_KEY]["std"]), rtol=1e-9)
    with pytest.raises(DatasetError, match="features"):  # an episode without the images is refused
        w2.add_episode(_frames(5, 9), TASKS[0], {"outcome": "x"})


def test_image_column_survives_the_staging_arrays():
    c = _column(11, 3)
    back = ImageColumn.from_arrays(c.to_arrays("images/k"), "images/k")
    assert back.row_bytes() == c.row_bytes() and back.size == c.size
    with pytest.raises(ValueError, match="row indices"):
        ImageColumn(c.images, [0, 5], c.size)
    with pytest.raises(ValueError, match="uint8 colour image"):
        encode(np.zeros((4, 4), np.uint8), (16, 16))


def test_real_lerobot_opens_a_dataset_when_installed(tmp_path):
    """Runs only where lerobot is installed (it is not a dependency: it pins another torch)."""
    lr = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    w = EpisodeWriter(tmp_path / "ds")
    for i in range(3):
        c = _column(9, i)
        w.add_episode(_frames(9, i, c), TASKS[i], {"outcome": "x"})
    ds = lr.LeRobotDataset(repo_id="local/spikepingpong", root=tmp_path / "ds")
    assert len(ds) == 27
    assert [ds[9 * i]["task"] for i in range(3)] == TASKS
    assert tuple(ds[0][IMAGE_KEY].shape) == (3, 24, 32)


@pytest.mark.slow
def test_collect_records_the_image_the_controller_had_at_each_row(tmp_path, capsys):
    from spikepingpong.cli import main
    from spikepingpong.runtime.session import SessionConfig, SessionRunner

    out = tmp_path / "ds"
    args = ["collect", "--episodes", "1", "--out", str(out), "--no-spike", "--no-progress", "--workers", "0",
            "--seed", "3"]
    assert main(args + ["--images", "--image-size", "96x72"]) == 0
    ds = EpisodeDataset(out)
    assert ds.info["features"][IMAGE_KEY]["shape"] == [72, 96, 3]
    col = ds.images(0, IMAGE_KEY)
    t = ds.array(0, "timestamp")
    # the same shot again, in memory: which frame had arrived by each row's time
    run = SessionRunner(SessionConfig(shots=1, seed=3, spike=False, measure_spikes=False,
                                      system2=ds.episode(0)["system2"], image_size=(96, 72))).run_shot(0).run
    t0 = run.cycles.t[0]
    arrived = np.array([f.t_arrival for f in run.frames]) - t0
    assert len(col.images) == len(run.frames) + 1  # every frame once, and the black one before the first
    for j in range(0, len(t), 7):
        k = int(np.searchsorted(arrived, t[j] + 1e-9, side="right")) - 1
        if k < 0:
            assert decode(col.images[col.index[j]]).max() == 0
        else:
            assert col.images[col.index[j]] == run.images.jpegs[k]
    # a frame shows the scene (the table, the arm), not a black image
    assert decode(col.images[-1]).mean() > 20
    # an append without images, a different size, or images from the camera model are refused clearly
    assert main(args) == 2
    assert "recorded with camera images" in capsys.readouterr().err
    assert main(args + ["--images", "--image-size", "64x48"]) == 2
    assert "--image-size" in capsys.readouterr().err
    assert main(args + ["--images", "--camera", "model"]) == 2
    assert "camera model draws no images" in capsys.readouterr().err
    assert main(args + ["--image-size", "96x72"]) == 2
    assert "give --images too" in capsys.readouterr().err

"""Shots as tasks (runtime/parallel.py): the same results on 1 and 2 Dask workers and in this process,
byte for byte in the dataset; a run cut short resumes from its finished shots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spikepingpong.atomic import json_safe
from spikepingpong.data.dataset import EpisodeDataset
from spikepingpong.packing import CompactPickle
from spikepingpong.runtime import parallel
from spikepingpong.runtime.parallel import PENDING, ClusterSpec, ParallelError, PendingRun, open_executor
from spikepingpong.runtime.session import SessionConfig, SessionRunner, make_recorder, run_session, seeded_part

CFG = SessionConfig(shots=6, seed=31, spike=True, measure_spikes=True)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _record(root: Path, executor=None, **kw):
    rec = make_recorder(root, CFG.scenario, CFG.seed)
    return run_session(CFG, recorder=rec, executor=executor, **kw)


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    root = tmp_path_factory.mktemp("one") / "ds"
    with open_executor(ClusterSpec(workers=1)) as ex:
        assert isinstance(ex, parallel.DaskExecutor) and ex.workers == 1
        res = _record(root, ex)
    return root, res


@pytest.mark.slow
def test_one_and_two_workers_give_identical_summaries_and_episode_files(one_worker, tmp_path):
    from distributed import LocalCluster

    root1, res1 = one_worker
    # two workers of a cluster that was already running (what --scheduler reaches)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      silence_logs=40) as cluster, \
            open_executor(ClusterSpec(scheduler=cluster.scheduler_address)) as ex:
        assert ex.workers == 2
        res2 = _record(tmp_path / "ds", ex)
    a, b = json.dumps(json_safe(seeded_part(res1.summary))), json.dumps(json_safe(seeded_part(res2.summary)))
    assert a == b
    assert [s.index for s in res2.shots] == list(range(6))
    files1, files2 = _files(root1), _files(tmp_path / "ds")
    assert files1.keys() == files2.keys() and files1 == files2  # byte-identical, the spike windows included
    assert any(k.startswith("spikes/") for k in files1) and not any(PENDING in k for k in files1)
    ds = EpisodeDataset(root1)
    assert [ds.episode(i)["shot"] for i in range(len(ds))] == list(range(6))


@pytest.mark.slow
def test_a_run_cut_short_resumes_to_the_same_dataset(one_worker, tmp_path, monkeypatch):
    root1, res1 = one_worker
    root = tmp_path / "ds"

    def crash(i, shot):
        if i == 2:
            raise KeyboardInterrupt("the driver was stopped")

    with pytest.raises(KeyboardInterrupt):
        _record(root, progress=crash)  # in this process
    assert len(EpisodeDataset(root)) == 3  # every finished shot was appended before the stop
    # a worker finished shot 4 but the driver never received it: it is in the pending folder only
    key = parallel.fingerprint(CFG)
    parallel.shot_task(CFG, 4, None, key, str(root / PENDING), make_recorder(root, CFG.scenario, CFG.seed).extra_meta,
                       False)
    parallel._RUNNERS.clear()
    # without --resume the interrupted run is refused (its finished shots are not thrown away)
    with pytest.raises(ParallelError, match="--resume"):
        _record(root)
    other = SessionConfig(**{**CFG.__dict__, "stroke": "random"})
    with pytest.raises(ParallelError, match="another configuration"):
        run_session(other, recorder=make_recorder(root, CFG.scenario, CFG.seed), resume=True)
    ran = []
    real = SessionRunner.run_shot

    def counted(self, i, targets=None):
        ran.append(i)
        return real(self, i, targets)

    monkeypatch.setattr(SessionRunner, "run_shot", counted)
    res = _record(root, resume=True)
    assert ran == [3, 5]  # 0-2 were appended, 4 was staged by its worker: only the rest ran
    assert _files(root) == _files(root1)
    assert not (root / PENDING).exists()
    assert json.dumps(json_safe(seeded_part(res.summary))) == json.dumps(json_safe(seeded_part(res1.summary)))
    with pytest.raises(ParallelError, match="nothing to resume"):
        _record(root, resume=True)


def test_pending_run_is_locked_and_refuses_another_range(tmp_path):
    run = PendingRun.open(tmp_path / "p", CFG, None, resume=False)
    with pytest.raises(ParallelError, match="another run is writing"):  # two runs never share a folder
        PendingRun.open(tmp_path / "p", CFG, None, resume=True)
    run.release()
    moved = SessionConfig(**{**CFG.__dict__, "first": 6})
    with pytest.raises(ParallelError, match="interrupted run was shots 0..5"):
        PendingRun.open(tmp_path / "p", moved, None, resume=True)
    assert PendingRun.stored(tmp_path / "p")["shots"] == 6
    with pytest.raises(ParallelError, match="nothing to resume"):
        PendingRun.open(tmp_path / "q", CFG, None, resume=True)
    assert not (tmp_path / "q").exists()  # a refused run leaves no folder


def test_cluster_spec_is_checked():
    with pytest.raises(ValueError, match="workers"):
        ClusterSpec(workers=-1)
    with pytest.raises(ValueError, match="tcp://HOST:PORT"):
        ClusterSpec(scheduler="localhost:8786")
    with open_executor(ClusterSpec(workers=0)) as ex:
        assert isinstance(ex, parallel.InProcess)
    assert parallel.default_workers() >= 1


@pytest.mark.slow
def test_a_stop_between_an_episodes_files_and_its_listing_resumes_cleanly(one_worker, tmp_path, monkeypatch):
    import spikepingpong.data.dataset as D
    import spikepingpong.runtime.session as S

    root1, _ = one_worker
    root = tmp_path / "ds"
    real = D.EpisodeWriter._write_meta
    calls = {"n": 0}
    monkeypatch.setattr(S, "LIST_EVERY_S", 0.0)  # each episode listed at once: the stop lands between two

    def stop_on_the_third(self):
        calls["n"] += 1
        if calls["n"] >= 3:  # the third episode's files (its spike window too) are in, its listing is not,
            raise KeyboardInterrupt("stopped mid-append")  # and a killed process writes nothing more
        real(self)

    monkeypatch.setattr(D.EpisodeWriter, "_write_meta", stop_on_the_third)
    with pytest.raises(KeyboardInterrupt):
        _record(root)
    monkeypatch.undo()
    assert len(EpisodeDataset(root)) == 2
    _record(root, resume=True)
    assert _files(root) == _files(root1)  # the staged spike file was still there to link


@pytest.mark.slow
def test_episodes_listed_in_batches_are_listed_on_a_stop_and_recovered_after_a_kill(one_worker, tmp_path,
                                                                                   monkeypatch):
    """A session lists its staged episodes at most every LIST_EVERY_S. A stop (an exception) lists the ones
    appended since, on its way out; a kill, which lists nothing more, leaves them in the pending store, and
    --resume lists them: either way the dataset ends byte-identical to a run that was never stopped."""
    import spikepingpong.data.dataset as D
    import spikepingpong.runtime.session as S

    root1, _ = one_worker
    monkeypatch.setattr(S, "LIST_EVERY_S", 1e9)  # after the first episode, nothing is listed until the end
    seen = []

    def stop_after_four(i, shot):
        seen.append(i)
        if len(seen) == 4:
            raise KeyboardInterrupt("stopped")

    stopped = tmp_path / "stopped"
    with pytest.raises(KeyboardInterrupt):
        _record(stopped, progress=stop_after_four)
    assert len(EpisodeDataset(stopped)) == 4  # listed on the way out, not only the first
    _record(stopped, resume=True)
    assert _files(stopped) == _files(root1)

    killed = tmp_path / "killed"
    real = D.EpisodeWriter._write_meta
    calls = {"n": 0}

    def dead_after_the_first(self):  # a process that is gone writes nothing more
        calls["n"] += 1
        if calls["n"] > 1:
            raise KeyboardInterrupt("killed")
        real(self)

    monkeypatch.setattr(D.EpisodeWriter, "_write_meta", dead_after_the_first)
    with pytest.raises(KeyboardInterrupt):
        _record(killed)
    monkeypatch.setattr(D.EpisodeWriter, "_write_meta", real)
    assert len(EpisodeDataset(killed)) == 1  # the other five were appended in memory, never listed
    _record(killed, resume=True)
    assert _files(killed) == _files(root1)


@pytest.mark.slow
def test_a_listing_that_fails_on_a_stop_leaves_the_first_error_in_front(tmp_path, monkeypatch):
    import spikepingpong.data.dataset as D
    import spikepingpong.runtime.session as S

    monkeypatch.setattr(S, "LIST_EVERY_S", 1e9)
    real = D.EpisodeWriter._write_meta
    calls = {"n": 0}

    def disk_full_after_the_first(self):
        calls["n"] += 1
        if calls["n"] > 1:
            raise OSError("no space left on device")
        real(self)

    def stop_at_the_third(i, shot):
        if i == 2:
            raise ValueError("the first error")

    monkeypatch.setattr(D.EpisodeWriter, "_write_meta", disk_full_after_the_first)
    with pytest.raises(ValueError, match="the first error") as info:
        _record(tmp_path / "ds", progress=stop_at_the_third)
    assert any("no space left" in n and "--resume" in n for n in info.value.__notes__)


def test_the_running_sums_are_rebuilt_when_they_lag_the_episode_table(tmp_path):
    from spikepingpong.data.dataset import ACCUMULATORS, EpisodeWriter

    def frames(n, v):
        return {"timestamp": np.arange(n) * 0.004, "observation.state": np.full((n, 6), v, np.float32)}

    w = EpisodeWriter(tmp_path / "ds")
    w.add_episode(frames(5, 1.0), "t", {"outcome": "a"})
    w.add_episode(frames(7, 2.0), "t", {"outcome": "b"})
    sums = tmp_path / "ds" / "meta" / ACCUMULATORS
    good = json.loads(sums.read_text())
    lagging = dict(good, episodes=1)  # as if the writer stopped after the table, before the sums
    sums.write_text(json.dumps(lagging))
    w2 = EpisodeWriter(tmp_path / "ds")
    w2.add_episode(frames(3, 3.0), "t", {"outcome": "c"})
    stats = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())
    assert stats["observation.state"]["count"][0] == 15
    assert stats["observation.state"]["mean"][0] == pytest.approx((5 * 1 + 7 * 2 + 3 * 3) / 15)


@pytest.mark.slow
def test_sim_egm_runs_here_whatever_executor_is_given():
    class NoCluster:
        workers = 2

        def run_shots(self, *a, **k):
            raise AssertionError("sim-egm shots were sent to a cluster")

    cfg = SessionConfig(shots=1, seed=3, backend="sim-egm", spike=False, measure_spikes=False)
    res = run_session(cfg, executor=NoCluster())
    assert len(res.shots) == 1 and len(res.shots[0].run.cycles.t) > 100


def test_a_runner_aims_where_the_asking_run_says():
    runner = SessionRunner(SessionConfig(shots=1, seed=5, spike=False, measure_spikes=False, targets="A"))
    try:
        assert runner.run_shot(2, "CD").run.target == "C"  # 2 % 2 = 0: the asking run's first region
    finally:
        runner.close()


@pytest.mark.slow
def test_a_stop_after_the_last_listing_leaves_tables_that_a_resume_completes(one_worker, tmp_path, monkeypatch):
    import spikepingpong.data.dataset as D
    import spikepingpong.runtime.session as S

    root1, _ = one_worker
    root = tmp_path / "ds"
    real = D.EpisodeWriter._write_meta
    calls = {"n": 0}
    monkeypatch.setattr(S, "LIST_EVERY_S", 0.0)

    def table_only_on_the_last(self):
        calls["n"] += 1
        if calls["n"] == 6:  # the last episode is listed; its stats, sums and info.json are not written
            D._atomic_table(self.root / D.EPISODES_PATH, D.pa.Table.from_pydict(self._columns))
        if calls["n"] >= 6:  # (and a killed process writes nothing more)
            raise KeyboardInterrupt("stopped after the listing")
        real(self)

    monkeypatch.setattr(D.EpisodeWriter, "_write_meta", table_only_on_the_last)
    with pytest.raises(KeyboardInterrupt):
        _record(root)
    monkeypatch.undo()
    assert len(EpisodeDataset(root)) == 6 and _files(root) != _files(root1)
    _record(root, resume=True)  # nothing left to run or append: the tables are brought up to date
    assert _files(root) == _files(root1)


def test_a_shots_step_logs_pickle_as_one_array_each_and_come_back_as_the_same_lists():
    import pickle

    from spikepingpong.runtime.loop import CycleLog

    rng = np.random.default_rng(0)
    log = CycleLog()
    for k in range(500):
        log.t.append(0.004 * k)
        for name in ("q", "qd", "cmd_q", "cmd_qd", "q_true"):
            getattr(log, name).append(rng.normal(size=6))
        log.compute_s.append(1e-4)
    log.q_true[3] = np.zeros(5)  # one odd shape: that list stays a list of its own arrays
    blob = pickle.dumps(log, protocol=pickle.HIGHEST_PROTOCOL)
    back = pickle.loads(blob)
    for name in ("t", "q", "qd", "cmd_q", "cmd_qd", "q_true", "compute_s"):
        a, b = getattr(log, name), getattr(back, name)
        assert type(b) is list and len(b) == len(a)
        assert all(np.array_equal(x, y) and np.shape(x) == np.shape(y) for x, y in zip(a, b, strict=True))
    back.q[0][0] = 99.0  # independent arrays, as the log's own were
    assert back.q[1][0] != 99.0 and log.q[0][0] != 99.0
    one_by_one = pickle.dumps(dict(vars(log)), protocol=pickle.HIGHEST_PROTOCOL)
    assert len(blob) < 0.8 * len(one_by_one)  # a header per array no longer


class _Log(CompactPickle):
    """A log with the compact pickle (at module level: pickle finds classes by name)."""


def test_compact_pickles_keep_what_plain_ones_keep():
    import copy
    import pickle

    a = _Log()
    a.scalars = [np.array(1.0), np.array(2.0)]  # 0-d arrays stay arrays
    a.objects = [np.array([None, 1], object), np.array([2, None], object)]
    a.same = [np.zeros(3), np.ones(3)]
    a.alias = a.same  # one list held twice stays one list
    x = np.arange(3.0)
    a.twice = [x, x]  # one array held twice stays one array
    for protocol in (0, 2, pickle.HIGHEST_PROTOCOL):
        b = pickle.loads(pickle.dumps(a, protocol=protocol))
        assert all(type(v) is np.ndarray and v.shape == () for v in b.scalars)
        assert [v.tolist() for v in b.objects] == [[None, 1], [2, None]]
        assert b.alias is b.same and b.twice[0] is b.twice[1]
    c = copy.copy(a)
    assert c.same is a.same and c.scalars is a.scalars  # still a shallow copy

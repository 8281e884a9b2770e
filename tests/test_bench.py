"""The benchmark: grid, store (atomic, resumable, schema-checked), executors (local, pool, Ray), tables."""

import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from dualmanip.bench.executor import run_local, run_ray, run_spec
from dualmanip.bench.grid import DYNAMIC_METHODS, STATIC_METHODS, EpisodeSpec, episodes, paper_cells
from dualmanip.bench.store import EpisodeRow, ResultStore, StoreError
from dualmanip.bench.tables import first_after_change, skipped_frames, table_i, table_ii, table_iii, wilson_interval
from dualmanip.errors import ConfigError, UnknownNameError
from dualmanip.methods.registry import METHODS

# 0.5 s of simulated time: the first plan (charged 6.376 s) never arrives, so every episode ends the same
# way for every run — a deterministic, cheap stand-in for a real episode through the real code path.
SHORT_S = 0.5
CFG = {"max_episode_s": SHORT_S}


def _row(task="block-placement", setting="static", method="dualmanip", seed=0, success=True, lat=()):
    return EpisodeRow(
        task,
        setting,
        method,
        seed,
        success,
        "ok" if success else "no",
        "finished",
        False,
        1.0,
        1.0,
        0,
        0,
        0,
        list(lat),
        [],
        [],
        [],
        {},
        {"mode": "measured"},
        {},
        "",
        "abc",
        "now",
    )


def test_the_paper_grid_has_tables_i_to_iii_cells_and_checks_names():
    cells = paper_cells()
    static = [c for c in cells if c[1] == "static"]
    assert len(static) == 6 * len(STATIC_METHODS)
    dyn = [c for c in cells if c[1] != "static" and c[2] != "clea-qwen"]
    assert len(dyn) == 3 * 2 * len(DYNAMIC_METHODS)
    assert {c[0] for c in dyn} == {"snake-placement", "toy-positioning", "block-placement"}
    assert {c[1] for c in cells if c[2] == "clea-qwen"} == {"single-change"}
    assert "open-loop" not in {c[2] for c in static}  # as in the paper
    specs = episodes(cells[:2], 3, seed_offset=10)
    assert [s.seed for s in specs] == [10, 10, 11, 11, 12, 12]  # trial-major
    for kind, kw in (("task", {"tasks": ["snake-placment"]}), ("method", {"methods": ["dualmanp"]})):
        with pytest.raises(UnknownNameError, match="Did you mean"):
            paper_cells(**kw)
        assert kind
    with pytest.raises(ConfigError):
        paper_cells(tasks=["ram-insertion"], settings=["continuous"])  # no such cell in the paper


def test_store_round_trips_ignores_duplicates_and_refuses_other_schemas_configs_and_garbage(tmp_path):
    p = tmp_path / "r.sqlite"
    st = ResultStore(p, CFG)
    a = _row(lat=[0.01, 0.02])
    assert st.add(a) and not st.add(_row(success=False))  # the same key: the first result stays
    assert st.rows() == [a] and st.keys() == {a.key}
    st.close()
    assert ResultStore(p, CFG).rows() == [a]  # reopened
    with pytest.raises(StoreError, match="another configuration"):
        ResultStore(p, {"max_episode_s": None})
    db = sqlite3.connect(p)
    db.execute("UPDATE meta SET value='dualmanip-bench/0' WHERE key='schema'")
    db.commit()
    db.close()
    with pytest.raises(StoreError, match="schema"):
        ResultStore(p, CFG)
    bad = tmp_path / "bad.sqlite"
    bad.write_bytes(b"not a database at all" * 100)
    with pytest.raises(StoreError, match="not a benchmark store"):
        ResultStore(bad, CFG)


def test_a_crashing_episode_is_recorded_as_a_failure_with_its_reason(monkeypatch):
    def boom():
        raise RuntimeError("the method blew up")

    monkeypatch.setitem(METHODS, "boom", boom)
    row = run_spec(EpisodeSpec("block-placement", "static", "boom", 0, SHORT_S))
    assert row.crashed and not row.success and "RuntimeError: the method blew up" in row.reason


def test_tables_count_successes_and_pool_the_means():
    rows = [_row("snake-placement", "static", "dualmanip", s, s < 2) for s in range(3)]
    rows += [_row("block-placement", "static", "dualmanip", s, True) for s in range(3)]
    rows += [_row("block-placement", "static", "rekep", s, s == 0) for s in range(3)]
    rows += [
        _row("block-placement", "single-change", m, 0, True, lat)
        for m, lat in (("dualmanip", [0.1, 0.3]), ("rekep", [0.05]))
    ]
    cats = {"general": ["snake-placement", "toy-positioning", "block-placement"], "assembly": ["ram-insertion"]}
    t1 = table_i(rows, cats)
    col = {h: j for j, h in enumerate(t1.header)}
    snake, toy, block, mean = t1.rows[:4]
    assert snake[col["DualManip (Ours)"]] == "2/3" and toy[col["DualManip (Ours)"]] == "—"
    assert block[col["ReKep"]] == "1/3" and mean[col["DualManip (Ours)"]] == "83.3%"  # 5 of 6
    assert col["DualManip (Ours)"] in t1.bold[2] and "**3/3**" in t1.markdown()
    assert "1/1" in table_ii(rows, cats["general"]).csv()
    assert t1.rows[4][0:2] == ["", "*95 % CI*"] and t1.rows[4][col["DualManip (Ours)"]] == "[44, 97]"
    t3 = table_iii(rows)
    j = t3.header.index("DualManip")
    assert t3.rows[2][j] == "200.0 ms" and t3.rows[4][j] == "2" and t3.rows[2][t3.header.index("ReKep")] == "50.0 ms"
    assert t3.rows[0][j] == "—" and t3.rows[1][j] == "0"  # these rows record no change, so no first update


def test_wilson_interval_matches_the_closed_form_and_stays_in_bounds():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(5, 6)
    assert abs(lo - 0.4365) < 1e-3 and abs(hi - 0.9699) < 1e-3  # 5/6 at 95 %
    for n in (1, 7, 15, 45):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_table_iii_takes_the_first_update_after_the_change_and_counts_skipped_frames():
    adapt = [  # frames at 10 Hz; the worker took 0.1, 0.2 (busy through 0.3 and 0.4), 0.5, then 1.2 (idle)
        {"frame_s": 0.1, "start_s": 0.1, "ready_s": 0.15, "latency_s": 0.05, "outcome": "approved"},
        {"frame_s": 0.2, "start_s": 0.2, "ready_s": 0.45, "latency_s": 0.25, "outcome": "approved"},
        {"frame_s": 0.5, "start_s": 0.5, "ready_s": 0.58, "latency_s": 0.08, "outcome": "approved"},
        {"frame_s": 1.2, "start_s": 1.2, "ready_s": 1.22, "latency_s": 0.02, "outcome": "approved"},
    ]
    row = replace(
        _row("block-placement", "single-change", "dualmanip", 0, True, [0.05, 0.25, 0.08, 0.02]),
        adaptations=adapt,
        timeline={"change_started_s": 0.3},
        config={"env": {"rates": {"camera_hz": 10.0}}},
    )
    assert first_after_change(row) == 0.08
    assert skipped_frames(row) == (2, 4)
    t3 = table_iii([row])
    j = t3.header.index("DualManip")
    assert t3.rows[0][j] == "80.0 ms" and t3.rows[1][j] == "1" and t3.rows[5][j] == "33%"


def test_a_log_gets_plain_progress_lines_with_an_eta():
    from dualmanip.commands.bench import _progress_line

    assert _progress_line(5, 20, 60.0) == "  5/20 episodes, 1.0 min, ETA 3.0 min"


def _bench(out: Path, *extra: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "dualmanip.cli",
        "bench",
        "-t",
        "block-placement",
        "-s",
        "static",
        "--trials",
        "1",
        "--max-episode-s",
        str(SHORT_S),
        "--out",
        str(out),
        *extra,
    ]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _stored(p: Path) -> list[tuple]:
    db = sqlite3.connect(p)
    rows = db.execute("SELECT task, setting, method, seed, success, reason, method_status FROM episodes").fetchall()
    db.close()
    return sorted(rows)


def test_killing_a_bench_run_and_restarting_it_gives_the_uninterrupted_store(tmp_path):
    whole = _bench(tmp_path / "whole")
    assert whole.wait(timeout=300) == 0, whole.stderr.read()
    expected = _stored(tmp_path / "whole" / "results.sqlite")
    assert len(expected) == len(STATIC_METHODS)

    store = tmp_path / "cut" / "results.sqlite"
    cut = _bench(tmp_path / "cut", "--workers", "2")
    deadline = time.time() + 300
    while time.time() < deadline:  # kill -9 as soon as some (not all) episodes are stored
        try:
            if store.exists() and 1 <= len(_stored(store)) < len(STATIC_METHODS):
                break
        except sqlite3.OperationalError:  # the file exists, its table not yet (the run is still starting)
            pass
        time.sleep(0.05)
    os.killpg(cut.pid, signal.SIGKILL)
    cut.wait()
    partial = _stored(store)
    assert 1 <= len(partial) < len(STATIC_METHODS), "the run was not cut mid-way"
    resumed = _bench(tmp_path / "cut")
    out, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert f"{len(partial)} already in" in out
    assert _stored(store) == expected  # nothing lost, nothing twice, the same results


def test_an_unreachable_ray_address_and_a_bad_store_are_one_line_errors(tmp_path):
    pytest.importorskip("ray")
    p = _bench(tmp_path, "--ray-address", "127.0.0.1:1")
    _, err = p.communicate(timeout=120)
    assert (
        p.returncode == 2 and err.startswith("dualmanip: error: cannot reach a Ray cluster") and "Traceback" not in err
    )
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.sqlite").write_text("garbage" * 200)
    p = _bench(tmp_path / "bad")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and "not a benchmark store" in err and "Traceback" not in err


def test_ray_executor_gives_the_local_executors_results():
    ray = pytest.importorskip("ray")
    specs = [EpisodeSpec("block-placement", "static", m, 0, SHORT_S) for m in ("dualmanip", "omnimanip")]
    local = sorted((r.key, r.success, r.reason, r.method_status) for r in run_local(specs, 1))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = sorted((r.key, r.success, r.reason, r.method_status) for r in run_ray(specs, "auto"))
    finally:
        ray.shutdown()
    assert remote == local and not any("crashed" in r[2] for r in remote)


@pytest.mark.slow
def test_bench_quick_runs_the_smoke_grid(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "dualmanip.cli", "bench", "--quick", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "quick" / "tables.md").exists() and (tmp_path / "quick" / "success.png").stat().st_size > 0
    assert len(_stored(tmp_path / "quick.sqlite")) == 4


def test_latency_methods_rejects_an_unknown_method_in_one_line():
    p = subprocess.run(
        [sys.executable, "-m", "dualmanip.cli", "latency", "--methods", "dualmanip,rekap"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2 and "unknown method 'rekap'" in p.stderr and "Did you mean" in p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.slow
def test_latency_side_by_side_times_each_method_and_gives_ratios_to_dualmanip():
    from dualmanip.bench.latency import render, side_by_side

    rep = side_by_side(("dualmanip", "omnimanip", "clea"), "block-placement", "single-change", 0, 20)
    m = rep["methods"]
    assert m["dualmanip"]["ratio_to_dualmanip"] == 1.0 and 1 <= m["dualmanip"]["adaptations"] <= 20
    assert m["omnimanip"]["adaptations"] >= 1 and m["omnimanip"]["mean_ms"] > 0
    assert m["clea"]["kind"] == "declared model latency"
    assert "× DualManip" in render(rep)


@pytest.mark.parametrize("args", [["-m", "dualmanp"], ["-t", "snake"], ["--trials", "0"]])
def test_bench_rejects_bad_names_and_numbers_in_one_line(tmp_path, args):
    p = subprocess.run(
        [sys.executable, "-m", "dualmanip.cli", "bench", "--out", str(tmp_path), *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr and p.stderr.strip()
    assert not (tmp_path / "results.sqlite").exists()  # nothing is created for a run that cannot start


@pytest.mark.slow
def test_per_stage_latency_times_consecutive_warm_started_frames():
    from dualmanip.geometric.checkpoint import default_path, load_checkpoint
    from dualmanip.geometric.evaluation.latency import measure

    ck = load_checkpoint(default_path("block fish"), expect_object="block fish")
    rep = measure(ck, "block-placement", "single-change", updates=3, threads=1)
    assert rep["updates"] == 3
    assert 0 <= rep["reinitialised"] <= 3
    assert rep["stages"]["total"]["median_ms"] > 0
    assert rep["reference_ms"]["median_ms"] > 0 and rep["latency_per_reference"] > 0

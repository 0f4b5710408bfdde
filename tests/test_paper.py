"""The paper's Speedway experiment (experiments/paper.py): categories, split, goals from training only, the CSV reader,
a tiny end-to-end run, and the facts of the real paper_tracks.csv (skipped when the data is absent)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from experiments.paper import (
    CATEGORIES,
    GROUPS,
    METHODS,
    PaperConfig,
    build_category_demos,
    build_parser,
    config_from_args,
    find_shifted_copies,
    group_priors,
    load_paper_tracks,
    main,
    predict_category,
    run_paper,
    split_demos,
    start_state,
    write_outputs,
)
from mairl.data import DataFormatError
from mairl.irl import IRLResult

HEADER = "frame,agent_id,agent_class,x_m,y_m,speed_kmh,rotation_rad,width_m,length_m,paper_group"
FRAMES = 30
# Flows through an intersection at (-8.5, 7): start point and unit direction per group (like the real file).
FLOWS = {"left": ((0.0, 7.0), (-1.0, 0.0)), "right": ((-14.0, 7.0), (1.0, 0.0)),
         "up": ((-8.5, -2.5), (0.0, 1.0)), "down": ((-8.5, 12.0), (0.0, -1.0))}
SMALL = PaperConfig(horizon=3, iterations=1, fit_demos=3, num_samples=4, solver_tol=1e-2)


def synthetic_rows(frame_offsets: dict[int, int] | None = None) -> list[str]:
    """5 tracks per group (agent ids g*10 + k), one ungrouped track (id 99), FRAMES frames each, all starting at
    frame 0 unless ``frame_offsets`` says otherwise; rows sorted by frame like the real file."""
    rng = np.random.default_rng(7)
    tracks = []
    for gi, g in enumerate(GROUPS):
        (x0, y0), (dx, dy) = FLOWS[g]
        for k in range(5):
            speed = 1.2 + 0.05 * k
            side = 0.2 * (k - 2)
            t = np.arange(FRAMES) * 0.1
            x = x0 + dx * speed * t + (0 if dx else side) + 0.01 * rng.standard_normal(FRAMES)
            y = y0 + dy * speed * t + (0 if dy else side) + 0.01 * rng.standard_normal(FRAMES)
            tracks.append((10 * gi + 10 + k, g, x, y))
    t = np.arange(FRAMES) * 0.1
    tracks.append((99, "", 0.5 - 1.3 * t, 7.3 + 0 * t))
    offsets = frame_offsets or {}
    rows = []
    for agent, g, x, y in tracks:
        f0 = offsets.get(agent, 0)
        for k in range(FRAMES):
            rows.append((f0 + k, agent, f"{f0 + k},{agent},pedestrian,{x[k]:.4f},{y[k]:.4f},4.5,,,,{g}"))
    rows.sort(key=lambda r: (r[0], r[1]))
    return [HEADER] + [r[2] for r in rows]


def write_csv(tmp_path: Path, rows: list[str], name: str = "paper_tracks.csv") -> Path:
    path = tmp_path / name
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture
def synthetic(tmp_path):
    return load_paper_tracks(write_csv(tmp_path, synthetic_rows({12: 13})))


def fixed_result(weights) -> IRLResult:
    w = np.asarray(weights, dtype=float)
    return IRLResult(w, ("goal", "speed", "effort", "proximity"), "likelihood", np.zeros(1), np.zeros((1,) + w.shape),
                     True, 0)


# ---- categories ------------------------------------------------------------------------------------------------


def test_four_categories_are_the_3_subsets_of_the_groups():
    assert len(CATEGORIES) == 4
    assert {frozenset(c.groups) for c in CATEGORIES} == {frozenset(GROUPS) - {g} for g in GROUPS}
    assert sorted(c.missing for c in CATEGORIES) == sorted(GROUPS)
    assert [c.name for c in CATEGORIES] == ["left+right+up", "left+right+down", "left+up+down", "right+up+down"]


def test_each_category_has_125_demos_of_3_agents_one_track_per_group(synthetic):
    cfg = SMALL
    assert [t.agent_id for t in synthetic.ungrouped] == [99]
    for cat in CATEGORIES:
        demos = build_category_demos(synthetic, cat, cfg)
        assert len(demos) == 125
        assert len({d.track_ids for d in demos}) == 125
        for d in demos:
            assert d.xy.shape == (3, cfg.samples, 2)
            for role, group in enumerate(cat.groups):
                assert d.track_ids[role] in {t.agent_id for t in synthetic.tracks[group]}
            assert 99 not in d.track_ids


def test_demos_start_every_track_at_its_own_first_frame_and_resample_by_stride(synthetic):
    late = next(t for t in synthetic.tracks["left"] if t.agent_id == 12)
    assert late.first_frame == 13
    cat = CATEGORIES[0]  # left+right+up: role 0 is left
    demo = next(d for d in build_category_demos(synthetic, cat, SMALL) if d.track_ids[0] == 12)
    np.testing.assert_array_equal(demo.xy[0], late.xy[:: SMALL.stride][: SMALL.samples])


def test_too_short_tracks_are_an_error_naming_the_track(synthetic):
    with pytest.raises(ValueError, match=r"track \d+ .* has 30 frames"):
        build_category_demos(synthetic, CATEGORIES[0], PaperConfig(horizon=20))


# ---- split -----------------------------------------------------------------------------------------------------


def test_split_is_60_40_deterministic_and_disjoint():
    for key in range(4):
        train, test = split_demos(125, 0.6, seed=0, key=key)
        again = split_demos(125, 0.6, seed=0, key=key)
        np.testing.assert_array_equal(train, again[0])
        np.testing.assert_array_equal(test, again[1])
        assert (train.size, test.size) == (75, 50)
        assert not set(train) & set(test)
        assert set(train) | set(test) == set(range(125))
    assert not np.array_equal(split_demos(125, 0.6, 0, 0)[0], split_demos(125, 0.6, 0, 1)[0])
    assert not np.array_equal(split_demos(125, 0.6, 0, 0)[0], split_demos(125, 0.6, 1, 0)[0])


# ---- goals from the training demos only ------------------------------------------------------------------------


def test_goals_come_from_training_tracks_only(synthetic):
    cfg = SMALL
    demos = list(build_category_demos(synthetic, CATEGORIES[0], cfg))
    train, test = split_demos(len(demos), cfg.train_fraction, cfg.seed, 0)
    priors = group_priors([demos[i] for i in train], cfg)
    # Goals are means of distinct training tracks' final positions, per group.
    for role in range(3):
        ends = {demos[i].track_ids[role]: demos[i].xy[role, -1] for i in train}
        np.testing.assert_allclose(priors.goals[role], np.mean(list(ends.values()), axis=0))

    mairl, maxent = fixed_result(np.tile([0.05, 1.0, 1.0, 0.5], (3, 1))), fixed_result([[0.05, 1.0, 1.0, 0.5]])
    k = int(test[0])
    _, before, _, _ = predict_category(demos, test[:1], priors, mairl, maxent, cfg, oracle=False)
    moved = demos[k].xy.copy()
    moved[:, cfg.obs_steps:] += np.array([3.0, -2.0])  # the held-out future, endpoint included
    demos_moved = demos.copy()
    demos_moved[k] = replace(demos[k], xy=moved)
    truth, after, _, _ = predict_category(demos_moved, test[:1], priors, mairl, maxent, cfg, oracle=False)
    for m in METHODS:
        np.testing.assert_array_equal(before[m], after[m])
    np.testing.assert_allclose(truth[0, -1], moved[:, -1].reshape(3, 2))  # the scores did see the change
    np.testing.assert_array_equal(start_state(moved, cfg), start_state(demos[k].xy, cfg))
    # The priors ignore the test demos entirely...
    same = group_priors([demos_moved[i] for i in train], cfg)
    np.testing.assert_array_equal(same.goals, priors.goals)
    # ...and do follow the training demos (the check above is not vacuous).
    for j in train:
        demos_moved[j] = replace(demos[j], xy=demos[j].xy + 1.0)
    np.testing.assert_allclose(group_priors([demos_moved[i] for i in train], cfg).goals, priors.goals + 1.0)
    assert not np.allclose(group_priors([demos_moved[i] for i in train], cfg).goals, priors.goals)


# ---- the reader ------------------------------------------------------------------------------------------------


def _drop_frame_5_of_third_agent(rows: list[str]) -> list[str]:
    per_frame = len(GROUPS) * 5 + 1
    return rows[: 1 + 5 * per_frame + 2] + rows[1 + 5 * per_frame + 3:]


@pytest.mark.parametrize(
    ("edit", "line", "column", "pattern"),
    [
        (lambda rows: rows[:3] + [rows[3].replace(rows[3].split(",")[3], "nan", 1)] + rows[4:], 4, 4, "not finite"),
        (lambda rows: rows[:3] + [rows[3].replace(rows[3].split(",")[4], "1.2.3", 1)] + rows[4:], 4, 5,
         "non-numeric"),
        (lambda rows: rows[:3] + [rows[3].rsplit(",", 1)[0] + ",north"] + rows[4:], 4, 10, "unknown group"),
        (lambda rows: [rows[0].replace(",paper_group", "")] + rows[1:], 1, 10, "missing column 'paper_group'"),
        (lambda rows: rows[:3] + [rows[2]] + rows[4:], 4, 2, "duplicate row"),  # the agent_id column
        (_drop_frame_5_of_third_agent, 1 + 6 * (len(GROUPS) * 5 + 1) + 2, 1, "frame 6 follows frame 4"),
    ],
)
def test_bad_input_names_file_line_and_column(tmp_path, edit, line, column, pattern):
    path = write_csv(tmp_path, edit(synthetic_rows()), "bad.csv")
    with pytest.raises(DataFormatError, match=pattern) as info:
        load_paper_tracks(path)
    err = info.value
    assert err.path == str(path)
    if line is not None:
        assert err.line == line
    assert err.column == column
    assert "bad.csv: line" in str(err)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="paper_tracks.csv"):
        load_paper_tracks(tmp_path)


def test_shifted_copies_are_found():
    from experiments.paper import PaperTrack

    base = np.cumsum(np.random.default_rng(0).standard_normal((20, 2)), axis=0)
    drift = np.stack([0.01 * np.arange(20), np.zeros(20)], axis=1)
    tracks = [PaperTrack(1, "up", 0, base, 2), PaperTrack(2, "up", 0, base + [0.3, 0.0], 3),
              PaperTrack(3, "up", 0, base + [-0.15, 0.0] + 1e-9, 4), PaperTrack(4, "up", 0, base + drift, 5),
              PaperTrack(5, "up", 0, base[:19], 6)]
    copies = find_shifted_copies(tracks)
    assert [(c["original"], c["copy"]) for c in copies] == [(1, 2), (1, 3)]
    assert copies[0]["offset_m"] == [0.3, 0.0]


# ---- end to end on the synthetic file ----------------------------------------------------------------------------


def test_tiny_run_writes_every_output(tmp_path, synthetic):
    run = run_paper(synthetic, SMALL, workers=1)
    assert [r.category.name for r in run.categories] == [c.name for c in CATEGORIES]
    for r in run.categories:
        assert (r.train_idx.size, r.test_idx.size) == (75, 50)
        assert r.mairl.weights.shape == (3, 4) and r.maxent.weights.shape == (1, 4)
        assert r.scores["mairl"]["ade"].shape == (50, 3)
        assert np.all(np.isfinite(r.scores["maxent"]["fde"]))
    paths = write_outputs(run, tmp_path / "out", "python experiments/paper.py --test", figures=True)
    for p in paths.values():
        assert p.is_file() and p.stat().st_size > 0
    doc = json.loads(paths["metrics"].read_text())
    assert set(doc["overall"]) >= set(METHODS)
    assert doc["categories"]["left+up+down"]["n_test"] == 50
    assert doc["data"]["ungrouped_tracks"][0]["agent_id"] == 99
    table = paths["table"].read_text()
    assert "Upper bound, not a prediction" in table and "| mairl |" in table


def test_cli_defaults_are_the_config_defaults_and_errors_are_reported(tmp_path, capsys):
    args = build_parser().parse_args(["--out", str(tmp_path)])
    assert config_from_args(args) == PaperConfig()
    with pytest.raises(SystemExit) as info:
        main(["--data-dir", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o"), "--no-progress"])
    assert info.value.code == 2
    assert "no such file" in capsys.readouterr().err


# ---- the real file (skipped when the shared data is absent) ----------------------------------------------------


def real_paper_tracks(shared_data: Path) -> Path:
    path = shared_data / "speedway" / "paper_tracks.csv"
    if not path.is_file():
        pytest.skip(f"paper_tracks.csv not found at {path} (set SOCNAV_DATA to the shared data directory)")
    return path


def test_real_paper_tracks_facts(shared_data):
    """Needs the shared data ($SOCNAV_DATA, default <repo>/../shared/data); the fixture skips when it is absent."""
    data = load_paper_tracks(real_paper_tracks(shared_data))
    assert {g: len(data.tracks[g]) for g in GROUPS} == {g: 5 for g in GROUPS}
    assert len(data.ungrouped) == 1  # 21 tracks: 20 grouped + one without a paper_group
    copies = find_shifted_copies(data.all_tracks())
    assert len(copies) == 8 and len({c["original"] for c in copies}) == 2  # the README's "8 of 21 are copies of 2"
    assert {c["group"] for c in copies} == {"up", "down"}
    assert [t.agent_id for t in data.all_tracks() if t.first_frame != 0] == [812846356]
    cfg = PaperConfig()
    assert min(t.n_frames for t in data.all_tracks()) >= cfg.frames_needed
    assert all(len(build_category_demos(data, c, cfg)) == 125 for c in CATEGORIES)


def test_process_pool_gives_the_serial_results(synthetic):
    cfg = replace(SMALL, fit_demos=2)
    serial = run_paper(synthetic, cfg, workers=1, oracle=False)
    pooled = run_paper(synthetic, cfg, workers=2, oracle=False)
    for a, b in zip(serial.categories, pooled.categories, strict=True):
        np.testing.assert_array_equal(a.mairl.weights, b.mairl.weights)
        np.testing.assert_array_equal(a.maxent.weights, b.maxent.weights)
        for m in METHODS:
            np.testing.assert_array_equal(a.predictions[m], b.predictions[m])


def test_cli_runs_end_to_end_on_a_small_file(tmp_path, capsys):
    write_csv(tmp_path, synthetic_rows())
    out = tmp_path / "out"
    code = main(["--data-dir", str(tmp_path), "--out", str(out), "--horizon", "3", "--iterations", "1",
                 "--fit-demos", "2", "--workers", "1", "--no-figures", "--no-progress", "--no-oracle",
                 "--mairl-init", "unit"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "left+right+up" in printed and "wrote" in printed
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["command"].startswith("python experiments/paper.py --data-dir")
    assert "--horizon 3" in doc["command"] and "--no-oracle" in doc["command"]
    assert "--mairl-init unit" in doc["command"] and doc["config"]["mairl_init"] == "unit"
    assert "mairl_oracle_goal" not in doc["overall"]
    assert (out / "README.md").read_text().count("synthetic") >= 1


# ---- the Speedway reader's options the paper experiment uses ------------------------------------------------------


def test_speedway_reader_returns_extra_columns_lines_and_track_ordered_files(tmp_path):
    from mairl.data import load_speedway

    rows = [HEADER, "1,7,pedestrian,0.0,0.0,3.6,,,,left", "2,7,pedestrian,0.1,0.0,3.6,,,,left",
            "0,8,pedestrian,5.0,5.0,3.6,,,,", "1,8,pedestrian,5.0,5.1,3.6,,,,"]  # track 8 follows track 7
    path = write_csv(tmp_path, rows, "tracks.csv")
    with pytest.raises(DataFormatError, match="frame 0 comes after frame 2") as info:
        load_speedway(path, classes=None)  # a recording's frames never decrease
    assert (info.value.line, info.value.column) == (4, 1)
    rec = load_speedway(path, classes=None, extra_columns=("paper_group",), frame_order="track")
    np.testing.assert_array_equal(rec.frame, [0, 1, 1, 2])  # sorted by frame, stably
    np.testing.assert_array_equal(rec.agent, [8, 7, 8, 7])
    np.testing.assert_array_equal(rec.line, [4, 2, 5, 3])
    assert rec.extra["paper_group"].tolist() == ["", "left", "", "left"]
    assert rec.column["paper_group"] == 10 and rec.column["frame"] == 1
    np.testing.assert_allclose(rec.speed, 1.0)  # 3.6 km/h
    assert (rec.summary.first_frame, rec.summary.last_frame) == (0, 2)
    back = write_csv(tmp_path, rows[:3] + ["1,7,pedestrian,0.2,0.0,3.6,,,,left"], "back.csv")
    with pytest.raises(DataFormatError, match="agent 7: frame 1 comes after its frame 2") as info:
        load_speedway(back, frame_order="track")
    assert (info.value.line, info.value.column) == (4, 1)
    again = write_csv(tmp_path, rows[:3] + ["2,7,pedestrian,0.2,0.0,3.6,,,,left"], "again.csv")
    with pytest.raises(DataFormatError, match="duplicate row for frame 2, agent 7") as info:
        load_speedway(again, frame_order="track")
    assert (info.value.line, info.value.column) == (4, 2)
    with pytest.raises(DataFormatError, match="missing column 'paper_group'"):
        load_speedway(write_csv(tmp_path, [HEADER.replace(",paper_group", "")] + rows[1:2], "no_group.csv"),
                      extra_columns=("paper_group",))

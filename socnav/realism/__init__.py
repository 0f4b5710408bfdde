"""Realism of crowd models against real tracks (`socnav realism`): simulate the real pedestrians' starts, first
velocities, goals, spawn times and preferred speeds with a crowd model, and compare the simulated tracks with the
real ones.

- socnav.realism.measures: the measures, pure functions of track sets (ADE/FDE, W1 of speed, NN distance,
  acceleration and turn rate, contact rate, lone walkers' lateral deviation).
- socnav.realism.recordings: recordings (Speedway CSV, standard/Social-GAN files) as track sets, the scenario that
  replays them for any crowd model, and the simulated tracks on the frame clock.
- socnav.realism.benchmark: data sets, the mairl crowd's weights per data set, the evaluation and its report.
"""

from socnav.realism.benchmark import (
    DATASETS,
    DEFAULT_CROWDS,
    ETHUCY_SCENES,
    MAX_SEEDS,
    MEASURES,
    REALISM_RECORDINGS,
    SUBSETS,
    RecordingResult,
    WeightsChoice,
    choose_weights,
    closer_measures,
    dataset_files,
    evaluate_realism,
    load_dataset,
    parse_weights_spec,
    realism_table,
    realism_to_dict,
    save_realism_figure,
    summary_lines,
    write_realism_report,
)
from socnav.realism.measures import (
    CONTACT_DISTANCE,
    HEADING_MIN_SPEED,
    LONE_RADIUS,
    MOTION_STEP,
    WALKING_SPEED_MAX,
    DistributionStats,
    RealismMetrics,
    Tracks,
    compute_accelerations,
    compute_contact_rate,
    compute_displacement_errors,
    compute_lateral_deviations,
    compute_nearest_neighbour_distances,
    compute_realism,
    compute_speeds,
    compute_turn_rates,
    lone_walkers,
    motion_lag,
    nearest_neighbour_table,
    real_stats,
    realism_samples,
    track_endpoints,
    walking_subset,
)
from socnav.realism.recordings import (
    MAX_PEDESTRIANS,
    MAX_REPLAY_FRAMES,
    SIM_DT,
    RealismRun,
    RealRecording,
    default_min_frames,
    load_sgan_recording,
    load_speedway_recording,
    realism_scenario,
    simulate_recording,
    simulated_tracks,
    tracks_from_rows,
)

__all__ = [
    "CONTACT_DISTANCE", "DATASETS", "DEFAULT_CROWDS", "ETHUCY_SCENES", "HEADING_MIN_SPEED", "LONE_RADIUS",
    "MAX_PEDESTRIANS", "MAX_REPLAY_FRAMES", "MAX_SEEDS", "MEASURES", "MOTION_STEP", "REALISM_RECORDINGS", "SIM_DT",
    "SUBSETS",
    "WALKING_SPEED_MAX", "DistributionStats", "RealRecording", "RealismMetrics", "RealismRun", "RecordingResult",
    "Tracks", "WeightsChoice", "choose_weights", "closer_measures", "compute_accelerations", "compute_contact_rate",
    "compute_displacement_errors", "compute_lateral_deviations", "compute_nearest_neighbour_distances",
    "compute_realism", "compute_speeds", "compute_turn_rates", "dataset_files", "default_min_frames",
    "evaluate_realism", "load_dataset", "load_sgan_recording", "load_speedway_recording", "lone_walkers",
    "motion_lag",
    "nearest_neighbour_table", "parse_weights_spec", "real_stats", "realism_samples", "realism_scenario",
    "realism_table", "realism_to_dict", "save_realism_figure", "simulate_recording", "simulated_tracks",
    "summary_lines", "track_endpoints", "tracks_from_rows", "walking_subset", "write_realism_report",
]

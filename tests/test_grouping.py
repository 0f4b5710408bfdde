"""The one neighbour grouper (mairl.grouping), shared by the MAIRL game crowd and the game predictor."""

import numpy as np
import pytest

import socnav.crowds
from mairl.grouping import GroupSplit, NeighbourGroup, closest_approach, group_neighbours
from mairl.predictors.game import GamePredictor, GamePredictorConfig


def test_the_crowd_and_the_predictor_use_the_same_grouper_objects():
    assert socnav.crowds.group_neighbours is group_neighbours
    assert socnav.crowds.NeighbourGroup is NeighbourGroup
    assert socnav.crowds.closest_approach is closest_approach


@pytest.mark.parametrize("split", list(GroupSplit))
def test_groups_cover_every_agent_once_respect_the_cap_and_never_span_two_components(split: GroupSplit):
    rng = np.random.default_rng(0)
    pos = np.concatenate([rng.normal(0, 1.0, (9, 2)), rng.normal(50, 1.0, (4, 2))])
    groups = group_neighbours(pos, 4.0, 5, split=split)
    flat = np.concatenate([g.members for g in groups])
    assert sorted(flat.tolist()) == list(range(13))
    assert max(g.size for g in groups) <= 5
    for g in groups:  # the far cluster never shares a game with the near one
        assert np.all(g.members < 9) or np.all(g.members >= 9)
        assert np.array_equal(g.members, np.sort(g.members)) and not g.with_robot


def test_a_component_too_large_for_one_game_is_cut_nearest_first_or_by_linkage():
    # 0 --3 m-- 1 -1 m- 2 on a line, games of two: nearest-first cuts from agent 0 (its nearest is 1), linkage joins
    # the closest pair (1, 2) first.
    pos = np.array([[0.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
    nearest = group_neighbours(pos, 4.0, 2, split=GroupSplit.NEAREST_FIRST)
    linkage = group_neighbours(pos, 4.0, 2, split=GroupSplit.LINKAGE)
    assert [g.members.tolist() for g in nearest] == [[0, 1], [2]]
    assert [g.members.tolist() for g in linkage] == [[0], [1, 2]]


def test_nearest_first_gives_groups_in_the_order_they_are_cut():
    # agents 0, 2, 3 form one component (cut into [0, 2], [3]); agent 1 is alone far away
    pos = np.array([[0.0, 0.0], [100.0, 0.0], [1.0, 0.0], [2.5, 0.0]])
    groups = group_neighbours(pos, 2.0, 2, split=GroupSplit.NEAREST_FIRST)
    assert [g.members.tolist() for g in groups] == [[0, 2], [3], [1]]


def test_the_robot_joins_the_nearest_first_games_of_agents_near_it_when_there_is_room():
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [20.0, 0.0]])
    groups = group_neighbours(pos, 2.0, 3, robot_position=np.array([0.5, 1.0]), split=GroupSplit.NEAREST_FIRST)
    assert [(g.members.tolist(), g.with_robot) for g in groups] == [([0, 1], True), ([2], False)]
    full = group_neighbours(pos, 2.0, 2, robot_position=np.array([0.5, 1.0]), split=GroupSplit.NEAREST_FIRST)
    assert [(g.members.tolist(), g.with_robot) for g in full] == [([0, 1], False), ([2], False)]


def test_the_game_predictor_groups_with_its_configured_split():
    pos = np.array([[0.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
    cfg = GamePredictorConfig(max_game_size=2, group_radius=4.0)
    assert GamePredictorConfig().group_split is GroupSplit.NEAREST_FIRST
    assert [g.tolist() for g in GamePredictor(config=cfg)._groups(pos)] == [[0, 1], [2]]
    link = GamePredictor(config=GamePredictorConfig(max_game_size=2, group_split=GroupSplit.LINKAGE))
    assert [g.tolist() for g in link._groups(pos)] == [[0], [1, 2]]

"""Deterministic Farthest / Nearest Point Sampling of tokens."""

import pytest
import torch

from ultrasodm.models.sampling import (
    farthest_point_sampling,
    gradient_magnitude,
    grid_points,
    nearest_point_sampling,
    sample_orderings,
    token_scores,
)


def test_fps_follows_the_argmax_min_distance_equation():
    # hand-made set: 0 (0,0), 1 (1,0), 2 (10,0), 3 (5,0), 4 (0,4)
    pts = torch.tensor([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [5.0, 0.0], [0.0, 4.0]])
    # from 0: farthest is 2 (10); then min-distances to {0,2}: 1->1, 3->5, 4->4 => 3;
    # then to {0,2,3}: 1->1, 4->4 => 4; then 1
    assert farthest_point_sampling(pts, 5, torch.tensor([0])).tolist() == [[0, 2, 3, 4, 1]]
    # from 4: distances 1->sqrt(17), 2->sqrt(116), 3->sqrt(41) => 2; then {4,2}: 0->4, 1->sqrt(17), 3->5 => 3
    assert farthest_point_sampling(pts, 3, torch.tensor([4])).tolist() == [[4, 2, 3]]


def test_fps_is_deterministic_with_lowest_index_ties():
    pts = grid_points((3, 3))
    a = farthest_point_sampling(pts, 4, torch.tensor([4, 4]))
    assert torch.equal(a, farthest_point_sampling(pts, 4, torch.tensor([4, 4])))
    # from the centre the 4 corners tie at sqrt(2): the lowest index (0) wins; then corners 2, 6, 8
    # tie again (min distance sqrt(2) to the centre): 2 wins
    assert a[0, :3].tolist() == [4, 0, 2]
    with pytest.raises(ValueError):
        farthest_point_sampling(pts, 10, torch.tensor([0]))


def test_nps_takes_k_nearest_of_the_high_region_around_maxima():
    # 3 x 4 grid; two peaks: token 0 (score 9) and token 7 (score 8); neighbours of 0 are high
    scores = torch.tensor([[9.0, 5.0, 0.0, 3.0, 4.0, 0.0, 0.0, 8.0, 0.0, 0.0, 0.0, 0.1]])
    # mean = 2.43 -> R_high = {0, 1, 3, 4, 7}; maxima (>= 8-neighbours) in R_high: 0, 7 (3 is beaten by 7? no:
    # 3's neighbours are 2, 6, 7 -> 8 > 3, so 3 is not a maximum)
    out = nearest_point_sampling(scores, (3, 4), m=5, k=3, tau=1.0)
    # around 0 (nearest first, high only): 0, 1 (d=1), 4 (d=1); around 7: 7, 3 (d=1), then stop at m=5
    assert out.tolist() == [[0, 1, 4, 7, 3]]
    # asking for more fills by decreasing score among the rest
    assert nearest_point_sampling(scores, (3, 4), m=7, k=3, tau=1.0).tolist() == [[0, 1, 4, 7, 3, 11, 2]]


def test_nps_threshold_defines_the_region():
    scores = torch.tensor([[1.0, 2.0, 3.0, 10.0]])  # 1 x 4 grid, mean 4
    # tau 1: only token 3 is high -> it alone comes from the region, the rest by score
    assert nearest_point_sampling(scores, (1, 4), m=4, k=3, tau=1.0).tolist() == [[3, 2, 1, 0]]
    # tau 0: everything is high; maximum 3, its 3 nearest: 3, 2, 1
    assert nearest_point_sampling(scores, (1, 4), m=3, k=3, tau=0.0).tolist() == [[3, 2, 1]]


def test_token_scores_find_the_edge():
    frames = torch.zeros(1, 2, 16, 16)
    frames[:, :, :, 10:] = 1.0  # a vertical edge between columns 9 and 10: inside grid column 2 of 4
    g = gradient_magnitude(frames[0, 0])
    assert g[:, 9:11].min() > 0 and g[:, :8].max() == 0
    s = token_scores(frames, (4, 4))  # (1, 1, 16)
    assert s.shape == (1, 1, 16)
    assert set(torch.nonzero(s[0, 0] > 0).flatten().tolist()) == {2, 6, 10, 14}


def test_sample_orderings_are_permutation_prefixes_and_repeatable():
    torch.manual_seed(0)
    frames = torch.rand(2, 4, 32, 40)
    a = sample_orderings(frames, (4, 5), m=8, k=3, tau=1.0)
    b = sample_orderings(frames, (4, 5), m=8, k=3, tau=1.0)
    for name in ("fps", "nps"):
        assert a[name].shape == (2, 3, 8)
        assert torch.equal(a[name], b[name])
        for row in a[name].reshape(-1, 8):
            assert len(set(row.tolist())) == 8  # no token twice
    scores = token_scores(frames, (4, 5)).reshape(6, 20)
    assert torch.equal(a["fps"].reshape(6, 8)[:, 0], scores.argmax(1))  # FPS starts at the highest gradient

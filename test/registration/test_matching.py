"""Feature matching: nearest neighbours in feature space, chunked, three modes."""

import numpy as np
import pytest
import torch

import integer_ros.registration.matching as matching
from integer_ros.registration import match_kernel
from integer_ros.registration.matching import match_features, match_features_np, sample_indices


def random_feats(rng, n, c=32, normalise=True):
    f = torch.from_numpy(rng.normal(size=(n, c)).astype(np.float32))
    return torch.nn.functional.normalize(f, dim=1) if normalise else f


def brute_force(src, tgt):
    d = torch.cdist(src.double(), tgt.double())  # (N, M)
    return d.argmin(dim=1), d


def test_sample_indices_is_a_seeded_sorted_subset():
    idx = sample_indices(1000, 100, seed=3)
    assert idx.dtype == torch.int64 and len(idx) == 100
    assert len(torch.unique(idx)) == 100 and torch.equal(idx, torch.sort(idx).values)
    assert idx.min() >= 0 and idx.max() < 1000
    assert torch.equal(idx, sample_indices(1000, 100, seed=3))
    assert not torch.equal(idx, sample_indices(1000, 100, seed=4))
    gen = torch.Generator().manual_seed(3)
    assert torch.equal(idx, sample_indices(1000, 100, seed=gen))
    assert torch.equal(sample_indices(50, 100), torch.arange(50))


def test_one_way_is_the_nearest_neighbour():
    rng = np.random.default_rng(0)
    src, tgt = random_feats(rng, 300), random_feats(rng, 500)
    src_idx, tgt_idx, score = match_features(src, tgt)
    nn, d = brute_force(src, tgt)
    assert torch.equal(src_idx, torch.arange(300))
    assert torch.equal(tgt_idx, nn)
    torch.testing.assert_close(score.double(), d[src_idx, tgt_idx], atol=1e-4, rtol=0)
    # On unit vectors the L2 nearest neighbour is the most cosine-similar one.
    assert torch.equal(tgt_idx, (src @ tgt.T).argmax(dim=1))


def test_chunking_does_not_change_the_result(monkeypatch):
    rng = np.random.default_rng(1)
    src, tgt = random_feats(rng, 257), random_feats(rng, 300)
    full = match_features(src, tgt, mode="mutual")
    monkeypatch.setattr(matching, "_CHUNK_ELEMENTS", 1000)  # 3 rows per chunk
    chunked = match_features(src, tgt, mode="mutual")
    for a, b in zip(full, chunked):
        assert torch.equal(a, b)


def test_mutual_keeps_pairs_that_choose_each_other():
    rng = np.random.default_rng(2)
    src, tgt = random_feats(rng, 200, 8), random_feats(rng, 250, 8)
    src_idx, tgt_idx, _ = match_features(src, tgt, mode="mutual")
    fwd, d = brute_force(src, tgt)
    back = d.argmin(dim=0)
    want = torch.nonzero(back[fwd] == torch.arange(200))[:, 0]
    assert torch.equal(src_idx, want) and torch.equal(tgt_idx, fwd[want])
    assert 0 < len(src_idx) < 200


def test_topk_lists_the_k_nearest_nearest_first():
    rng = np.random.default_rng(3)
    src, tgt = random_feats(rng, 100), random_feats(rng, 120)
    src_idx, tgt_idx, score = match_features(src, tgt, mode="topk", topk=3)
    assert len(src_idx) == 300
    assert torch.equal(src_idx, torch.arange(100).repeat_interleave(3))
    _, d = brute_force(src, tgt)
    want = torch.topk(d, 3, dim=1, largest=False).indices.reshape(-1)
    assert torch.equal(tgt_idx, want)
    assert (score.view(100, 3).diff(dim=1) >= 0).all()
    # More candidates than targets: every target once.
    _, tgt_idx, _ = match_features(src[:2], tgt[:2], mode="topk", topk=5)
    assert len(tgt_idx) == 4


def test_unnormalised_fpfh_like_features_numpy():
    rng = np.random.default_rng(4)
    src = rng.uniform(0, 100, (400, 33)).astype(np.float32)  # histograms, large values
    tgt = np.concatenate([src[::2] + rng.normal(0, 1, (200, 33)), rng.uniform(0, 100, (300, 33))])
    src_idx, tgt_idx, score = match_features_np(src, tgt.astype(np.float32))
    assert src_idx.dtype == np.int64 and tgt_idx.dtype == np.int64 and score.dtype == np.float32
    d = np.linalg.norm(src[:, None].astype(np.float64) - tgt[None], axis=2)
    np.testing.assert_array_equal(tgt_idx, d.argmin(axis=1))
    np.testing.assert_allclose(score, d.min(axis=1), rtol=1e-4)
    assert (tgt_idx[::2] == np.arange(200)).all()  # the noisy copies are found


def test_large_problem_runs_in_bounded_chunks(monkeypatch):
    """5000 x 30000 would be a 600 MB similarity matrix at once; chunks stay <= 64 MB.

    The spy sits on topk, which the topk mode calls per chunk (one_way takes the max of
    the same chunks); the one-way matches are then checked against brute force and
    against the topk mode's first column.
    """
    rng = np.random.default_rng(5)
    src, tgt = random_feats(rng, 5000), random_feats(rng, 30000)
    biggest = []
    real_topk = torch.topk

    def spy(x, *args, **kwargs):
        biggest.append(x.numel())
        return real_topk(x, *args, **kwargs)

    monkeypatch.setattr(matching.torch, "topk", spy)
    _, top2, _ = match_features(src, tgt, mode="topk", topk=2)
    assert len(biggest) > 1 and max(biggest) <= matching._CHUNK_ELEMENTS
    src_idx, tgt_idx, _ = match_features(src, tgt)
    assert len(src_idx) == 5000
    assert torch.equal(tgt_idx, top2.view(5000, 2)[:, 0])
    rows = torch.arange(0, 5000, 97)
    nn, _ = brute_force(src[rows], tgt)
    assert torch.equal(tgt_idx[rows], nn)


def test_empty_and_bad_input():
    empty = torch.zeros(0, 32)
    feats = torch.ones(3, 32)
    for mode in ("one_way", "mutual", "topk"):
        src_idx, tgt_idx, score = match_features(empty, feats, mode=mode)
        assert len(src_idx) == len(tgt_idx) == len(score) == 0
        assert len(match_features(feats, empty, mode=mode)[0]) == 0
    with pytest.raises(ValueError, match="unknown matching mode"):
        match_features(feats, feats, mode="best")
    with pytest.raises(ValueError, match=r"\(N, C\)"):
        match_features(feats, torch.ones(3, 16))
    with pytest.raises(ValueError, match="topk"):
        match_features(feats, feats, mode="topk", topk=0)


# ----------------------------------------------------------------- the compiled best column

needs_numba = pytest.mark.skipif(not match_kernel.AVAILABLE, reason="numba is not installed")


@needs_numba
def test_compiled_best_column_is_torch_max_among_ties_and_nans(monkeypatch):
    """The first column of each row's maximum, as torch.max returns it: rows with tied
    maxima (repeated columns), a NaN row, -inf rows, a single column."""
    rng = np.random.default_rng(7)
    scores = torch.from_numpy(rng.normal(size=(400, 300)).astype(np.float32))
    scores[:, 200:250] = scores[:, 10:60]  # every row's best may be tied further right
    scores[5, 17] = scores[5, 3] = 99.0  # tie: 3 comes first
    scores[6] = float("-inf")
    scores[7, 40], scores[7, 90] = float("nan"), float("nan")
    scores[8] = 0.0
    scores[8, 150] = -0.0
    assert match_kernel.compiled(scores)
    got = match_kernel.best_columns(scores)
    assert got.shape == (400, 1) and got.dtype == torch.int64
    assert torch.equal(got, scores.max(dim=1, keepdim=True).indices)
    assert got[5, 0] == 3 and got[7, 0] == 40
    single = torch.from_numpy(rng.normal(size=(9, 1)).astype(np.float32))
    assert torch.equal(match_kernel.best_columns(single), torch.zeros(9, 1, dtype=torch.int64))
    monkeypatch.setenv(match_kernel.ENV, "torch")
    assert not match_kernel.compiled(scores)
    assert torch.equal(match_kernel.best_columns(scores), got)


@needs_numba
def test_compiled_and_torch_matching_agree(monkeypatch):
    """Whole matches, one-way and mutual, the register node's size and the CLI's."""
    rng = np.random.default_rng(8)
    for n, m in ((1500, 1500), (5000, 2000)):
        src, tgt = random_feats(rng, n), random_feats(rng, m)
        for mode in ("one_way", "mutual"):
            monkeypatch.setenv(match_kernel.ENV, "compiled")
            compiled = match_features(src, tgt, mode=mode)
            monkeypatch.setenv(match_kernel.ENV, "torch")
            reference = match_features(src, tgt, mode=mode)
            for a, b in zip(compiled, reference):
                assert torch.equal(a, b)


def test_the_compiled_best_column_stays_out_of_what_it_cannot_take(monkeypatch):
    scores = torch.randn(4, 5)
    assert not match_kernel.compiled(scores.double())
    assert not match_kernel.compiled(scores.T)  # not contiguous
    assert not match_kernel.compiled(scores.clone().requires_grad_())
    assert torch.equal(match_kernel.best_columns(scores.T), scores.T.max(dim=1, keepdim=True).indices)
    monkeypatch.setenv(match_kernel.ENV, "fast")
    with pytest.raises(ValueError, match="INTEGER_ROS_MATCH_ARGMAX"):
        match_kernel.compiled(scores)

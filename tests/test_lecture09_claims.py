"""Lecture 09's claims, measured by the seeded experiments the notebook prints (same defaults).

Claims that do not hold at this scale are xfailed with the measured numbers in the reason; the
notebook says so too.
"""
import pytest
import torch

from vatutor.experiments import lecture09 as L09


@pytest.fixture(scope="module")
def static():
    torch.set_num_threads(1)
    return L09.static_experiment(seed=0, progress=False)


@pytest.fixture(scope="module")
def pose(static):
    return L09.pose_experiment(seed=0, static_init=static["inits"]["reptile"], progress=False)


@pytest.fixture(scope="module")
def sines():
    return L09.siren_vs_relu(seed=0, steps=200, progress=False)


def cd(result, init, k):
    return result["metrics"][init][k]["cd_mm"]


# ---------------------------------------------------------------- SIREN

def test_siren_initialisation_keeps_neighbours_correlated():
    s = L09.activation_spread()
    assert min(s["siren"]["neighbour_corr"]) > 0.9
    assert s["default_init"]["neighbour_corr"][-1] < 0.5
    assert all(0.5 < v < 0.9 for v in s["siren"]["std"])        # arcsine-distributed, std ~ 0.71


def test_siren_fits_the_garment_better_than_a_relu_mlp(sines):
    assert sines["siren"]["cd_mm"] < sines["relu_mlp"]["cd_mm"]
    assert sines["siren"]["nc"] > sines["relu_mlp"]["nc"]


# ---------------------------------------------------------------- experiment A

def test_reptile_at_20_beats_random_at_20(static):
    assert cd(static, "reptile", 20) < cd(static, "random", 20)
    assert static["metrics"]["reptile"][20]["back_mm"] < static["metrics"]["random"][20]["back_mm"]


def test_reptile_at_20_is_close_to_random_at_100(static):
    assert cd(static, "reptile", 20) < 1.2 * cd(static, "random", 100)


@pytest.mark.xfail(reason="a coin toss at this scale: CD-L1 after 20 steps Reptile 23.7 vs pretrained 19.6 mm, "
                          "back 17.9 vs 14.7 mm (level after 100 steps, 15.0 vs 14.4 mm); another machine's run of "
                          "the same code gave 20.8 vs 18.3 mm; with a general 4x4 "
                          "inverse of the bone transforms (a 7th-digit change of the subjects' points) Reptile "
                          "was narrowly ahead, 22.3 vs 23.8 mm and back 18.2 vs 18.8 mm", strict=False)
def test_reptile_at_20_beats_pretraining_at_20(static):
    assert cd(static, "reptile", 20) < cd(static, "pretrained", 20)
    assert static["metrics"]["reptile"][20]["back_mm"] < static["metrics"]["pretrained"][20]["back_mm"]


# ---------------------------------------------------------------- experiment B
# Every model is compared at its own fine-tuning rate, chosen on a validation flexion.

def test_each_model_keeps_the_rate_that_is_best_on_a_validation_pose_that_is_not_a_test_pose(pose):
    for name, per_rate in pose["validation"].items():
        assert list(per_rate) == list(L09.POSE_LEARNING_RATES)
        assert pose["learning_rate"][name] == min(per_rate, key=lambda lr: per_rate[lr]["cd_mm"])
    val, test = pose["validation_flexion"], pose["test_flexion"]
    assert not any(torch.allclose(val[0], t) for t in test)


@pytest.mark.xfail(reason="flips with 7th-digit changes: with a rate per model (chosen on a validation pose; "
                          "all chose 1e-3) the hypernetwork breaks down on the test poses, posed CD 42.26 mm vs "
                          "concatenation's 12.65 mm, NC 0.730 vs 0.936; another machine's run of the same code "
                          "chose 3e-4 and gave 12.65 vs 14.40 mm, NC 0.939 vs 0.935; with "
                          "a general 4x4 inverse of the bone transforms concatenation chose 1e-3 (11.02 mm) and "
                          "won on the test poses, 11.04 vs 12.79 mm, NC 0.942 vs 0.940", strict=False)
def test_hypernetwork_gets_unseen_poses_better_than_concatenation(pose):
    m = pose["metrics"]
    assert m["hyper"]["cd_mm"] < m["concat"]["cd_mm"]
    assert m["hyper"]["nc"] > m["concat"]["nc"]


@pytest.mark.xfail(reason="does not hold at this scale: fold-band completeness 24.78 mm (hyper) vs 9.00 mm "
                          "(concat), band NC 0.746 vs 0.947, each at its chosen rate (another machine's run: "
                          "9.77 vs 8.30 mm; 9.98 vs 8.72 mm with a "
                          "general 4x4 inverse of the bone transforms); the folds (<= 8 mm) are "
                          "smaller than the shape error after 100 steps", strict=False)
def test_hypernetwork_gets_the_fold_bands_better_than_concatenation(pose):
    m = pose["metrics"]
    assert m["hyper"]["band_cd_mm"] < m["concat"]["band_cd_mm"]
    assert m["hyper"]["band_nc"] > m["concat"]["band_nc"]


def test_concatenation_is_no_better_than_static(pose):
    m = pose["metrics"]
    assert m["concat"]["cd_mm"] >= m["static"]["cd_mm"]

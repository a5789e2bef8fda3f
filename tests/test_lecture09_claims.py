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


@pytest.mark.xfail(reason="does not hold at this scale: CD-L1 after 20 steps 20.3 mm from Reptile vs 19.1 mm "
                          "from pretraining (16.4 vs 14.1 at 100; back 18.6 vs 15.3 mm): 16 similar subjects, "
                          "200 outer steps", strict=False)
def test_reptile_at_20_beats_pretraining_at_20(static):
    assert cd(static, "reptile", 20) < cd(static, "pretrained", 20)


# ---------------------------------------------------------------- experiment B

def test_hypernetwork_gets_unseen_poses_better_than_concatenation(pose):
    m = pose["metrics"]
    assert m["hyper"]["cd_mm"] < m["concat"]["cd_mm"]
    assert m["hyper"]["nc"] > m["concat"]["nc"]


@pytest.mark.xfail(reason="does not hold at this scale: fold-band completeness 9.05 mm (hyper) vs 8.50 mm "
                          "(concat), band NC 0.947 vs 0.949; the folds (<= 8 mm) are smaller than the shape "
                          "error after 100 steps", strict=False)
def test_hypernetwork_gets_the_fold_bands_better_than_concatenation(pose):
    m = pose["metrics"]
    assert m["hyper"]["band_cd_mm"] < m["concat"]["band_cd_mm"]
    assert m["hyper"]["band_nc"] > m["concat"]["band_nc"]


def test_concatenation_is_no_better_than_static(pose):
    m = pose["metrics"]
    assert m["concat"]["cd_mm"] >= m["static"]["cd_mm"]

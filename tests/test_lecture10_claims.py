"""Lecture 10's claims, in the direction the lecture states them (one seeded run of the experiment).

Where a claim does not hold at this scale (13 parts, 200 steps, one synthetic subject), its test is
marked xfail with the measured numbers in the reason; the notebook says the same.
"""
import math

import pytest
import torch

from vatutor.experiments import lecture10 as L


@pytest.fixture(scope="module")
def experiment():
    torch.set_num_threads(1)
    return L.unif_experiment(progress=False)


@pytest.fixture(scope="module")
def claims(experiment):
    return L.claims(experiment)


@pytest.fixture(scope="module")
def aps_seeds():
    torch.set_num_threads(1)
    return L.aps_cracks_over_seeds(seeds=(0, 1, 2, 3, 4), progress=False)  # about 70 CPU s


def test_the_table_has_every_run_and_metric_on_both_splits(experiment):
    assert list(experiment.table) == list(L.RUNS)
    for run, row in experiment.table.items():
        assert list(row) == ["test_in", "test_ood"]
        for split, m in row.items():
            assert set(m) == {"CD", "F1", "p2s", "recall"}
            assert all(math.isfinite(v) for v in m.values()), (run, split, m)
            assert 0 <= m["F1"] <= 100 and 0 <= m["recall"] <= 100
    # a fitted model is within a few centimetres of the scans
    assert experiment.table["UNIF"]["test_in"]["CD"] < 20


def test_measured_quantities_are_rates(experiment):
    for run, m in experiment.measured.items():
        for k, v in m.items():
            assert v is None or 0.0 <= v <= 1.0, (run, k, v)
    assert experiment.measured["forward skinning"]["purity_in"] is None


@pytest.mark.xfail(reason="does not hold over seeds: crack rate on test_ood, UNIF vs no APS, seeds 0-4: "
                          "11.8/8.6, 9.6/8.6, 8.9/8.5, 11.0/14.1, 12.0/10.3 % (mean 10.7 vs 10.0 %; paired "
                          "difference +0.6 +- 1.1 % standard error, lower in 1 of 5 seeds); on another machine, "
                          "before import vatutor pinned the numerics, the same code gave 10.0 vs 10.0 % "
                          "(-0.02 +- 1.8 %), before the rigid inverse of the bone transforms (a 7th-digit change) "
                          "10.5 vs 10.9 % (-0.4 +- 1.1 %), and with the textbook dense lbs 11.0 vs 10.6 %: the "
                          "seed-to-seed spread (8-14 % here) swamps the effect of seaming",
                   strict=False)
def test_aps_lowers_cracks_on_extrapolation_over_seeds(aps_seeds):
    """APS lowers the crack rate by more than two standard errors of the paired per-seed differences
    (a claim a 1e-6 change of the posed body cannot flip)."""
    assert aps_seeds["difference"] < -2 * aps_seeds["standard_error"], aps_seeds


@pytest.mark.xfail(reason="measured at 200 steps: CD on test_ood UNIF 8.09 mm vs no APS 7.10 mm (seed 0); "
                          "seaming does not lower the Chamfer distance at this scale", strict=False)
def test_aps_lowers_chamfer_on_extrapolation(claims):
    c = claims["aps_cd"]
    assert c["UNIF"] < c["no APS"], c


def test_without_bone_centred_init_the_partition_is_less_pure(claims):
    c = claims["init_purity"]
    assert c["UNIF"] > c["no bone init"], c


def test_without_limit_and_section_losses_parts_overlap_more(claims):
    c = claims["limits_overlap"]
    assert c["UNIF"] < c["no L_lim/L_sec"], c


def test_unif_matches_nasa_with_labels_in_interpolation(claims):
    c = claims["nasa_in"]
    assert c["UNIF"] <= 1.2 * c["NASA R (labels)"], c


def test_unif_beats_nasa_with_labels_in_extrapolation(claims):
    c = claims["nasa_ood"]
    assert c["UNIF"] < c["NASA R (labels)"], c


def test_the_crack_close_ups_are_at_bent_joints_and_count_what_crack_rate_counts(experiment):
    data = experiment.data
    scan = data.tests["test_ood"]
    bends = L.joint_bends(scan, data.body)
    assert [d for _, _, d in bends] == sorted((d for _, _, d in bends), reverse=True)
    for frame in range(len(scan.points)):                     # every extrapolated frame has a clearly bent joint
        assert next(d for f, _, d in bends if f == frame) > 45
    model = experiment.models["no APS"]
    cracked = [L.crack_points(model, scan, data.body, i)[1] for i in range(len(scan.points))]
    rate = sum(int(c.sum()) for c in cracked) / sum(len(c) for c in cracked)
    assert rate == pytest.approx(experiment.measured["no APS"]["cracks_ood"])
    rows = L.cracks_per_joint(model, scan, data.body)
    assert sum(c for _, c, _ in rows) / sum(n for _, _, n in rows) == pytest.approx(rate)
    assert [c for _, c, _ in rows] == sorted((c for _, c, _ in rows), reverse=True)
